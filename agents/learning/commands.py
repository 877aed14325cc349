"""The learning commands of ``flutter-env``: ``train``, ``tune`` and ``inspect`` (:func:`add_commands`).

``agents.cli`` adds them to the console script's table; ``python -m agents.learning.commands``
runs them alone (the tests use it). Each handler is thin: the logic is in
:mod:`agents.learning.train`, :mod:`agents.learning.seeds`, :mod:`agents.learning.tune` and
:mod:`agents.learning.inspect`. A usage error is one line and exit status 2 (as every
``flutter-env`` command); an interrupted training prints what was kept and how to resume it,
and exits with 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flutter_env import commands
from flutter_env.commands import integer_arg, number
from flutter_env.errors import InvalidParameterError

__all__ = ["add_commands", "main", "parse_env_kwargs"]

ALGO_NAMES = ("ppo", "sac", "td3", "ppo_lstm", "ars")
#: Exit status of a command stopped by SIGINT (128 + 2, as shells report it).
INTERRUPTED = 130


def parse_env_kwargs(items: list[str]) -> dict[str, Any]:
    """``["flow_speed=[0.2, 0.9]", "params=fig3", "obs_noise=1e-3"]`` -> values parsed as YAML
    (:func:`agents.configs.load_yaml`: nothing evaluated, YAML 1.2's floats such as ``1e-3``)."""
    from agents.configs import load_yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InvalidParameterError(f"--env-kwargs takes KEY=VALUE, got {item!r}")
        out[key.strip()] = load_yaml(value)
    return out


def print_evaluation(ev: dict[str, Any], name: str = "policy (best)") -> None:
    """The matched-episode table of an ``evaluation.json``."""
    p, q = ev["policy"], ev["lqr"]
    ref = ev.get("reference", "LQR")
    print(
        f"matched held-out test episodes: {ev['episodes']} (seeds {ev['test_seed']} + i), "
        f"env {ev['env_kwargs'] or 'default'}"
    )
    print(
        f"  {'':16} {'stabilized':>10} {'diverged':>9} {'mean J':>10} {'J / J_ref':>10} {'sum J ratio':>11} "
        f"{'decay rate':>10}"
    )
    for label, m in ((name, p), (ref, q)):
        print(
            f"  {label:16} {m['stabilized_rate']:10.3f} {m['diverged_rate']:9.3f} {m['mean_cost']:10.5f} "
            f"{m.get('cost_ratio_vs_lqr', float('nan')):10.4f} {m.get('total_cost_ratio', float('nan')):11.4f} "
            f"{m['decay_rate']:10.3f}"
        )
    if ev.get("train_seconds") is not None:
        print(f"training: {ev['timesteps']} timesteps in {ev['train_seconds']:.1f} s")


def _default_out(
    args: argparse.Namespace, algos: Sequence[str], scenarios: Sequence[str | None], seeds: Sequence[int], sweep: bool
) -> str:
    sc = "-".join(s for s in scenarios if s)
    name = args.env + (f"-{sc}" if sc else "")
    if not sweep:
        return f"runs/{name}{'' if algos[0] == 'ppo' else '-' + algos[0]}-seed{seeds[0]}"
    return f"runs/{name}-{'+'.join(algos)}-seeds{args.seeds}"


def _train_kwargs(args: argparse.Namespace, sweep: bool) -> dict[str, Any]:
    curve = args.curve_episodes if args.curve_episodes is not None else (args.test_episodes if sweep else 0)
    return {
        "vec_env": args.vec_env or "native",
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes if args.eval_episodes is not None else 50,
        "checkpoint_freq": args.checkpoint_freq,
        "test_episodes": args.test_episodes,
        "curve_episodes": curve,
        "progress_bar": not args.no_progress and not sweep,
    }


def _cmd_train(args: argparse.Namespace) -> int:
    from agents.learning.train import TrainingInterrupted

    algos = list(dict.fromkeys(args.algo or ["ppo"]))
    scenarios: list[str | None] = list(dict.fromkeys(args.scenario)) if args.scenario else [None]
    if args.seeds is not None and args.seed is not None:
        raise InvalidParameterError("give --seed or --seeds, not both")
    from agents.learning.seeds import parse_seeds

    seeds = parse_seeds(args.seeds) if args.seeds is not None else [args.seed if args.seed is not None else 0]
    sweep = args.seeds is not None or len(algos) > 1 or len(scenarios) > 1
    if args.resume and args.out is None:
        raise InvalidParameterError("--resume needs --out (the folder of the interrupted run)")
    out = args.out or _default_out(args, algos, scenarios, seeds, sweep)
    env_kwargs = parse_env_kwargs(args.env_kwargs or [])
    command = ["flutter-env", *args.argv]
    try:
        if not sweep:
            return _train_one(args, algos[0], scenarios[0], seeds[0], out, env_kwargs, command)
        return _train_sweep(args, algos, scenarios, seeds, out, env_kwargs, command)
    except TrainingInterrupted as exc:
        print(f"\n{exc}", file=sys.stderr)
        return INTERRUPTED
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: complete runs in {out} are kept (a rerun reuses them); continue the interrupted ones "
            f"with `flutter-env train --resume --out {out}` and the same arguments",
            file=sys.stderr,
        )
        return INTERRUPTED


