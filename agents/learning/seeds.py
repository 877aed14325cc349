"""Several runs (algorithm x scenario x seed) as worker tasks, and their statistics across seeds.

:func:`sweep_tasks` lays the runs out in a parent folder (``<out>/<algo>[-<scenario>]/seed<k>``),
:func:`run_sweep_task` trains (or reuses, or resumes) one and scores it on the held-out test
episodes (seeds ``TEST_SEED + i``, never used for selection), and :func:`aggregate` reports,
per algorithm and scenario, the interquartile mean over seeds of both cost ratios with a 95 %
stratified-bootstrap interval (rliable), the stabilized share, the time to reach a total cost
ratio of 1.05 on the held-out set, a performance profile and the learning curves
(``aggregate.json``, ``aggregate.md``, ``profile.png``, ``curves.png``).

The two ratios: ``total_cost_ratio = sum J / sum J_LQR`` over the episodes (the costly
episodes weigh most), and ``cost_ratio``, the mean of the per-episode ratios ``J / J_LQR``.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.storage import replacing, write_json, write_text
from flutter_env.errors import InvalidParameterError, require

__all__ = [
    "TARGET",
    "aggregate",
    "format_table",
    "iqm_interval",
    "parse_seeds",
    "run_sweep_task",
    "sweep_tasks",
    "time_to_target",
]

#: The total cost ratio whose first crossing on the held-out set is the "time to target".
TARGET = 1.05


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``"0,3,7"`` and ``"0-2,9"`` too (each seed once, in order)."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if m is None:
            raise InvalidParameterError(f"--seeds takes 'A-B' or 'A,B,C' of integers >= 0, got {text!r}")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise InvalidParameterError(f"--seeds range {part!r} must have A <= B")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    return seeds


def group_name(algo: str, scenario: str | None) -> str:
    return algo + (f"-{scenario}" if scenario else "")


def sweep_tasks(
    out: str | Path, algos: Sequence[str], scenarios: Sequence[str | None], seeds: Sequence[int], **common: Any
) -> list[dict[str, Any]]:
    """One task (plain data) per ``(algo, scenario, seed)``; ``common`` goes to :func:`run_sweep_task`."""
    out = Path(out)
    return [
        {
            "name": f"{group_name(a, sc)} seed {s}",
            "algo": a,
            "scenario": sc,
            "seed": int(s),
            "run_dir": str(out / group_name(a, sc) / f"seed{s}"),
            **common,
        }
        for a in algos
        for sc in scenarios
        for s in seeds
    ]


def run_sweep_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Train (reuse a complete, resume an interrupted one with ``resume``) and score one run: a worker task.

    ``task`` keys: ``algo``, ``scenario``, ``seed``, ``run_dir``, and optionally ``config`` (file),
    ``trust_config``, ``env_kwargs``, ``timesteps``, ``resume`` and :func:`agents.learning.train.train`'s keywords
    under ``train`` (``test_episodes``, ``curve_episodes``, ``eval_freq``, ...).
    """
    from agents.learning.config import load_config
    from agents.learning.train import check_env_kwargs, train
    from agents.storage import is_complete

    config = load_config(
        task.get("config"),
        env_id=task.get("env", "TwoPlateWing-v0"),
        scenario=task.get("scenario"),
        algo=task["algo"],
        trust_config=bool(task.get("trust_config")),
    )
    config.env_kwargs.update(dict(task.get("env_kwargs") or {}))
    check_env_kwargs(config.env_kwargs)
    run_dir = Path(task["run_dir"])
    kwargs = dict(task.get("train") or {})
    kwargs.setdefault("progress_bar", False)
    # --resume over a sweep: continue the interrupted runs, reuse the complete ones, train the missing ones
    resume = bool(task.get("resume")) and (run_dir / "run.json").is_file() and not is_complete(run_dir)
    result = train(
        config,
        run_dir,
        seed=int(task["seed"]),
        timesteps=task.get("timesteps"),
        resume=resume,
        command=task.get("command"),
        **kwargs,
    )
    ev = result.evaluation or {}
    return {
        "algo": task["algo"],
        "scenario": task.get("scenario"),
        "seed": int(task["seed"]),
        "run_dir": str(run_dir),
        "reused": result.reused,
        "resumed_from": result.resumed_from,
        "train_seconds": result.wall_time,
        "timesteps": result.timesteps,
        "reference": ev.get("reference"),
        "episodes": ev.get("episodes"),
        "total_cost_ratio": ev.get("total_cost_ratio"),
        "cost_ratio": ev.get("cost_ratio"),
        "stabilized_rate": (ev.get("policy") or {}).get("stabilized_rate"),
        "episode_cost_ratios": ev.get("episode_cost_ratios"),
        "curve": result.curve,
        "time_to_target": time_to_target(result.curve),
    }


