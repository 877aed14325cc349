"""``flutter-env benchmark``: every controller on every track where it applies, on matched seeded episodes.

For each track of the set (:mod:`agents.benchmark.config`) the learned controllers are trained
on the track's plant (one run per algorithm and seed, reused when a complete run of the same
configuration exists), then every *cell* — track x scenario x controller x seed — runs the
same seeded episodes (``seed + i``, never used for training or selection) and is committed
to the results store (:mod:`agents.benchmark.store`) as soon as it is finished. A killed run
loses at most the cells in flight: ``--resume`` computes only the missing ones. The reports
are built from the store alone (:mod:`agents.benchmark.report`).

Cells and trainings run through :mod:`agents.workers` (sequential by default; Ray with
``workers`` or ``ray_address``). While they run, :mod:`agents.benchmark.progress` prints a line
every few seconds at most: the trainings' steps done of their budgets and the cells done of
those to run, each with the elapsed and the estimated remaining time. A cell that fails (and
the cells of a training that failed) is recorded in the store as failed, with its message:
the report lists it, ``--resume`` runs it again. One process at a time writes into a folder
(:func:`agents.storage.exclusive_lock`); every run records its provenance (version, commit,
machine, libraries: :func:`agents.storage.provenance`, and the Ray address or workers it used) in the
store's ``provenance`` list, and every cell the Ray node it ran on (``node``, ``None`` in this process).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import BenchmarkSet, Scenario, Track
from agents.benchmark.controllers import NotApplicable, classical, learned, run_folder, trained_run
from agents.benchmark.progress import Progress, TrainingWatch
from agents.benchmark.store import ResultsStore, config_hash
from agents.evaluation import episode_metrics, rollout
from agents.storage import exclusive_lock, provenance, remove_stale_partials
from agents.workers import TaskError, iterate_tasks, node_id
from flutter_env.errors import InvalidParameterError

__all__ = ["cell_keys", "parse_shard", "run_benchmark"]


def cell_keys(bset: BenchmarkSet, shard: tuple[int, int] | None = None) -> list[tuple[Track, Scenario, str, int]]:
    """Every cell of the set, in the order they run (classical ones with seed 0).

    ``shard=(k, n)``: only the cells of shard ``k`` of ``n``: the ``(track, controller, seed)`` groups are
    numbered in this order and group ``i`` belongs to shard ``i % n`` (a learned controller's training is
    in one shard only). The ``n`` shards' stores, merged (``flutter-env report --merge``), hold the whole set.
    """
    out = []
    for track in bset.tracks:
        for sc in track.all_scenarios():
            for name in bset.controllers:
                for seed in bset.seeds if name in bset.learned else (0,):
                    out.append((track, sc, name, seed))
    if shard is None:
        return out
    k, n = shard
    groups: dict[tuple[str, str, int], int] = {}
    for t, _, c, s in out:
        groups.setdefault((t.name, c, s), len(groups))
    return [x for x in out if groups[(x[0].name, x[2], x[3])] % n == k]


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` (0 <= K < N) as ``(K, N)``."""
    try:
        k, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise InvalidParameterError(f"--shard must be K/N with integers 0 <= K < N, got {text!r}") from None
    if not 0 <= k < n:
        raise InvalidParameterError(f"--shard must be K/N with integers 0 <= K < N, got {text!r}")
    return k, n


def _run_cell(
    bset: BenchmarkSet, track: Track, sc: Scenario, name: str, seed: int, run_dir: str | None
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "track": track.name,
        "scenario": sc.name,
        "controller": name,
        "seed": seed,
        "flow_speed": sc.flow_speed,
        "flow_speed_ratio": sc.factor,
        "max_torque": sc.max_torque,
        "init_scale": sc.init_scale,
        "split": "test" if sc.test else "train",
        "episodes": bset.episodes,
    }
    t0 = time.perf_counter()
    try:
        controller = learned(run_dir, track, sc) if run_dir is not None else classical(name, track, sc, bset)
    except NotApplicable as exc:
        return {**row, "applicable": False, "reason": str(exc)}
    batch = rollout(controller, episodes=bset.episodes, seed=bset.seed, env_kwargs=track.env_kwargs(sc))
    metrics = episode_metrics(batch)
    row.update(metrics)
    row.update(_loads(batch, track))
    row.update(
        applicable=True,
        node=node_id(),  # the Ray node it ran on (None: this process, no Ray)
        costs=batch.cost.tolist(),
        stabilized=_stabilized(batch).tolist(),
        seconds=time.perf_counter() - t0,
    )
    if _is_showcase(track, sc):  # one matched episode to plot, and the bending spectrum under turbulence
        row["showcase"] = _showcase(batch)
    stats = getattr(controller, "stats", None)
    if isinstance(stats, dict):
        row["controller_stats"] = {k: v for k, v in stats.items() if isinstance(v, (int, float, str))}
    return row


