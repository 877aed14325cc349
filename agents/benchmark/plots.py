"""Benchmark figures (matplotlib object API on the Agg canvas; no global backend state)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COLORS", "plot_stabilized"]

COLORS = {"open_loop": "0.45", "lqr_fixed": "tab:blue", "lqr": "tab:green", "lqg": "tab:olive", "mpc": "tab:cyan",
          "hinf": "tab:purple", "ppo": "tab:red", "sac": "tab:orange", "td3": "tab:brown", "ppo_lstm": "tab:pink"}
# nested widths, so that coinciding lines (e.g. all at 100 %) stay visible
WIDTHS = {"open_loop": 6.0, "lqr_fixed": 5.0, "lqr": 4.2, "lqg": 3.5, "mpc": 2.8, "hinf": 2.2, "ppo": 1.7, "sac": 1.3,
          "td3": 1.0, "ppo_lstm": 0.8}


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_stabilized(rows: Sequence[Mapping[str, Any]], track: Mapping[str, Any], path: Path, name: str) -> None:
    """Stabilized share versus flow speed per controller; a panel per torque limit and initial scale."""
    from agents.benchmark.report import LABELS

    torques = sorted({r["max_torque"] for r in rows}, reverse=True)
    inits = sorted({r["init_scale"] for r in rows})
    fig = _figure((3.6 * len(torques) + 1.8, 3.0 * len(inits) + 0.6))
    axes = fig.subplots(len(inits), len(torques), sharex=True, sharey=True, squeeze=False)
    for i, s0 in enumerate(inits):
        for j, m in enumerate(torques):
            ax = axes[i, j]
            by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
            for r in rows:
                if r["max_torque"] == m and r["init_scale"] == s0 and r.get("applicable"):
                    by[r["controller"]][r["flow_speed_ratio"]].append(float(np.mean(r["stabilized"])))
            for ctl in COLORS:
                if ctl not in by:
                    continue
                f = sorted(by[ctl])
                ax.plot(f, [np.mean(by[ctl][x]) for x in f], marker="o", ms=WIDTHS[ctl] + 1.5, lw=WIDTHS[ctl],
                        color=COLORS[ctl], label=LABELS[ctl])  # fmt: skip
            ax.set_title(f"τ_max = {m:g}, init = {s0:g}", fontsize=10)
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
            if i == len(inits) - 1:
                ax.set_xlabel("flow speed / u_f")
            if j == 0:
                ax.set_ylabel("stabilized share")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside right center", fontsize=8)
    fig.suptitle(f"track {name}: share of episodes stabilized (u_f = {track.get('flutter_speed', float('nan')):.4f})")
    fig.savefig(path, dpi=100, format="png")