def time_to_target(curve: Sequence[Mapping[str, Any]], target: float = TARGET) -> float | None:
    """Training seconds until the best model so far first scores ``<= target`` on the held-out set."""
    for entry in curve:
        ratio = entry.get("best_test_total_cost_ratio")
        if ratio is not None and ratio <= target:
            return float(entry["seconds"])
    return None


def iqm_interval(values: Any, reps: int = 20_000, seed: int = 0) -> tuple[float, float, float]:
    """Interquartile mean over runs and its 95 % stratified-bootstrap interval (rliable): (IQM, low, high).

    ``values``: one score per run, or a (runs, tasks) matrix (the bootstrap resamples runs within each task).
    """
    require("rliable", "train")
    from rliable import library as rly

    # (rliable's metrics.aggregate_iqm is scipy's trim_mean; :func:`iqm` is the same arithmetic, faster)
    scores = np.asarray(values, dtype=float)
    scores = scores.reshape(-1, 1) if scores.ndim < 2 else scores  # (runs, tasks)
    # rliable's stratified bootstrap draws its indices from numpy's *global* generator (np.random.choice),
    # whatever random_state says: seed that for the call and put it back, so that the interval is reproducible
    saved = np.random.get_state()  # noqa: NPY002  (the legacy generator rliable uses)
    try:
        np.random.seed(seed)  # noqa: NPY002
        with warnings.catch_warnings():  # arch's notice about rliable's RandomState argument
            warnings.simplefilter("ignore", FutureWarning)
            point, interval = rly.get_interval_estimates(
                {"x": scores}, lambda s: np.array([iqm(s)]), reps=reps, random_state=np.random.RandomState(seed)
            )
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def iqm(scores: Any) -> float:
    """The interquartile mean of all entries: ``scipy.stats.trim_mean(scores.ravel(), 0.25)`` (what
    ``rliable.metrics.aggregate_iqm`` computes), without scipy's per-call wrapper, which made the
    bootstrap's 20 000 calls cost half a minute."""
    a = np.asarray(scores, dtype=float).ravel()
    lo = int(0.25 * a.size)
    hi = a.size - lo
    if lo >= hi:
        raise InvalidParameterError(f"iqm needs at least one score, got {a.size}")
    return float(np.mean(np.partition(a, (lo, hi - 1))[lo:hi]))


def _median(values: Sequence[float | None]) -> float | None:
    """Median over seeds; a seed that never reached the target counts as infinitely late."""
    if not values:
        return None
    arr = np.array([np.inf if v is None else v for v in values], dtype=float)
    m = float(np.median(arr))
    return None if not np.isfinite(m) else m


