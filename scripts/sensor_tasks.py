"""Learned control from the sensors on three tasks, scored on held-out episodes against the LQGs; one table of all.

    python scripts/sensor_tasks.py --task sensors --method ars:sensors-scheduled --seeds 0-4
    python scripts/sensor_tasks.py --table            # the table of every row recorded so far

Tasks: ``single`` (the default accelerometers, ``obs_noise`` 0.01, fig2 at 2 u_f; 500 episodes),
and the quick benchmark's ``sensors`` and ``realistic`` tracks (their training env: 2-4 u_f drawn
and observed, for ``realistic`` the drawn wings, the actuator and the turbulence; scored at each
of the quick set's speeds on ``--episodes`` episodes per speed, the LQG designed at that speed).
The held-out episodes are seeded ``TEST_SEED + i`` (never used for training, distillation or
selection); every method flies the same ones as the reference LQG.

Methods: ``lqg``, ``lqg_transient`` and ``hinf`` (the classical designs, no seeds);
``clone:<basis>:<size>[:<k>[:<r>]][:<key>=<value>...]`` (DAgger of the task's LQG, ``r`` rounds of
256 episodes after the expert's own, default 2, or with ``r = 0`` behaviour cloning on 512 of the
expert's episodes, into the history-linear policy of ``k`` readings and ``k`` actions, default 8,
its gain scheduled on the observed speed by ``basis`` over ``size`` nodes; ``clone:none``
(``clone:none:1:<k>:<r>`` with the other fields): one gain; no RL; the keys: ``expert`` (a name of
``agents.learning.distill.EXPERTS``, default ``lqg``),
``sf`` (an LQG expert's model-error allowance ``force_noise``, default the design's),
``t`` (time knots, a name of :data:`KNOTS` or ``<knot>,<knot>,...``: the gain scheduled on the step
in the episode as well, counted by the history's clock), ``episodes``, ``steps`` (of each
distillation episode, default 300) and ``ridge``); ``ars:<scenario>[:<timesteps>]``
(``flutter-env train``'s ARS with that scenario of
configs/ars.yml on the task's training env, one run per seed, selection on its own episodes;
``ars:default``: the base entry, the quick benchmark's ARS on the other tracks). Per seed: the
total cost ratio ``sum J / sum J_LQG`` and the mean per-episode ratio over all the task's
held-out episodes, and the stabilized share (:func:`agents.evaluation.stabilized_episodes`);
across seeds the interquartile mean with its 95 % stratified-bootstrap interval
(:func:`agents.learning.seeds.iqm_interval`), the smallest stabilized share, and the median
training seconds (wall time on 2 cores shared with other jobs, distillation included). Each ratio
is given against the steady-filter LQG and against the transient-filter one (``lqg_transient``,
the benchmark's reference on the sensor tracks), both on the same held-out episodes.
Rows are kept in ``--results`` (JSON, one per task and method, replaced when run again).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation import TEST_SEED, rollout, stabilized_episodes
from agents.learning.seeds import iqm_interval, parse_seeds

SINGLE = {"observation": "sensors", "obs_noise": 0.01}
#: Named time knots of ``clone:...:t=<name>`` (or ``t=<knot>,<knot>,...``): a gain per octave of the step in the
#: episode (``log11``), per half octave (``log21``).
KNOTS = {
    "log11": (0, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512),
    "log21": (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999),
}
#: The classical designs (no seeds, no training).
CLASSICAL = ("lqg", "lqg_transient", "hinf")
RESULTS = Path("docs/learning/sensor-tasks/results.json")
TASKS = ("single", "sensors", "realistic")


def scenarios(task: str, episodes: int) -> tuple[list[tuple[str, dict[str, Any], Any]], dict[str, Any]]:
    """``[(label, eval env keywords, builder of a classical controller by name)]`` and the training env keywords."""
    if task == "single":
        from agents.learning.distill import make_expert

        return [("2 u_f", SINGLE, lambda name: make_expert(name.replace("_", "-"), SINGLE))], dict(SINGLE)
    from agents.benchmark.config import load_benchmark
    from agents.benchmark.controllers import classical

    bset = load_benchmark(None, "quick")
    track = {t.name: t for t in bset.tracks}[task]
    out = [
        (f"{sc.factor:g} u_f", track.env_kwargs(sc), lambda name, sc=sc: classical(name, track, sc, bset))
        for sc in track.scenarios()
    ]
    return out, track.training_kwargs()


def fly(controller: Any, cells: list[tuple[str, dict[str, Any], Any]], episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Costs and stabilized flags of ``controller`` over every cell's held-out episodes."""
    costs, stable = [], []
    for _, env, _ in cells:
        batch = rollout(controller, episodes=episodes, seed=TEST_SEED, env_kwargs=env)
        costs.append(batch.cost)
        stable.append(stabilized_episodes(batch))
    return np.concatenate(costs), np.concatenate(stable)