def _loads(batch: Any, track: Track) -> dict[str, float]:
    """Load alleviation: RMS and peak of the root bending angle phi1 and of its spring moment ``k1 phi1``
    (nondimensional, the root torque-equivalent), over every step of every episode."""
    from flutter_env.params import get_preset

    phi1 = batch.states[:, :, 0]
    k1 = get_preset(track.preset).k1
    rms = float(np.sqrt(np.nanmean(phi1**2)))
    peak = float(np.nanmax(np.abs(phi1)))
    return {"rms_bending": rms, "peak_bending": peak, "rms_root_moment": k1 * rms, "peak_root_moment": k1 * peak}


def _is_showcase(track: Track, sc: Scenario) -> bool:
    """The scenario whose episode 0 is kept: the speed nearest 4 u_f, the nominal torque, the smallest scale."""
    f = min(track.speed_factors, key=lambda x: abs(x - 4.0))
    m = min(track.max_torques, key=lambda x: abs(x - 0.2))
    return not sc.test and sc.factor == f and sc.max_torque == m and sc.init_scale == min(track.init_scales)


def _showcase(batch: Any) -> dict[str, Any]:
    """Episode 0 (angles and torques, 6 digits) and the mean power spectral density of phi1 (Welch)."""
    from scipy.signal import welch

    n = int(batch.steps[0])
    angles = np.round(batch.states[: n + 1, 0, :4], 6).tolist()
    torques = np.round(batch.torques[:n, 0], 6).tolist()
    phi1 = batch.states[:, :, 0]
    ok = ~np.isnan(phi1).any(axis=0)
    psd_f, psd = (np.array([]), np.array([]))
    if ok.any():
        psd_f, p = welch(phi1[:, ok].T, fs=1.0 / batch.dt, nperseg=min(256, phi1.shape[0]), axis=-1)
        psd = p.mean(axis=0)
    return {
        "dt": batch.dt,
        "angles": angles,
        "torques": torques,
        "terminated": bool(batch.terminated[0]),
        "cost": float(batch.cost[0]),
        "psd_frequency": psd_f.tolist(),
        "psd_phi1": psd.tolist(),
    }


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
    progress_every: float = 5.0,
    shard: tuple[int, int] | None = None,
) -> ResultsStore:
    """Run (or with ``resume`` complete) the set into ``out``; the reports are written at the end.

    ``progress_every``: seconds between two progress lines at least. ``shard=(k, n)``: only the cells of
    shard ``k`` of ``n`` (:func:`cell_keys`; the report counts the others as not run). Raises
    :class:`agents.storage.FolderLockedError` if another process is writing into ``out``. Failed
    cells do not raise: they are in ``store.failures()`` and in the report's ``status``.
    """
    out = Path(out)
    with exclusive_lock(out, "benchmark"):
        return _run_benchmark(bset, out, resume, workers, ray_address, log, progress_every, shard)


def _failure(result: BaseException) -> str:
    return result.cause if isinstance(result, TaskError) else f"{type(result).__name__}: {result}"


def _budget(bset: BenchmarkSet, algo: str, track: str) -> int:
    spec = bset.learning_spec(algo, track)
    if spec.get("timesteps") is not None:
        return int(spec["timesteps"])
    from agents.learning.config import load_config

    return int(load_config(spec.get("config"), scenario=spec.get("scenario"), algo=algo).n_timesteps)


