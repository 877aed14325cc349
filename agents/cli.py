"""The ``flutter-env`` console script: its ``main`` and the whole command table.

The model commands (``analyze``, ``reproduce``) come from :mod:`flutter_env.commands`; the
control, training and benchmark commands are here. Each handler imports what it needs
when it runs, so that ``flutter-env analyze`` does not pay for python-control, torch or
Stable-Baselines3. ``python -m agents`` is the same command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flutter_env import commands
from flutter_env.commands import add_model_arguments, integer_arg, number, params_from_args
from flutter_env.errors import InvalidParameterError

__all__ = ["build_parser", "main"]


def _cmd_lqr(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.closed_loop import closed_loop_speeds
    from agents.controllers.lqr import LQRController, damping_table, rms_initial_torque
    from flutter_env.env import TwoPlateWingEnv

    params = params_from_args(args)
    env = TwoPlateWingEnv(params=params, flow_speed=args.flow_speed, max_torque=args.max_torque,
                          dt=args.dt, init_scale=args.init_scale, actuated=args.actuated)  # fmt: skip
    controller = LQRController.from_env(env)
    report = closed_loop_speeds(controller, u_max=args.u_max)
    table = damping_table(controller.closed_loop_eigenvalues, controller.dt)
    rms = rms_initial_torque(controller)
    result: dict[str, Any] = {
        "preset": args.preset,
        "flow_speed": args.flow_speed,
        "dt": args.dt,
        "max_torque": args.max_torque,
        "actuated": list(controller.actuated),
        "init_scale": args.init_scale,
        "K": controller.K.tolist(),
        "closed_loop_eigenvalues": [[row["re"], row["im"]] for row in table],
        "closed_loop_damping": table,
        "expected_cost": controller.expected_cost(),
        "rms_initial_torque_over_max": (rms / controller.max_torque).tolist(),
        "open_loop_flutter_speed": report.open_loop_flutter_speed,
        "closed_loop_flutter_speed": report.speeds.flutter_speed,
        "closed_loop_critical_speed": report.speeds.critical_speed,
        "closed_loop_instability": report.speeds.instability,
        "closed_loop_ratio": report.ratio,
        "u_max": args.u_max,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(f"discrete LQR (control.dlqr) on the env's zero-order-hold model: preset {args.preset}, "
          f"u = {args.flow_speed:g}, dt = {args.dt:g}, weights Q dt, R dt")  # fmt: skip
    print("gain K (torque = -K x; rows: actuators, columns: phi1 phi2 theta1 theta2 and rates):")
    print(controller.K)
    print("closed-loop eigenvalues z = eig(Ad - Bd K), with s = log(z)/dt:")
    print(f"  {'Re z':>10} {'Im z':>10} {'|z|':>8} {'wn':>8} {'zeta':>8}")
    for row in table:
        print(f"  {row['re']:10.5f} {row['im']:10.5f} {row['abs']:8.5f} {row['wn']:8.4f} {row['zeta']:8.4f}")
    print(f"expected cost E[x0' P x0] for init_scale {args.init_scale:g}: {result['expected_cost']:.6g}")
    print("RMS initial torque / max_torque per actuator: "
          + ", ".join(f"{a} {v:.3f}" for a, v in zip(controller.actuated, result["rms_initial_torque_over_max"],
                                                       strict=True)))  # fmt: skip
    sp = report.speeds
    uf = report.open_loop_flutter_speed
    print(f"open-loop flutter speed: {uf if uf is None else f'{uf:.6f}'}")
    if sp.critical_speed is None:
        print(f"closed loop (this fixed gain) stable up to u_max = {args.u_max:g}")
    else:
        print(f"closed loop (this fixed gain): first instability {sp.instability} at u = {sp.critical_speed:.6f}"
              + (f" ({report.ratio:.2f} u_f)" if report.ratio else "")
              + f"; closed-loop flutter speed: {sp.flutter_speed}")  # fmt: skip
    return 0


def _print_evaluation(ev: dict[str, Any]) -> None:
    p, q = ev["policy"], ev["lqr"]
    print(f"matched test episodes: {ev['episodes']} (seed {ev['test_seed']}), env {ev['env_kwargs'] or 'default'}")
    print(f"  {'':14} {'stabilized':>10} {'diverged':>9} {'mean J':>10} {'J / J_LQR':>10} {'decay rate':>10}")
    for name, m in (("PPO (best)", p), ("LQR", q)):
        print(f"  {name:14} {m['stabilized_rate']:10.2f} {m['diverged_rate']:9.2f} {m['mean_cost']:10.5f} "
              f"{m.get('cost_ratio_vs_lqr', float('nan')):10.3f} {m['decay_rate']:10.3f}")  # fmt: skip
    if ev.get("train_seconds") is not None:
        print(f"training: {ev['timesteps']} timesteps in {ev['train_seconds']:.1f} s")


def _env_kwargs(items: list[str]) -> dict[str, Any]:
    """``["flow_speed=[0.2, 0.9]", "params=fig3"]`` -> values parsed as YAML (no evaluation)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-kwargs takes KEY=VALUE, got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def _cmd_train(args: argparse.Namespace) -> int:
    from agents.learning.config import load_config
    from agents.learning.train import train
    from flutter_env.plant.config import EnvConfig

    config = load_config(args.config, env_id=args.env, scenario=args.scenario)
    config.env_kwargs.update(_env_kwargs(args.env_kwargs or []))
    EnvConfig(**config.env_kwargs)  # validate now, with the keyword's name
    out = args.out or f"runs/{args.env}{'-' + args.scenario if args.scenario else ''}-seed{args.seed}"
    result = train(config, out, seed=args.seed, timesteps=args.timesteps, vec_env=args.vec_env,
                   progress_bar=not args.no_progress, eval_freq=args.eval_freq,
                   test_episodes=args.test_episodes, command=["flutter-env", *args.argv])  # fmt: skip
    print(f"run folder: {result.run_dir}  ({result.timesteps} timesteps, {result.wall_time:.1f} s)")
    if result.evaluation is not None:
        _print_evaluation(result.evaluation)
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
    for re, im in report["closed_loop_eigenvalues"]:
        print(f"  {re:10.5f} {im:+10.5f}j   |z| = {np.hypot(re, im):.5f}")
    print(f"spectral radius {report['spectral_radius']:.5f} (LQR {report['lqr_spectral_radius']:.5f})")
    uf, ucl = report["open_loop_flutter_speed"], report["closed_loop_critical_speed"]
    if ucl is None:
        print(f"linearized closed loop stable up to u_max = {args.u_max:g} (open-loop u_f = {uf:.6f})")
    else:
        print(f"linearized closed loop: {report['closed_loop_instability']} at u = {ucl:.6f}"
              f" = {ucl / uf:.2f} u_f (LQR: {report['lqr_closed_loop_critical_speed']})")  # fmt: skip
    return 0


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from agents.benchmark import load_benchmark, run_benchmark

    bset = load_benchmark(args.config, args.set, episodes=args.episodes)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError(f"--out {out} is a file, not a folder")
    try:
        run_benchmark(bset, out, resume=args.resume, workers=args.workers, ray_address=args.ray_address)
    except KeyboardInterrupt:
        from agents.benchmark.store import ResultsStore

        kept = len(ResultsStore(out)) if (out / ResultsStore.FILE).exists() else 0
        print(f"\ninterrupted: {kept} finished cells are kept in {out / ResultsStore.FILE}; continue with "
              f"flutter-env benchmark --set {args.set} --out {out} --resume", file=sys.stderr)  # fmt: skip
        return 130
    print((out / "results.md").read_text(encoding="utf-8"))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from agents.benchmark.report import write_reports
    from agents.benchmark.store import ResultsStore

    folder = Path(args.dir)
    if not (folder / ResultsStore.FILE).is_file():
        raise InvalidParameterError(f"{folder} holds no benchmark results ({ResultsStore.FILE} is missing)")
    write_reports(folder)
    print((folder / "results.md").read_text(encoding="utf-8"))
    return 0