def parse_clone(method: str) -> tuple[str, int, int, int, dict[str, str]]:
    """``(basis, size, k, rounds, options)`` of ``clone:<basis>:<size>[:<k>[:<r>]][:<key>=<value>...]``.

    ``clone:none`` alone is one gain (size 1, 8 readings, 2 rounds); otherwise ``none`` takes its size like
    every basis (``clone:none:1:16:0``: 16 readings and actions, behaviour cloning), and a size other than 1
    is an error rather than being read as ``k``.
    """
    parts = method.split(":")[1:]
    options = dict(p.split("=", 1) for p in parts if "=" in p)  # expert=<name>, sf=<force_noise>, t=<knot>,<knot>,...
    parts = [p for p in parts if "=" not in p]
    if parts == ["none"]:
        parts = ["none", "1"]
    if len(parts) < 2:
        raise SystemExit(f"{method!r}: clone:<basis>:<size>[:<k>[:<r>]]")
    if parts[0] == "none" and parts[1] != "1":
        raise SystemExit(f"{method!r}: the basis none has size 1 (clone:none:1:<k>:<r>)")
    k = int(parts[2]) if len(parts) > 2 else 8
    rounds = int(parts[3]) if len(parts) > 3 else 2
    return parts[0], int(parts[1]), k, rounds, options