def _train_one(
    args: argparse.Namespace,
    algo: str,
    scenario: str | None,
    seed: int,
    out: str,
    env_kwargs: dict[str, Any],
    command: list[str],
) -> int:
    from agents.learning.config import load_config
    from agents.learning.train import check_env_kwargs, train

    if args.resume:
        config, seed, timesteps, kwargs = _resume(args, out, env_kwargs)
        print(f"resuming {out}: {config.algo}, seed {seed}, {timesteps} timesteps")
    else:
        config = load_config(args.config, env_id=args.env, scenario=scenario, algo=algo, trust_config=args.trust_config)
        check_env_kwargs(env_kwargs, "--env-kwargs", keys_only=True)
        config.env_kwargs.update(env_kwargs)
        check_env_kwargs(config.env_kwargs)  # validate now, with the keyword's name
        timesteps = args.timesteps
        kwargs = _train_kwargs(args, sweep=False)
    result = train(config, out, seed=seed, timesteps=timesteps, command=command, resume=args.resume, **kwargs)
    if result.reused:
        print(
            f"{result.run_dir} already holds this run (same config, seed and timesteps, complete): reused, "
            "not retrained"
        )
    else:
        resumed = f", resumed from {result.resumed_from}" if result.resumed_from is not None else ""
        print(f"run folder: {result.run_dir}  ({result.timesteps} timesteps, {result.wall_time:.1f} s{resumed})")
    requested = result.requested_timesteps
    if requested is not None and requested != result.timesteps:
        print(
            f"note: {result.timesteps} timesteps trained, {requested} asked (the algorithm collects whole "
            "rollouts, PPO's of n_steps x n_envs steps); the run records the timesteps it trained"
        )
    if result.evaluation is not None:
        print_evaluation(result.evaluation, f"{config.algo} (best)")
    return 0


def _resume(args: argparse.Namespace, out: str, env_kwargs: dict[str, Any]) -> tuple[Any, int, int, dict[str, Any]]:
    """The recorded run of ``out`` (config, seed, timesteps, train keywords); given options must agree with it."""
    from agents.learning.config import TrainConfig, load_config
    from agents.learning.policy_io import read_json
    from agents.learning.train import resume_conflicts

    stored = Path(out) / "run.json"
    if not stored.is_file():
        raise InvalidParameterError(f"{out} holds no interrupted run to resume (no run.json)")
    data = read_json(stored, hint=f"the run cannot be resumed: remove {out} and train again")
    spec = data.get("spec") if isinstance(data, dict) else None
    if not isinstance(spec, dict) or not isinstance(spec.get("config"), dict):
        raise InvalidParameterError(
            f"{stored} holds no run spec; the run cannot be resumed: remove {out} and train again"
        )
    config = TrainConfig.from_dict(spec["config"], trust_config=args.trust_config, where=f"{stored}: config")
    given_config = None
    if args.config is not None or args.scenario:
        given_config = load_config(
            args.config,
            env_id=args.env or config.env_id,
            scenario=args.scenario[0] if args.scenario else config.scenario,
            algo=config.algo,
            trust_config=args.trust_config,
        )
    given = {
        "--algo": args.algo[0] if args.algo else None,
        "--seed": args.seed,
        "--timesteps": args.timesteps,
        "--vec-env": args.vec_env,
        "--eval-episodes": args.eval_episodes,
        "--eval-freq": args.eval_freq,
        "--env": args.env,
        "--scenario": args.scenario[0] if args.scenario else None,
        "--env-kwargs": env_kwargs,
    }
    conflicts = resume_conflicts(spec, given, given_config)
    if conflicts:
        raise InvalidParameterError(
            f"cannot resume {out} with other settings than the run's: {'; '.join(conflicts)}; "
            "leave these options out (a resumed run keeps its own) or train into another "
            "--out"
        )
    kwargs = _train_kwargs(args, sweep=False)
    kwargs.update(vec_env=spec["vec_env"], eval_episodes=spec["eval_episodes"], eval_freq=spec["eval_freq"])
    return config, int(spec["seed"]), int(spec["timesteps"]), kwargs