def _add_agent_commands(sub: Any) -> None:
    """Add the control, training and benchmark commands to the subparsers ``sub``."""
    p = sub.add_parser("lqr", help="LQR baseline on the env's own model: gain, poles, cost, boundary",
                       description="Discrete LQR (python-control dlqr) on the environment's zero-order-hold "
                       "model with the reward's weights.")  # fmt: skip
    add_model_arguments(p)
    p.add_argument("--flow-speed", type=number(low=0.0), default=0.3, help="design speed u (default 0.3)")
    p.add_argument("--max-torque", type=number(low=0.0, low_open=True), default=0.2, help="torque per unit action")
    p.add_argument("--actuated", nargs="+", default=["phi1", "phi2", "theta1", "theta2"],
                   choices=["phi1", "phi2", "theta1", "theta2"], help="actuated coordinates (default all)")  # fmt: skip
    p.add_argument("--dt", type=number(low=0.0, low_open=True), default=0.1, help="step (default 0.1)")
    p.add_argument("--init-scale", type=number(low=0.0), default=0.05,
                   help="std of the initial angles for the expected cost (default 0.05)")  # fmt: skip
    p.add_argument("--u-max", type=number(low=0.0, low_open=True), default=5.0, help="largest speed for the boundary")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_lqr)

    p = sub.add_parser("train", help="train a Stable-Baselines3 PPO flutter suppressor from a YAML config",
                       description="PPO from configs/ppo.yml (rl-baselines3-zoo format). The run folder gets "
                       "the best and final models, normalization, checkpoints, resolved config, seed, command "
                       "line, versions and an evaluation against LQR.")  # fmt: skip
    p.add_argument("--config", default=None, help="hyperparameter file (default: the shipped configs/ppo.yml)")
    p.add_argument("--env", default="TwoPlateWing-v0", help="env id entry of the config")
    p.add_argument("--scenario", default=None, help="scenario entry '<env>/<scenario>' of the config")
    p.add_argument("--timesteps", type=integer_arg(low=1), default=None, help="override n_timesteps")
    p.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE",
                   help="env keywords on top of the config's, values in YAML (e.g. flow_speed=[0.2,0.9])")  # fmt: skip
    p.add_argument("--seed", type=integer_arg(low=0), default=0)
    p.add_argument("--out", default=None, help="run folder (default runs/<env>[-<scenario>]-seed<seed>)")
    p.add_argument("--vec-env", default="native", choices=["native", "dummy", "subproc"],
                   help="training envs: the native batched env (default) or SB3's make_vec_env")  # fmt: skip
    p.add_argument("--eval-freq", type=integer_arg(low=1), default=50_000, help="timesteps between evaluations")
    p.add_argument("--test-episodes", type=integer_arg(low=0), default=50,
                   help="matched test episodes after training (0: none)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_train)

    p = sub.add_parser("inspect", help="linearize a trained policy and analyse it like a controller")
    p.add_argument("run_dir", help="run folder of flutter-env train")
    p.add_argument("--which", default="best", choices=["best", "final"])
    p.add_argument("--u-max", type=number(low=0.0, low_open=True), default=5.0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_inspect)

    p = sub.add_parser("benchmark", help="every controller on every track, on matched seeded episodes",
                       description="Runs a benchmark set of configs/benchmark.yml: trains the learned controllers "
                       "of each track (reusing complete runs), runs every cell on matched episodes, commits each "
                       "finished cell to DIR/results.db and writes results.md, results.csv, results.json and the "
                       "figures into --out.")  # fmt: skip
    p.add_argument("--config", default=None, help="benchmark sets (default: the shipped configs/benchmark.yml)")
    p.add_argument("--set", default="quick", help="benchmark set of the config (default quick)")
    p.add_argument("--out", default="results/benchmark", help="output folder")
    p.add_argument("--resume", action="store_true", help="continue the cells a killed or earlier run left undone")
    p.add_argument("--episodes", type=integer_arg(low=1), default=None, help="override episodes per cell")
    p.add_argument("--workers", type=integer_arg(low=0, high=256), default=0,
                   help="run trainings and cells on a local Ray with this many CPUs (default 0: sequential)")
    p.add_argument("--ray-address", default=None, help="submit the same tasks to an existing Ray cluster")
    p.set_defaults(run=_cmd_benchmark)

    p = sub.add_parser("report", help="rebuild a benchmark's tables and figures from its results store")
    p.add_argument("dir", help="output folder of flutter-env benchmark")
    p.set_defaults(run=_cmd_report)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flutter-env",
        description="Flutter analysis and control benchmark of the Langthjem-Sugiyama two-plate wing.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands.add_commands(sub)
    _add_agent_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The ``flutter-env`` console script."""
    return commands.run(build_parser(), argv)