def clone(method: str, train_env: dict[str, Any], seed: int) -> Any:
    from agents.learning.distill import DISTILL_SEED, HistoryPolicy, dagger, fit_kron, fit_linear, make_expert
    from agents.learning.memory import HistorySpec
    from agents.learning.schedule import Schedule
    from flutter_env.plant.config import EnvConfig

    basis, size, k, rounds, options = parse_clone(method)
    parts = [basis, str(size)]
    cfg = EnvConfig(**train_env)
    t = options.get("t")
    knots = KNOTS[t] if t in KNOTS else tuple(float(v) for v in t.split(",")) if t else None
    ridge = float(options.get("ridge", 1e-8))
    spec = HistorySpec(k, k, clock=knots is not None)
    factors = None
    if parts[0] != "none" or knots is not None:
        lo, hi = cfg.flow_speed if cfg.sampled else (None, None)
        sch = Schedule(parts[0], int(parts[1]), lo, hi, knots)
        speed = spec.reading_indices(cfg.obs_dim, cfg.obs_dim - 1) if sch.scheduled_on_speed else [0]
        keep = np.ones(spec.size(cfg.obs_dim, cfg.n_act))
        if sch.scheduled_on_speed:
            keep[speed] = 0.0  # (the speed and the clock enter through the basis only, as in ScaledLinearPolicy)
        clock = spec.clock_index(cfg.obs_dim, cfg.n_act) if knots is not None else None
        if clock is not None:
            keep[clock] = 0.0

        def factors(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return h * keep, sch.values(h[:, speed[0]], None if clock is None else h[:, clock])

    student, _, _ = dagger(
        make_expert(options.get("expert", "lqg"), train_env, float(options["sf"]) if "sf" in options else None),
        train_env,
        spec,
        iterations=rounds,
        episodes=int(options.get("episodes", 256 if rounds else 512)),
        steps=int(options.get("steps", 300)),
        seed=DISTILL_SEED + 1_000_000 * seed,
        fit=lambda d: fit_linear(d, ridge) if factors is None else fit_kron(d, factors, ridge),
    )
    return HistoryPolicy(student, spec, cfg.obs_dim, cfg.n_act)


def train_ars(method: str, task: str, train_env: dict[str, Any], seed: int, runs: Path) -> tuple[Any, float]:
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train_run

    parts = method.split(":")
    scenario = None if parts[1] == "default" else parts[1]  # (default: the config's base entry)
    timesteps = int(float(parts[2])) if len(parts) > 2 else None
    run = runs / f"{task}-{method.replace(':', '-')}" / f"seed{seed}"
    result = train_run(
        "ars",
        run,
        env_kwargs=None if task == "single" else train_env,
        seed=seed,
        timesteps=timesteps,
        scenario=scenario,
        replace=True,
        test_episodes=0,
    )
    return load_policy(run), float(result.get("train_seconds") or 0.0)


def measure(task: str, method: str, seeds: list[int], episodes: int, runs: Path) -> dict[str, Any]:
    cells, train_env = scenarios(task, episodes)
    ref_cost, ref_stable = _classical("lqg", cells, episodes)
    transient_cost, _ = _classical("lqg_transient", cells, episodes)
    refs = (ref_cost, transient_cost)
    per_seed = []
    if method in CLASSICAL:
        cost, stable = (ref_cost, ref_stable) if method == "lqg" else _classical(method, cells, episodes)
        per_seed.append(_scores(None, cost, stable, refs, None))
    else:
        for seed in seeds:
            t0 = time.perf_counter()
            if method.startswith("clone:"):
                controller = clone(method, train_env, seed)
                seconds = time.perf_counter() - t0
            elif method.startswith("ars:"):
                controller, seconds = train_ars(method, task, train_env, seed, runs)
            else:
                raise SystemExit(f"unknown method {method!r}")
            cost, stable = fly(controller, cells, episodes)
            per_seed.append(_scores(seed, cost, stable, refs, seconds))
            s = per_seed[-1]
            print(
                f"{task} {method} seed {seed}: total {s['total']:.4f} mean {s['mean']:.4f} "
                f"vs lqg_transient total {s['total_transient']:.4f} mean {s['mean_transient']:.4f} "
                f"stabilized {s['stabilized']:.3f} train {seconds:.1f} s",
                flush=True,
            )
    row: dict[str, Any] = {
        "task": task,
        "method": method,
        "episodes": len(ref_cost),
        "reference_stabilized": float(ref_stable.mean()),
        "seeds": per_seed,
    }
    for key in ("total", "mean", "total_transient", "mean_transient"):
        vals = [s[key] for s in per_seed]
        row[key] = list(iqm_interval(vals)) if len(vals) > 1 else [vals[0], vals[0], vals[0]]
    row["stabilized_min"] = min(s["stabilized"] for s in per_seed)
    secs = [s["seconds"] for s in per_seed if s["seconds"] is not None]
    row["train_seconds"] = float(np.median(secs)) if secs and method not in CLASSICAL else None
    return row


def _classical(name: str, cells: list[tuple[str, dict[str, Any], Any]], episodes: int) -> tuple[np.ndarray, np.ndarray]:
    costs, stable = [], []
    for _, env, build in cells:
        batch = rollout(build(name), episodes=episodes, seed=TEST_SEED, env_kwargs=env)
        costs.append(batch.cost)
        stable.append(stabilized_episodes(batch))
    return np.concatenate(costs), np.concatenate(stable)


def _scores(
    seed: int | None, cost: np.ndarray, stable: np.ndarray, refs: tuple[np.ndarray, np.ndarray], seconds: float | None
) -> dict:
    """The ratios against the steady-filter LQG (``total``, ``mean``) and the transient one (``*_transient``)."""
    out: dict[str, Any] = {"seed": seed}
    for suffix, ref in zip(("", "_transient"), refs, strict=True):
        out["total" + suffix] = float(cost.sum() / ref.sum())
        out["mean" + suffix] = float(np.mean(cost / ref))
    return {**out, "stabilized": float(stable.mean()), "seconds": seconds}


def table(rows: list[dict[str, Any]]) -> str:
    def ci(r: dict[str, Any], key: str) -> str:
        v, n = r.get(key), len(r["seeds"])
        if v is None:
            return "-"
        return f"{v[0]:.4f}" if n == 1 else f"{v[0]:.4f} [{v[1]:.4f}, {v[2]:.4f}]"

    lines = [
        "| task | method | seeds | total cost ratio vs LQG, IQM [95 % CI] "
        "| total cost ratio vs transient LQG, IQM [95 % CI] | mean per-episode ratio vs LQG, IQM [95 % CI] "
        "| mean per-episode ratio vs transient LQG, IQM [95 % CI] | stabilized (min over seeds) | train s (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    order = {t: i for i, t in enumerate(TASKS)}
    for r in sorted(rows, key=lambda r: (order[r["task"]], r.get("order", 0))):
        n = len(r["seeds"])
        secs = "-" if r["train_seconds"] is None else f"{r['train_seconds']:.1f}"
        lines.append(
            f"| {r['task']} | `{r['method']}` | {n if r['method'] not in CLASSICAL else '-'} "
            f"| {ci(r, 'total')} | {ci(r, 'total_transient')} | {ci(r, 'mean')} | {ci(r, 'mean_transient')} "
            f"| {r['stabilized_min']:.3f} | {secs} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", choices=TASKS)
    ap.add_argument(
        "--method",
        help="lqg, lqg_transient, hinf, clone:<basis>:<size>[:<k>[:<r>]][:key=value], ars:<scenario>[:<steps>]",
    )
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--episodes", type=int, default=None, help="per speed (default: 500 single, 100 per track speed)")
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--runs", type=Path, default=Path("runs/sensor-tasks"))
    ap.add_argument("--table", action="store_true", help="print the table of the recorded rows")
    args = ap.parse_args()
    if args.task and args.method:
        episodes = args.episodes or (500 if args.task == "single" else 100)
        row = measure(args.task, args.method, parse_seeds(args.seeds), episodes, args.runs)
        record(args.results, args.task, args.method, row)
        print(table([row]))
    if args.table:
        print(table(json.loads(args.results.read_text()) if args.results.is_file() else []))


def record(path: Path, task: str, method: str, row: dict[str, Any]) -> None:
    """Put ``row`` into the results file in place of the task's and method's earlier one: read, replaced and
    written under a lock on ``<path>.lock``, the file replaced whole, so that runs finishing at the same time
    keep each other's rows."""
    import fcntl
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(path.suffix + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = json.loads(path.read_text()) if path.is_file() else []
        old = [r for r in rows if (r["task"], r["method"]) == (task, method)]
        row["order"] = old[0].get("order", len(rows)) if old else len(rows)
        rows = [r for r in rows if (r["task"], r["method"]) != (task, method)] + [row]
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(rows, indent=1) + "\n")
        os.replace(tmp, path)


if __name__ == "__main__":
    main()