def _train_sweep(
    args: argparse.Namespace,
    algos: list[str],
    scenarios: list[str | None],
    seeds: list[int],
    out: str,
    env_kwargs: dict[str, Any],
    command: list[str],
) -> int:
    from agents.learning.config import load_config
    from agents.learning.seeds import aggregate, format_table, run_sweep_task, sweep_tasks
    from agents.learning.train import check_env_kwargs
    from agents.workers import TaskError, iterate_tasks

    if args.config is not None and len(algos) > 1:
        raise InvalidParameterError(
            "--config names one algorithm's file; with several --algo leave it out (each "
            "reads its shipped configs/<algo>.yml)"
        )
    check_env_kwargs(env_kwargs, "--env-kwargs", keys_only=True)
    for algo in algos:  # every config valid before any training starts
        for sc in scenarios:
            cfg = load_config(args.config, env_id=args.env, scenario=sc, algo=algo, trust_config=args.trust_config)
            check_env_kwargs({**cfg.env_kwargs, **env_kwargs})
    tasks = sweep_tasks(
        out,
        algos,
        scenarios,
        seeds,
        config=args.config,
        trust_config=args.trust_config,
        env=args.env,
        env_kwargs=env_kwargs,
        timesteps=args.timesteps,
        resume=args.resume,
        command=command,
        train=_train_kwargs(args, sweep=True),
    )
    how = (
        f"on the Ray cluster {args.ray_address}"
        if args.ray_address
        else f"on a local Ray with {args.workers} workers"
        if args.workers
        else "one after the other"
    )
    print(
        f"{len(tasks)} runs ({', '.join(algos)} x {len(scenarios)} scenario(s) x seeds {args.seeds or seeds}) "
        f"{how} -> {out}"
    )
    results, failures = [], []
    for task, result in iterate_tasks(run_sweep_task, tasks, workers=args.workers, ray_address=args.ray_address):
        if isinstance(result, TaskError):
            failures.append(result)
            print(f"  {task['name']}: FAILED: {result.cause}", file=sys.stderr)
            continue
        results.append(result)
        state = "reused" if result["reused"] else f"{result['train_seconds']:.0f} s"
        print(f"  {task['name']}: {state}, {_result_line(result)}", flush=True)
    if results:
        summary = aggregate(results, out)
        print(format_table(summary))
        print(
            f"aggregate: {Path(out) / 'aggregate.json'}, {Path(out) / 'aggregate.md'}; plots: "
            + ", ".join(f for f in summary.get("files", []) if f.endswith(".png"))
        )
    if failures:
        print(f"{len(failures)} of {len(tasks)} runs failed (above); the others are in {out}", file=sys.stderr)
        return 1
    return 0


def _result_line(result: dict[str, Any]) -> str:
    """A run's held-out figures for the sweep's progress lines (none with ``--test-episodes 0``)."""
    ttt = result.get("time_to_target")
    when = "n/a" if ttt is None else f"{ttt:.1f} s"
    if result.get("total_cost_ratio") is None:
        return "no held-out test (--test-episodes 0)"
    return (
        f"sum J ratio {result['total_cost_ratio']:.4f}, mean ratio {result['cost_ratio']:.4f}, stabilized "
        f"{result['stabilized_rate']:.3f}, time to <= 1.05: {when}"
    )