def _run_benchmark(
    bset: BenchmarkSet,
    out: Path,
    resume: bool,
    workers: int,
    ray_address: str | None,
    log: Callable[[str], None],
    every: float,
    shard: tuple[int, int] | None = None,
) -> ResultsStore:
    from agents.benchmark.report import write_reports

    store = ResultsStore(out)
    for folder in [out, *sorted(p for p in (out / "runs").glob("*") if p.is_dir())]:  # killed writers' temporaries
        remove_stale_partials(folder)
    described = bset.describe()
    described.pop("source", None)
    have = store.keys()
    if have and not resume:
        raise InvalidParameterError(
            f"{out} already holds {len(have)} benchmark cells: continue them with --resume, or choose another --out"
        )
    previous = store.meta("set")
    if previous is not None and previous != described:
        raise InvalidParameterError(
            f"{out} holds results of another benchmark set ({previous.get('name')!r}, "
            "different tracks, controllers or budgets): choose another --out"
        )
    store.set_meta("set", described)
    store.set_meta("config_hash", config_hash(described))
    store.set_meta(
        "tracks",
        {
            t.name: {
                "description": t.description,
                "flutter_speed": t.flutter_speed,
                "speed_factors": list(t.speed_factors),
                "env": t.env,
                "eval_env": t.eval_env,
                "test_split": None if t.test_split is None else t.test_split.describe(),
            }
            for t in bset.tracks
        },
    )
    where = {"ray_address": ray_address, "workers": workers, "shard": None if shard is None else list(shard)}
    store.set_meta("provenance", [*store.meta("provenance", []), {**provenance(), **where}])
    start, before = time.perf_counter(), float(store.meta("seconds", 0.0) or 0.0)

    def clock() -> None:  # the run time so far, kept at every finished unit so that a stopped sitting counts
        store.set_meta("seconds", before + time.perf_counter() - start)

    # 1. the learned controllers of each track, trained (or reused) first
    runs: dict[tuple[str, str, int], str] = dict(
        store.meta("runs", {})
        and {(k.split("|")[0], k.split("|")[1], int(k.split("|")[2])): v for k, v in store.meta("runs").items()}
    )
    wanted = [(t, a, s) for t in bset.tracks for a in bset.learned for s in bset.seeds]
    missing_cells = {(t.name, sc.name, c, s) for t, sc, c, s in cell_keys(bset, shard)} - have
    needed = [(t, a, s) for t, a, s in wanted if any(k[0] == t.name and k[2] == a and k[3] == s for k in missing_cells)]
    if needed:
        progress_dir = out / "runs" / ".progress"
        tasks = [
            {
                "out": str(out),
                "run_dir": str(run_folder(out, t, a, s)),
                "algo": a,
                "seed": s,
                "env_kwargs": t.training_kwargs(),
                "learning": bset.learning_spec(a, t.name),
                "track": t.name,
                "progress_file": str(progress_dir / f"{t.name}-{a}-seed{s}.json"),
            }
            for t, a, s in needed
        ]
        budgets = {(t.name, a, s): _budget(bset, a, t.name) for t, a, s in needed}
        log(f"training {len(tasks)} learned controller(s) (reused where a complete run of the same config exists)")
        steps = Progress("training", sum(budgets.values()), unit="steps", log=log, every=every)
        files = {(x["track"], x["algo"], x["seed"]): Path(x["progress_file"]) for x in tasks}
        with TrainingWatch(steps, files, budgets, every=max(every, 0.5)) as watch:
            for task, result in iterate_tasks(trained_run, tasks, workers=workers, ray_address=ray_address):
                key = (task["track"], task["algo"], task["seed"])
                if isinstance(result, BaseException):
                    log(
                        f"  {task['track']} {task['algo']} seed {task['seed']}: FAILED ({_failure(result)}); its "
                        "cells are recorded as failed"
                    )
                    for k in sorted(missing_cells):
                        if (k[0], k[2], k[3]) == key:
                            store.put_failure(k, f"its training failed: {_failure(result)}")
                    watch.finished(key, reused=True)
                    continue
                runs[key] = result["run_dir"]
                how = "reused" if result["reused"] else f"trained in {result.get('train_seconds') or 0:.0f} s"
                log(f"  {task['track']} {task['algo']} seed {task['seed']}: {how} -> {result['run_dir']}")
                watch.finished(key, reused=bool(result["reused"]))
                clock()
        store.set_meta("runs", {f"{k[0]}|{k[1]}|{k[2]}": v for k, v in runs.items()})
    # 2. the closed-loop loci of the linear designs (made at the track's design factor u_f), learned ones linearized
    for t in bset.tracks:
        if store.meta(f"loci:{t.name}") is None:
            store.set_meta(f"loci:{t.name}", _loci(bset, t, runs))
    # 3. the cells not in the store
    todo = [(t, sc, c, s) for t, sc, c, s in cell_keys(bset, shard) if (t.name, sc.name, c, s) not in have]
    todo = [x for x in todo if x[2] not in bset.learned or (x[0].name, x[2], x[3]) in runs]
    log(f"benchmark {bset.name}: {len(have)} cells in the store, {len(todo)} to run")
    cell_tasks = [
        {
            "set": bset,
            "track": t.name,
            "scenario": sc.name,
            "controller": c,
            "seed": s,
            "run_dir": runs.get((t.name, c, s)),
        }
        for t, sc, c, s in todo
    ]
    cells = Progress("cells", len(cell_tasks), log=log, every=every)
    done = failed = 0
    for task, result in iterate_tasks(_cell_task, cell_tasks, workers=workers, ray_address=ray_address):
        key = (task["track"], task["scenario"], task["controller"], task["seed"])
        done += 1
        if isinstance(result, BaseException):
            failed += 1
            log(f"  cell {_describe_cell(task)} FAILED: {_failure(result)}")
            store.put_failure(key, _failure(result))
        else:
            store.put(key, result)  # committed at once
        clock()
        cells.update(done, f"{failed} failed" if failed else "", force=done == len(cell_tasks))
    clock()
    write_reports(out, store)
    n_failed = len(store.failures())
    log(
        f"benchmark {bset.name}: {len(store)} cells in {time.perf_counter() - start:.1f} s -> {out}"
        + (f"; {n_failed} cell(s) FAILED (listed in {out / 'results.md'})" if n_failed else "")
    )
    return store