def aggregate(results: Sequence[Mapping[str, Any]], out: str | Path | None = None) -> dict[str, Any]:
    """Statistics across seeds per ``(algo, scenario)``; with ``out``, the files and plots written there."""
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault(group_name(r["algo"], r.get("scenario")), []).append(r)
    summary: dict[str, Any] = {"target": TARGET, "groups": {}}
    for name, runs in groups.items():
        runs = sorted(runs, key=lambda r: r["seed"])
        scored = [r for r in runs if r.get("total_cost_ratio") is not None]
        entry: dict[str, Any] = {
            "algo": runs[0]["algo"],
            "scenario": runs[0].get("scenario"),
            "seeds": [r["seed"] for r in runs],
            "reference": scored[0].get("reference") if scored else None,
            "episodes": scored[0].get("episodes") if scored else None,
            "per_seed": [
                {
                    k: r.get(k)
                    for k in (
                        "seed",
                        "total_cost_ratio",
                        "cost_ratio",
                        "stabilized_rate",
                        "train_seconds",
                        "time_to_target",
                        "timesteps",
                        "run_dir",
                    )
                }
                for r in runs
            ],
        }
        if scored:
            for key in ("total_cost_ratio", "cost_ratio"):
                iqm, lo, hi = iqm_interval([r[key] for r in scored])
                entry[key] = {"iqm": iqm, "ci95": [lo, hi], "median": float(np.median([r[key] for r in scored]))}
            entry["stabilized_rate"] = {
                "min": min(r["stabilized_rate"] for r in scored),
                "mean": float(np.mean([r["stabilized_rate"] for r in scored])),
            }
            entry["all_stabilized"] = all(r["stabilized_rate"] == 1.0 for r in scored)
        entry["time_to_target"] = {
            "median": _median([r.get("time_to_target") for r in runs]),
            "reached": sum(r.get("time_to_target") is not None for r in runs),
        }
        entry["train_seconds_median"] = float(np.median([r["train_seconds"] for r in runs]))
        summary["groups"][name] = entry
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "aggregate.json", summary)
        write_text(out / "aggregate.md", format_table(summary) + "\n")
        ratios = {n: [r["episode_cost_ratios"] for r in groups[n] if r.get("episode_cost_ratios")] for n in groups}
        if any(ratios.values()):
            plot_profile({n: v for n, v in ratios.items() if v}, out / "profile.png")
        curves = {n: [r["curve"] for r in groups[n] if r.get("curve")] for n in groups}
        if any(any(e.get("best_test_total_cost_ratio") is not None for c in cs for e in c) for cs in curves.values()):
            plot_curves(curves, out / "curves.png")
        summary["files"] = [
            str(out / f) for f in ("aggregate.json", "aggregate.md", "profile.png", "curves.png") if (out / f).exists()
        ]
    return summary


