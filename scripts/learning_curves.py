"""Learning curves of a benchmark run's trainings, a panel per track, and the step where each flattens.

    python scripts/learning_curves.py results/benchmark [more benchmark folders] --out docs/benchmark/curves.png

Reads every ``runs/<track>-<algo>-seed<k>/curve.json`` that ``flutter-env benchmark`` left in the
folders (the selection evaluations of each training: the total cost ratio on the run's own
episodes against its reference, with the env steps and the training seconds), plots the best
model so far against the env steps (median over seeds, their range shaded; log scales), and
prints a markdown table: per track and algorithm the seeds, the budget, the final best ratio,
the *flattening step* (the first evaluation whose best ratio so far is within ``--tolerance``,
default 2 %, of the final best: later steps gain less than that) and the median training
seconds. A curve that is still falling at its last evaluation flattens at its budget: the budget
may be too small. Selection episodes are not held-out episodes: these curves set budgets, the
benchmark's tables score the controllers.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

RUN = re.compile(r"^(?P<track>.+)-(?P<algo>[a-z0-9_]+)-seed(?P<seed>\d+)$")


def load(folders: list[Path]) -> dict[str, dict[str, list[list[dict[str, Any]]]]]:
    """``{track: {algo: [curve of each seed]}}`` of every run folder with a ``curve.json``."""
    out: dict[str, dict[str, list[list[dict[str, Any]]]]] = defaultdict(lambda: defaultdict(list))
    for folder in folders:
        runs = folder / "runs"
        if not runs.is_dir():
            raise SystemExit(f"{folder} has no runs/ folder (a benchmark output folder is expected)")
        for run in sorted(runs.iterdir()):
            m = RUN.match(run.name)
            path = run / "curve.json"
            if m and path.is_file():
                curve = json.loads(path.read_text(encoding="utf-8"))
                if curve:
                    out[m["track"]][m["algo"]].append(curve)
    return out


def best_so_far(curve: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, float]:
    """Env steps, the best selection ratio up to each evaluation, and the training seconds."""
    steps = np.array([float(e["timesteps"]) for e in curve])
    ratio = np.minimum.accumulate(np.array([float(e["eval_total_cost_ratio"]) for e in curve]))
    return steps, ratio, float(curve[-1]["seconds"])


def flattening(steps: np.ndarray, best: np.ndarray, tolerance: float) -> float:
    """The first step whose best ratio is within ``tolerance`` of the final one."""
    return float(steps[np.argmax(best <= best[-1] * (1.0 + tolerance))])


def table(data: dict[str, dict[str, list[list[dict[str, Any]]]]], tolerance: float) -> str:
    lines = [
        "| track | algorithm | seeds | budget (steps) | final best ratio (median) "
        f"| flattens at (steps, median; within {tolerance:.0%}) | training s (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    for track in sorted(data):
        for algo in sorted(data[track]):
            curves = [best_so_far(c) for c in data[track][algo]]
            budget = max(s[-1] for s, _, _ in curves)
            final = float(np.median([b[-1] for _, b, _ in curves]))
            flat = float(np.median([flattening(s, b, tolerance) for s, b, _ in curves]))
            secs = float(np.median([t for _, _, t in curves]))
            lines.append(
                f"| {track} | {algo} | {len(curves)} | {budget:,.0f} | {final:.4g} | {flat:,.0f} | {secs:.0f} |"
            )
    return "\n".join(lines)


def plot(data: dict[str, dict[str, list[list[dict[str, Any]]]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tracks = sorted(data)
    cols = min(3, len(tracks))
    rows = -(-len(tracks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.6 * cols, 7.0), 3.4 * rows + 0.4), squeeze=False)
    colors = {a: f"C{i}" for i, a in enumerate(sorted({a for t in data.values() for a in t}))}
    for ax, track in zip(axes.flat, tracks, strict=False):
        for algo, runs in sorted(data[track].items()):
            curves = [best_so_far(c) for c in runs]
            grid = np.unique(np.concatenate([s for s, _, _ in curves]))
            Y = np.array([b[np.clip(np.searchsorted(s, grid, side="right") - 1, 0, None)] for s, b, _ in curves])
            ax.plot(grid, np.median(Y, axis=0), color=colors[algo], label=f"{algo} ({len(curves)})", marker=".")
            if len(curves) > 1:
                ax.fill_between(grid, Y.min(axis=0), Y.max(axis=0), color=colors[algo], alpha=0.2, linewidth=0)
        ax.set_xscale("symlog", linthresh=1e4)  # (step 0: a distilled policy before its RL steps)
        ax.set_yscale("log")
        ax.axhline(1.0, color="0.5", linewidth=0.8)
        ax.set_title(f"track {track}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("best selection cost ratio so far")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(tracks) :]:
        ax.set_visible(False)
    fig.suptitle("Learning curves (selection episodes; median over seeds, range shaded)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="benchmark output folders (with runs/)")
    ap.add_argument("--out", type=Path, default=None, help="the figure (PNG); none if not given")
    ap.add_argument("--tolerance", type=float, default=0.02, help="of the final best ratio (default 0.02)")
    args = ap.parse_args()
    if not 0.0 < args.tolerance < 1.0:
        ap.error(f"--tolerance must be in (0, 1), got {args.tolerance}")
    data = load(args.folders)
    if not data:
        raise SystemExit("no runs with a curve.json in " + ", ".join(map(str, args.folders)))
    print(table(data, args.tolerance))
    if args.out is not None:
        plot(data, args.out)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
