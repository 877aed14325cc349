"""``flutter-env benchmark``: every controller on every track where it applies, on matched seeded episodes.

For each track of the set (:mod:`agents.benchmark.config`) the learned controllers are trained
on the track's plant (one run per algorithm and seed, reused when a complete run of the same
configuration exists), then every *cell* — track x scenario x controller x seed — runs the
same seeded episodes (``seed + i``, never used for training or selection) and is committed
to the results store (:mod:`agents.benchmark.store`) as soon as it is finished. A killed run
loses at most the cells in flight: ``--resume`` computes only the missing ones. The reports
are built from the store alone (:mod:`agents.benchmark.report`).

Cells and trainings run through :mod:`agents.workers` (sequential by default; Ray with
``workers`` or ``ray_address``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import BenchmarkSet, Scenario, Track
from agents.benchmark.controllers import NotApplicable, classical, learned, run_folder, trained_run
from agents.benchmark.store import ResultsStore
from agents.evaluation import episode_metrics, rollout
from agents.workers import iterate_tasks
from flutter_env.errors import InvalidParameterError

__all__ = ["cell_keys", "run_benchmark"]


def cell_keys(bset: BenchmarkSet) -> list[tuple[Track, Scenario, str, int]]:
    """Every cell of the set, in the order they run (classical ones with seed 0)."""
    out = []
    for track in bset.tracks:
        for sc in track.scenarios():
            for name in bset.controllers:
                for seed in (bset.seeds if name in bset.learned else (0,)):
                    out.append((track, sc, name, seed))
    return out


def _run_cell(bset: BenchmarkSet, track: Track, sc: Scenario, name: str, seed: int,
              run_dir: str | None) -> dict[str, Any]:  # fmt: skip
    row: dict[str, Any] = {"track": track.name, "scenario": sc.name, "controller": name, "seed": seed,
                           "flow_speed": sc.flow_speed, "flow_speed_ratio": sc.factor, "max_torque": sc.max_torque,
                           "init_scale": sc.init_scale, "episodes": bset.episodes}  # fmt: skip
    t0 = time.perf_counter()
    try:
        controller = learned(run_dir, track, sc) if run_dir is not None else classical(name, track, sc, bset)
    except NotApplicable as exc:
        return {**row, "applicable": False, "reason": str(exc)}
    batch = rollout(controller, episodes=bset.episodes, seed=bset.seed, env_kwargs=track.env_kwargs(sc))
    metrics = episode_metrics(batch)
    row.update(metrics)
    row.update(applicable=True, costs=batch.cost.tolist(), stabilized=_stabilized(batch).tolist(),
               seconds=time.perf_counter() - t0)  # fmt: skip
    stats = getattr(controller, "stats", None)
    if isinstance(stats, dict):
        row["controller_stats"] = {k: v for k, v in stats.items() if isinstance(v, (int, float, str))}
    return row


def _stabilized(batch: Any) -> np.ndarray:
    """Per episode: the ``stabilized`` criterion of :func:`agents.evaluation.episode_metrics`."""
    from agents.evaluation import stabilized_episodes

    return stabilized_episodes(batch)


def run_benchmark(
    bset: BenchmarkSet,
    out: str | Path,
    *,
    resume: bool = False,
    workers: int = 0,
    ray_address: str | None = None,
    log: Callable[[str], None] = print,
) -> ResultsStore:
    """Run (or with ``resume`` complete) the set into ``out``; the reports are written at the end."""
    from agents.benchmark.report import write_reports

    out = Path(out)
    store = ResultsStore(out)
    described = bset.describe()
    described.pop("source", None)
    have = store.keys()
    if have and not resume:
        raise InvalidParameterError(f"{out} already holds {len(have)} benchmark cells: continue them with --resume, "
                                    "or choose another --out")  # fmt: skip
    previous = store.meta("set")
    if previous is not None and previous != described:
        raise InvalidParameterError(f"{out} holds results of another benchmark set ({previous.get('name')!r}, "
                                    "different tracks, controllers or budgets): choose another --out")  # fmt: skip
    store.set_meta("set", described)
    store.set_meta("tracks", {t.name: {"description": t.description, "flutter_speed": t.flutter_speed,
                                       "speed_factors": list(t.speed_factors), "env": t.env, "eval_env": t.eval_env}
                              for t in bset.tracks})  # fmt: skip
    start = time.perf_counter()
    # 1. the learned controllers of each track, trained (or reused) first
    runs: dict[tuple[str, str, int], str] = dict(store.meta("runs", {}) and {
        (k.split("|")[0], k.split("|")[1], int(k.split("|")[2])): v for k, v in store.meta("runs").items()})
    wanted = [(t, a, s) for t in bset.tracks for a in bset.learned for s in bset.seeds]
    missing_cells = {(t.name, sc.name, c, s) for t, sc, c, s in cell_keys(bset)} - have
    needed = [(t, a, s) for t, a, s in wanted if any(k[0] == t.name and k[2] == a and k[3] == s
                                                      for k in missing_cells)]  # fmt: skip
    if needed:
        tasks = [{"out": str(out), "run_dir": str(run_folder(out, t, a, s)), "algo": a, "seed": s,
                  "env_kwargs": t.training_kwargs(), "learning": bset.learning.get(a, {}), "track": t.name}
                 for t, a, s in needed]  # fmt: skip
        log(f"training {len(tasks)} learned controller(s) (reused where a complete run of the same config exists)")
        for task, result in iterate_tasks(trained_run, tasks, workers=workers, ray_address=ray_address):
            if isinstance(result, BaseException):
                log(f"  {task['track']} {task['algo']} seed {task['seed']}: FAILED ({result}); its cells are skipped")
                continue
            key = (task["track"], task["algo"], task["seed"])
            runs[key] = result["run_dir"]
            how = "reused" if result["reused"] else f"trained in {result.get('train_seconds') or 0:.0f} s"
            log(f"  {task['track']} {task['algo']} seed {task['seed']}: {how} -> {result['run_dir']}")
        store.set_meta("runs", {f"{k[0]}|{k[1]}|{k[2]}": v for k, v in runs.items()})
    # 2. the cells not in the store
    todo = [(t, sc, c, s) for t, sc, c, s in cell_keys(bset) if (t.name, sc.name, c, s) not in have]
    todo = [x for x in todo if x[2] not in bset.learned or (x[0].name, x[2], x[3]) in runs]
    log(f"benchmark {bset.name}: {len(have)} cells in the store, {len(todo)} to run")
    cell_tasks = [{"set": bset, "track": t.name, "scenario": sc.name, "controller": c, "seed": s,
                   "run_dir": runs.get((t.name, c, s))} for t, sc, c, s in todo]  # fmt: skip
    for task, result in iterate_tasks(_cell_task, cell_tasks, workers=workers, ray_address=ray_address):
        if isinstance(result, BaseException):
            log(f"  cell {_describe_cell(task)} FAILED: {result!r}")
            continue
        store.put((task["track"], task["scenario"], task["controller"], task["seed"]), result)  # committed at once
    store.set_meta("seconds", float(store.meta("seconds", 0.0)) + time.perf_counter() - start)
    write_reports(out, store)
    log(f"benchmark {bset.name}: {len(store)} cells in {time.perf_counter() - start:.1f} s -> {out}")
    return store


def _cell_task(task: dict[str, Any]) -> dict[str, Any]:
    bset: BenchmarkSet = task["set"]
    track = next(t for t in bset.tracks if t.name == task["track"])
    sc = next(s for s in track.scenarios() if s.name == task["scenario"])
    return _run_cell(bset, track, sc, task["controller"], task["seed"], task["run_dir"])


def _describe_cell(task: dict[str, Any]) -> str:
    return f"{task['track']} / {task['scenario']} / {task['controller']} seed {task['seed']}"


def _describe_training(task: dict[str, Any]) -> str:
    return f"training {task['track']} {task['algo']} seed {task['seed']}"