def _cmd_tune(args: argparse.Namespace) -> int:
    from agents.learning.train import check_env_kwargs
    from agents.learning.tune import TuneInterrupted, tune

    env_kwargs = parse_env_kwargs(args.env_kwargs or [])
    check_env_kwargs(env_kwargs, "--env-kwargs", keys_only=True)
    try:
        result = tune(
            args.algo,
            trials=args.trials,
            storage=args.storage,
            study_name=args.study_name,
            config_file=args.config,
            scenario=args.scenario,
            env_kwargs=env_kwargs,
            timesteps=args.timesteps,
            n_evaluations=args.n_evaluations,
            eval_episodes=args.eval_episodes,
            seed=args.seed,
            sampler_seed=args.sampler_seed,
            n_startup_trials=args.n_startup_trials,
            out=args.out,
            trust_config=args.trust_config,
        )
    except TuneInterrupted as exc:
        print(f"\n{exc}", file=sys.stderr)
        return INTERRUPTED
    except KeyboardInterrupt:  # before the first trial: nothing was tuned
        print("\ntuning interrupted before its first trial; nothing was written", file=sys.stderr)
        return INTERRUPTED
    print(f"study {result.study_name!r}: {result.n_trials} trials in the storage")
    if result.config_file is None:
        print("no trial completed yet")
        return 1
    print(f"best: selection-episode sum J / sum J_LQR = {result.best_value:.4f} with {result.best_params}")
    print(
        f"config written to {result.config_file}; train it with `flutter-env train --algo {args.algo} "
        f"--config {result.config_file}`"
    )
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.learning.inspect import inspect_run

    report = inspect_run(args.run_dir, which=args.which, u_max=args.u_max)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(f"run {args.run_dir} ({args.which} model), linearized at rest, u = {report['flow_speed']:g}")
    print("K_pi = -d tau / d x (through normalization and action scaling):")
    print(np.array(report["K_pi"]))
    print("K_lqr at the same speed:")
    print(np.array(report["K_lqr"]))
    print(f"||K_pi - K_lqr|| / ||K_lqr|| = {report['gain_distance']:.4f}")
    print("closed-loop eigenvalues z = eig(Ad - Bd K_pi):")
    for real, im in report["closed_loop_eigenvalues"]:
        print(f"  {real:10.5f} {im:+10.5f}j   |z| = {np.hypot(real, im):.5f}")
    print(f"spectral radius {report['spectral_radius']:.5f} (LQR {report['lqr_spectral_radius']:.5f})")
    uf, ucl = report["open_loop_flutter_speed"], report["closed_loop_critical_speed"]
    if ucl is None:
        print(f"linearized closed loop stable up to u_max = {args.u_max:g} (open-loop u_f = {uf:.6f})")
    else:
        print(
            f"linearized closed loop: {report['closed_loop_instability']} at u = {ucl:.6f}"
            f" = {ucl / uf:.2f} u_f (LQR: {report['lqr_closed_loop_critical_speed']})"
        )
    return 0


def _add_env_selection(p: argparse.ArgumentParser, many: bool) -> None:
    p.add_argument("--config", default=None, help="hyperparameter file (default: the shipped configs/<algo>.yml)")
    p.add_argument("--env", default="TwoPlateWing-v0", help="env id entry of the config")
    if many:
        p.add_argument(
            "--scenario",
            nargs="+",
            default=None,
            metavar="NAME",
            help="scenario entries '<env>/<scenario>' of the config (several: one run each)",
        )
    else:
        p.add_argument("--scenario", default=None, help="scenario entry '<env>/<scenario>' of the config")
    p.add_argument(
        "--env-kwargs",
        nargs="+",
        metavar="KEY=VALUE",
        help="env keywords on top of the config's, values in YAML (e.g. flow_speed=[0.2,0.9])",
    )
    add_trust_argument(p)


def add_trust_argument(p: argparse.ArgumentParser) -> None:
    """``--trust-config``: resolve the config's class names outside the allow-list (:mod:`agents.learning.names`)."""
    p.add_argument(
        "--trust-config",
        action="store_true",
        help="the config file may name any importable class or function (its policy, env_wrapper, "
        "policy_kwargs classes), which then runs; without it only Gymnasium's, SB3's, sb3-contrib's, "
        "torch.nn/optim's and flutter-env's own classes (docs/guide/trust.md)",
    )