def _loci(bset: BenchmarkSet, track: Track, runs: dict[tuple[str, str, int], str]) -> dict[str, Any]:
    """Growth rate ``max log|z| / dt`` of the sampled closed loop versus flow speed, per linear design.

    Each design is made once, at the track's design factor times u_f on the nominal model, and flown at every
    speed of the sweep; a learned controller is linearized at rest (``K_pi``, state tracks only).
    Where the loop crosses 0 is its closed-loop flutter (or divergence) speed.
    """
    from agents.controllers.margins import closed_loop_matrix, linear_feedback
    from flutter_env.plant.config import EnvConfig
    from flutter_env.plant.kernel import Kernel

    speeds = np.linspace(0.2, 1.5 * max(track.speed_factors), 60) * track.flutter_speed
    factor = bset.design_factor(track)
    design = factor * track.flutter_speed
    sc = Scenario(track.name, factor, design, max(track.max_torques), min(track.init_scales))
    kernel = Kernel(EnvConfig(**track.env_kwargs(sc, evaluation=False)))
    out: dict[str, Any] = {"u_over_uf": (speeds / track.flutter_speed).tolist(), "design_factor": factor, "growth": {}}
    feedbacks: dict[str, Any] = {}
    for name in ("lqr_fixed", "lqg", "hinf"):
        if name not in bset.controllers:
            continue
        try:
            c = classical("lqr" if name == "lqr_fixed" else name, track, sc, bset)
            feedbacks[name] = linear_feedback(c)
        except (NotApplicable, Exception):
            continue
    dt = kernel.cfg.dt
    for name, fb in feedbacks.items():
        g = []
        for u in speeds:
            ev = np.linalg.eigvals(closed_loop_matrix(kernel.linear_model(float(u)), fb))
            g.append(float(np.log(np.abs(ev).max()) / dt))
        out["growth"][name] = g
    g_open = []
    for u in speeds:
        g_open.append(float(np.log(np.abs(np.linalg.eigvals(kernel.linear_model(float(u)).discrete.Ad)).max()) / dt))
    out["growth"]["open_loop"] = g_open
    if track.observes_state:
        from agents.controllers.margins import static_feedback
        from agents.learning.policy_io import linearize, load_policy

        for (tname, algo, seed), run_dir in sorted(runs.items()):
            if tname != track.name or seed != min(bset.seeds):
                continue
            try:
                policy = load_policy(run_dir)
                g = []
                for u in speeds:
                    model = kernel.linear_model(float(u))
                    fb = static_feedback(linearize(policy, float(u)), model)
                    ev = np.linalg.eigvals(closed_loop_matrix(model, fb))
                    g.append(float(np.log(np.abs(ev).max()) / dt))
                out["growth"][algo] = g
            except Exception:
                continue
    return out


def _cell_task(task: dict[str, Any]) -> dict[str, Any]:
    bset: BenchmarkSet = task["set"]
    track = next(t for t in bset.tracks if t.name == task["track"])
    sc = next(s for s in track.all_scenarios() if s.name == task["scenario"])
    return _run_cell(bset, track, sc, task["controller"], task["seed"], task["run_dir"])


def _describe_cell(task: dict[str, Any]) -> str:
    return f"{task['track']} / {task['scenario']} / {task['controller']} seed {task['seed']}"


def _describe_training(task: dict[str, Any]) -> str:
    return f"training {task['track']} {task['algo']} seed {task['seed']}"