def _fmt(x: Any, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def format_table(summary: Mapping[str, Any]) -> str:
    """The aggregate as a markdown table."""
    lines = [
        f"| run | seeds | IQM sum J / sum J_ref [95% CI] | IQM mean J / J_ref [95% CI] | stabilized (min over "
        f"seeds) | time to <= {summary['target']:g} (median) | train s (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, g in summary["groups"].items():
        tot, mean = g.get("total_cost_ratio"), g.get("cost_ratio")
        t = g["time_to_target"]
        cell = (
            f"{_fmt(t['median'], 1)} s ({t['reached']}/{len(g['seeds'])} reached)"
            if t["median"] is not None
            else f"not reached ({t['reached']}/{len(g['seeds'])})"
        )
        against = f"vs {g['reference']}, {g['episodes']} ep." if g.get("reference") is not None else "no held-out test"
        lines.append(
            f"| {name} ({against}) | {len(g['seeds'])} | "
            f"{_fmt(tot and tot['iqm'], 4)} [{_fmt(tot and tot['ci95'][0], 4)}, {_fmt(tot and tot['ci95'][1], 4)}] | "
            f"{_fmt(mean and mean['iqm'], 4)} [{_fmt(mean and mean['ci95'][0], 4)}, "
            f"{_fmt(mean and mean['ci95'][1], 4)}] | "
            f"{_fmt(g.get('stabilized_rate', {}).get('min'))} | {cell} | {_fmt(g['train_seconds_median'], 1)} |"
        )
    return "\n".join(lines)


def _figure(width: float = 7.0, height: float = 4.5) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def plot_profile(ratios: Mapping[str, Sequence[Sequence[float]]], path: Path, reps: int = 500) -> None:
    """Performance profile: share of the (seed, episode) pairs with ``J / J_ref <= tau``, with a 95 % band.

    The band is rliable's stratified bootstrap over seeds (episodes are the tasks).
    """
    require("rliable", "train")
    require("matplotlib", "train")
    from rliable import library as rly

    lo = 0.98
    hi = max(
        1.3,
        min(
            3.0, max(float(np.quantile(np.concatenate([np.ravel(v) for v in runs]), 0.99)) for runs in ratios.values())
        ),
    )
    taus = np.linspace(lo, hi, 121)
    # rliable counts scores above tau: with scores -ratio and thresholds -tau that is ratio below tau
    scores = {
        name: -np.array([np.asarray(r, dtype=float) for r in runs])
        for name, runs in ratios.items()
        if len({len(r) for r in runs}) == 1
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        profiles, bands = rly.create_performance_profile(scores, -taus, reps=reps)
    fig = _figure()
    ax = fig.subplots()
    for name in scores:
        line = ax.plot(taus, profiles[name], label=name)[0]
        ax.fill_between(taus, bands[name][0], bands[name][1], color=line.get_color(), alpha=0.2, linewidth=0)
    ax.axvline(1.0, color="0.5", linewidth=0.8)
    ax.set_xlabel(r"$\tau$ (episode cost / reference cost)")
    ax.set_ylabel(r"share of episodes with $J / J_{ref} \leq \tau$")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(lo, hi)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title("Performance profile on the held-out episodes (all seeds; 95 % bootstrap band)")
    with replacing(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)


def plot_curves(curves: Mapping[str, Sequence[Sequence[Mapping[str, Any]]]], path: Path) -> None:
    """Held-out total cost ratio of the best model so far against training seconds: median and range over seeds.

    Left the whole range (log scale), right a zoom on ``1 .. 1.3`` around the target.
    """
    require("matplotlib", "train")
    fig = _figure(11.0, 4.5)
    axes = fig.subplots(1, 2)
    t_max = max((e["seconds"] for cs in curves.values() for c in cs for e in c), default=1.0)
    grid = np.linspace(0.0, t_max, 400)
    for name, runs in curves.items():
        rows = []
        for curve in runs:
            points = [
                (e["seconds"], e["best_test_total_cost_ratio"])
                for e in curve
                if e.get("best_test_total_cost_ratio") is not None
            ]
            if not points:
                continue
            t, y = np.array(points).T
            idx = np.searchsorted(t, grid, side="right") - 1  # step function: the best model so far
            rows.append(np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan))
        if not rows:
            continue
        Y = np.array(rows)
        ok = np.isfinite(Y).all(axis=0)  # from the time every seed has a best model
        if not ok.any():
            continue
        color = None
        for ax in axes:
            line = ax.plot(grid[ok], np.median(Y[:, ok], axis=0), color=color, label=f"{name} (median of {len(rows)})")[
                0
            ]
            color = line.get_color()
            ax.fill_between(grid[ok], Y[:, ok].min(axis=0), Y[:, ok].max(axis=0), color=color, alpha=0.2, linewidth=0)
    for ax in axes:
        ax.axhline(TARGET, color="0.3", linestyle="--", linewidth=0.8, label=f"target {TARGET:g}")
        ax.axhline(1.0, color="0.5", linewidth=0.8)
        ax.set_xlabel("training time on this machine (s; held-out evaluations excluded)")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("sum J / sum J_ref of the best model so far")
    axes[0].set_title("Learning curves: median and range over seeds")
    axes[1].set_ylim(0.99, 1.3)
    axes[1].set_title("the same, near the target")
    axes[1].legend(loc="upper right")
    with replacing(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
