"""Benchmark figures (matplotlib object API on the Agg canvas; no global backend state)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import LABELS

__all__ = ["COLORS", "plot_stabilized"]

COLORS = {
    "open_loop": "0.45",
    "lqr_fixed": "tab:blue",
    "lqr": "tab:green",
    "lqg": "tab:olive",
    "lqg_transient": "olivedrab",
    "mpc": "tab:cyan",
    "hinf": "tab:purple",
    "ppo": "tab:red",
    "sac": "tab:orange",
    "td3": "tab:brown",
    "ppo_lstm": "tab:pink",
    "ars": "darkgoldenrod",
}
#: Learned controllers whose loci are those of their gain at rest.
LINEARIZED = ("ppo", "sac", "td3", "ars")
# nested widths, so that coinciding lines (e.g. all at 100 %) stay visible
WIDTHS = {
    "open_loop": 6.0,
    "lqr_fixed": 5.0,
    "lqr": 4.2,
    "lqg": 3.5,
    "lqg_transient": 3.1,
    "mpc": 2.8,
    "hinf": 2.2,
    "ppo": 1.7,
    "sac": 1.3,
    "td3": 1.0,
    "ppo_lstm": 0.8,
    "ars": 0.6,
}


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_stabilized(rows: Sequence[Mapping[str, Any]], track: Mapping[str, Any], path: Path, name: str) -> None:
    """Stabilized share versus flow speed per controller; a panel per torque limit and initial scale.

    The test split's cells (``split == "test"``) are drawn dashed with open markers, their own line, on a grey
    band beyond the training speeds."""

    torques = sorted({r["max_torque"] for r in rows}, reverse=True)
    inits = sorted({r["init_scale"] for r in rows})
    fig = _figure((3.6 * len(torques) + 1.8, 3.0 * len(inits) + 0.6))
    axes = fig.subplots(len(inits), len(torques), sharex=True, sharey=True, squeeze=False)
    for i, s0 in enumerate(inits):
        for j, m in enumerate(torques):
            ax = axes[i, j]
            by: dict[tuple[str, bool], dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
            for r in rows:
                if r["max_torque"] == m and r["init_scale"] == s0 and r.get("applicable"):
                    key = (r["controller"], r.get("split") == "test")
                    by[key][r["flow_speed_ratio"]].append(float(np.mean(r["stabilized"])))
            train = [r["flow_speed_ratio"] for r in rows if r.get("split") != "test"]
            if train and any(test for _, test in by):
                top = max(max(b) for b in by.values())
                pad = 0.04 * (top - min(min(b) for b in by.values()) or 1.0)
                ax.axvspan(max(train), top + pad, color="0.92", zorder=0)
            for ctl in COLORS:
                for test in (False, True):
                    if (ctl, test) not in by:
                        continue
                    f = sorted(by[(ctl, test)])
                    ax.plot(
                        f,
                        [np.mean(by[(ctl, test)][x]) for x in f],
                        marker="o",
                        ms=WIDTHS[ctl] + 1.5,
                        lw=WIDTHS[ctl],
                        ls="--" if test else "-",
                        mfc="none" if test else COLORS[ctl],
                        color=COLORS[ctl],
                        label=None if test else LABELS[ctl],
                    )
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


def plot_time_histories(cells: Sequence[Mapping[str, Any]], path: Path, name: str) -> None:
    """Angles (top) and torques (bottom) of one matched episode, a column per controller."""

    cells = [c for c in cells if c.get("showcase")]
    order = list(COLORS)
    cells = sorted(cells, key=lambda c: (order.index(c["controller"]), c["seed"]))
    seen, picked = set(), []
    for c in cells:
        if c["controller"] not in seen:
            seen.add(c["controller"])
            picked.append(c)
    if not picked:
        return
    fig = _figure((2.9 * len(picked) + 0.8, 5.6))
    axes = fig.subplots(2, len(picked), sharex=True, sharey="row", squeeze=False)
    dof_colors = ("tab:blue", "tab:cyan", "tab:orange", "tab:red")
    # the axes share x: the longest episode sets the span (a failed one ends early)
    span = min(30.0, max((len(c["showcase"]["angles"]) - 1) * c["showcase"]["dt"] for c in picked))
    for j, c in enumerate(picked):
        sh = c["showcase"]
        a, tq = np.array(sh["angles"]), np.array(sh["torques"])
        t = np.arange(len(a)) * sh["dt"]
        for k, (dof, col) in enumerate(zip(("phi1", "phi2", "theta1", "theta2"), dof_colors, strict=True)):
            axes[0, j].plot(t, a[:, k], color=col, lw=1.1, label=dof)
        for k in range(tq.shape[1] if tq.ndim == 2 else 0):
            axes[1, j].plot(t[:-1], tq[:, k], color=dof_colors[k % 4], lw=1.1)
        for lim in (-1, 1):
            axes[1, j].axhline(lim * c["max_torque"], color="k", ls=":", lw=0.7)
        fail = " (failed)" if sh["terminated"] else ""
        axes[0, j].set_title(f"{LABELS[c['controller']]}: J = {sh['cost']:.3g}{fail}", fontsize=9)
        axes[1, j].set_xlabel("time")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
            ax.set_xlim(0, span)
    axes[0, 0].set_ylabel("angle (rad)")
    axes[1, 0].set_ylabel("torque")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    lim = min(1.1, 1.5 * max(float(np.nanmax(np.abs(np.array(c["showcase"]["angles"])))) for c in picked[1:] or picked))
    axes[0, 0].set_ylim(-lim, lim)
    c0 = picked[0]
    fig.suptitle(
        f"track {name}: one matched episode at u = {c0['flow_speed_ratio']:g} u_f (first 30 time units; "
        "dotted: torque limit)",
        fontsize=10,
    )
    fig.savefig(path, dpi=95, format="png")


def plot_loci(loci: Mapping[str, Any], path: Path, name: str) -> None:
    """Growth rate of the sampled closed loop versus u / u_f for each linear (or linearized) design."""

    fig = _figure((7.2, 4.0))
    ax = fig.subplots()
    x = np.array(loci["u_over_uf"])
    for ctl, g in loci["growth"].items():
        ax.plot(
            x,
            g,
            color=COLORS.get(ctl, "k"),
            lw=2.0 if ctl != "open_loop" else 1.2,
            label=LABELS.get(ctl, ctl) + (" (linearized)" if ctl in LINEARIZED else ""),
        )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axvline(1.0, color="k", ls=":", lw=0.8)
    ax.axvline(loci["design_factor"], color="0.5", ls="--", lw=0.8)
    g_all = np.concatenate([np.array(v) for v in loci["growth"].values()])
    ax.set_ylim(max(-1.5, float(np.nanmin(g_all)) - 0.05), min(1.0, float(np.nanmax(g_all)) + 0.05))
    ax.set_xlabel("flow speed / u_f (designs made at the dashed line)")
    ax.set_ylabel("growth rate max log|z| / dt")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"track {name}: closed-loop growth rate (> 0: unstable)", fontsize=10)
    fig.savefig(path, dpi=100, format="png")


def plot_spectra(cells: Sequence[Mapping[str, Any]], path: Path, name: str) -> None:
    """Power spectral density of the root bending angle phi1 under turbulence, per controller."""

    fig = _figure((7.2, 4.0))
    ax = fig.subplots()
    for c in sorted(
        (c for c in cells if c.get("showcase") and c["showcase"]["psd_phi1"]),
        key=lambda c: list(COLORS).index(c["controller"]),
    ):
        f, p = np.array(c["showcase"]["psd_frequency"]), np.array(c["showcase"]["psd_phi1"])
        ax.loglog(f[1:] * 2 * np.pi, p[1:], color=COLORS[c["controller"]], lw=1.4, label=LABELS[c["controller"]])
    ax.set_xlabel("frequency (rad per unit time)")
    ax.set_ylabel("PSD of phi1")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(f"track {name}: bending response to turbulence (Welch, all matched episodes)", fontsize=10)
    fig.savefig(path, dpi=100, format="png")