def add_commands(sub: Any) -> None:
    """Add ``train``, ``tune`` and ``inspect`` to the subparsers ``sub``."""
    p = sub.add_parser(
        "train",
        help="train PPO, SAC, TD3 or RecurrentPPO flutter suppressors from YAML configs (rl-zoo format)",
        description="Trains from configs/<algo>.yml into a run folder: best and final models, normalization, "
        "resolved config, seed, command line, versions, learning curve and a held-out evaluation against "
        "LQR (LQG for sensor observations). Several algorithms, scenarios or --seeds train one run folder each "
        "below --out and write aggregate.json/.md (IQM over seeds with 95%% bootstrap intervals), profile.png "
        "and curves.png. A complete run of the same config and seed is reused; an interrupted one continues "
        "with --resume.",
    )
    p.add_argument(
        "--algo",
        nargs="+",
        default=None,
        choices=ALGO_NAMES,
        metavar="ALGO",
        help=f"algorithm(s): {', '.join(ALGO_NAMES)} (default ppo)",
    )
    _add_env_selection(p, many=True)
    p.add_argument("--timesteps", type=integer_arg(low=1), default=None, help="override n_timesteps")
    p.add_argument("--seed", type=integer_arg(low=0), default=None, help="seed of a single run (default 0)")
    p.add_argument(
        "--seeds", default=None, metavar="A-B", help="one run per seed ('0-4', '0,2,5'), with an aggregate over seeds"
    )
    p.add_argument("--out", default=None, help="run folder (several runs: their parent folder); default runs/...")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in --out from its last checkpoint, with its recorded settings "
        "(options that disagree with them are an error; with several runs: continue the interrupted "
        "ones, reuse the complete ones)",
    )
    p.add_argument(
        "--workers",
        type=integer_arg(low=0),
        default=0,
        help="run the runs as tasks on a local Ray with N CPUs (default 0: one after the other)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="submit the runs to an existing Ray cluster (e.g. auto or HOST:PORT)",
    )
    p.add_argument(
        "--vec-env",
        default=None,
        choices=["native", "dummy", "subproc"],
        help="training envs: the native batched env (default) or SB3's make_vec_env",
    )
    p.add_argument(
        "--eval-freq",
        type=integer_arg(low=1),
        default=None,
        help="timesteps between evaluations (default 50000; ars 4000000)",
    )
    p.add_argument(
        "--eval-episodes",
        type=integer_arg(low=1),
        default=None,
        help="matched selection episodes per evaluation (default 50)",
    )
    p.add_argument(
        "--checkpoint-freq",
        type=integer_arg(low=0),
        default=None,
        help="timesteps between checkpoints for --resume (default 100000, ars 5000000; 0: none)",
    )
    p.add_argument(
        "--test-episodes",
        type=integer_arg(low=0),
        default=200,
        help="held-out matched test episodes after training (default 200; 0: none)",
    )
    p.add_argument(
        "--curve-episodes",
        type=integer_arg(low=0),
        default=None,
        help="held-out episodes scoring each new best model for the learning curve and the time to "
        "1.05 (default: --test-episodes for several runs, 0 for one)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_train)

    p = sub.add_parser(
        "tune",
        help="hyperparameter search with Optuna (TPE, median pruning); the best trial as a config",
        description="Optuna study of an algorithm's hyperparameters on top of its config entry: TPE sampler, "
        "median pruner on the periodic evaluations (matched selection episodes), objective the best "
        "sum J / sum J_LQR. Several processes or machines share a study through --storage.",
    )
    p.add_argument("--algo", default="ppo", choices=ALGO_NAMES)
    _add_env_selection(p, many=False)
    p.add_argument("--trials", type=integer_arg(low=1), required=True, help="trials this process runs")
    p.add_argument("--storage", default=None, help="Optuna storage, e.g. sqlite:///tune.db (default: in memory)")
    p.add_argument("--study-name", default=None, help="default <algo>-<env>[-<scenario>]")
    p.add_argument("--timesteps", type=integer_arg(low=1), default=None, help="timesteps per trial")
    p.add_argument("--n-evaluations", type=integer_arg(low=1), default=10, help="evaluations per trial")
    p.add_argument("--eval-episodes", type=integer_arg(low=1), default=20, help="selection episodes per evaluation")
    p.add_argument("--seed", type=integer_arg(low=0), default=0, help="training seed of every trial")
    p.add_argument(
        "--sampler-seed",
        type=integer_arg(low=0),
        default=None,
        help="seed of the TPE sampler (leave unset when several processes share the study)",
    )
    p.add_argument(
        "--n-startup-trials",
        type=integer_arg(low=0),
        default=5,
        help="random trials before TPE, and trials before the pruner acts (default 5)",
    )
    p.add_argument("--out", default=None, help="config file of the best trial (default tuned-<algo>.yml)")
    p.set_defaults(run=_cmd_tune)

    p = sub.add_parser("inspect", help="linearize a trained policy and analyse it like a controller")
    p.add_argument("run_dir", help="run folder of flutter-env train")
    p.add_argument("--which", default="best", choices=["best", "final"])
    p.add_argument("--u-max", type=number(low=0.0, low_open=True), default=5.0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_inspect)


def build_parser() -> argparse.ArgumentParser:
    """A parser of the learning commands alone (``agents.cli`` adds them to the full table)."""
    parser = argparse.ArgumentParser(
        prog="flutter-env", description="Training, tuning and inspection of learned flutter suppressors."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.learning.commands``: the learning commands alone."""
    return commands.run(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
