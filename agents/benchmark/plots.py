"""Benchmark figures (matplotlib object API on the Agg canvas; no global backend state)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flutter_env.model import DOF_NAMES

__all__ = ["plot_eigenvalue_loci", "plot_stabilized_rate", "plot_time_histories"]

CONTROLLERS = ("open_loop", "lqr_fixed", "lqr_scheduled", "ppo")
LABELS = {"open_loop": "open loop", "lqr_fixed": "LQR fixed gain", "lqr_scheduled": "LQR gain-scheduled",
          "ppo": "PPO"}  # fmt: skip
COLORS = {"open_loop": "0.45", "lqr_fixed": "tab:blue", "lqr_scheduled": "tab:green", "ppo": "tab:red"}
# nested widths, so that coinciding lines (e.g. all at 100 %) stay visible
WIDTHS = {"open_loop": 5.0, "lqr_fixed": 3.6, "lqr_scheduled": 2.3, "ppo": 1.1}
DOF_COLORS = ("tab:blue", "tab:cyan", "tab:orange", "tab:red")


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_time_histories(batches: Mapping[str, Any], scenario: Any, path: Path, episode: int = 0) -> None:
    """Angles (top) and torques (bottom) of one matched episode, one column per controller."""
    names = [c for c in CONTROLLERS if c in batches]
    fig = _figure((3.6 * len(names), 6.0))
    axes = fig.subplots(2, len(names), sharex="col", sharey="row", squeeze=False)
    for j, name in enumerate(names):
        b = batches[name]
        steps = int(b.steps[episode])
        t = np.arange(steps + 1) * b.dt
        x = b.states[: steps + 1, episode]
        tau = b.torques[:steps, episode]
        top, bottom = axes[0, j], axes[1, j]
        for k, dof in enumerate(DOF_NAMES):
            top.plot(t, x[:, k], color=DOF_COLORS[k], lw=1.3, label=dof)
        for k, dof in enumerate(b.actuated):
            bottom.plot(t[:-1], tau[:, k], color=DOF_COLORS[DOF_NAMES.index(dof)], lw=1.3, label=f"τ {dof}")
        for lim in (-1, 1):
            bottom.axhline(lim * float(np.max(b.max_torque)), color="k", ls=":", lw=0.8)
        failed = " (failed)" if b.terminated[episode] else ""
        top.set_title(f"{LABELS[name]}: J = {np.nansum(b.state_cost[:, episode] + b.control_cost[:, episode]):.4g}"
                      f"{failed}", fontsize=10)  # fmt: skip
        top.axhline(0, color="k", lw=0.5)
        bottom.axhline(0, color="k", lw=0.5)
        bottom.set_xlabel("time (nondimensional)")
        if name != "open_loop":  # controllers act within a few time units: zoom in
            bottom.set_xlim(0, min(25.0, steps * b.dt))
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
    axes[0, 0].set_ylabel("angle (rad)")
    axes[1, 0].set_ylabel("torque (nondimensional)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[1, 0].legend(fontsize=8, loc="upper right")
    lim = max(0.05, float(np.nanmax(np.abs(batches[names[-1]].states[:, episode, :4]))) * 1.5)
    axes[0, 0].set_ylim(-min(lim, 1.1), min(lim, 1.1))
    fig.suptitle(f"one matched episode: {scenario.name}  (dotted: torque limit; controllers: first 25 time units)")
    fig.savefig(path, dpi=100)


def plot_eigenvalue_loci(sweeps: Mapping[str, Any], info: Mapping[str, Any], path: Path, preset: str) -> None:
    """Real parts of the closed-loop eigenvalues (sampled loop) versus u, one panel per controller."""
    names = [c for c in CONTROLLERS if c in sweeps]
    fig = _figure((3.8 * len(names), 4.2))
    axes = fig.subplots(1, len(names), sharey=True, squeeze=False)[0]
    speeds = info["speeds"]
    crit = info["closed_loop_flutter_speed"]
    for ax, name in zip(axes, names, strict=True):
        u = np.array(sweeps[name]["u"])
        re = np.array(sweeps[name]["re"])
        for b in range(re.shape[1]):
            ax.plot(u, re[:, b], color=COLORS[name], lw=1.2)
        ax.axhline(0, color="k", lw=0.8)
        for v in speeds:
            ax.axvline(v, color="0.8", lw=0.8, zorder=0)
        c = crit.get(name)
        if c is not None and c <= u.max():
            ax.axvline(c, color="k", ls="--", lw=1.0, label=f"critical u = {c:.3f}")
            ax.legend(fontsize=8, loc="lower left")
        ax.set_title(LABELS[name] + (" (linearized)" if name == "ppo" else ""), fontsize=10)
        ax.set_xlabel("flow speed u")
        ax.grid(alpha=0.3)
    every = np.concatenate([np.ravel(sweeps[n]["re"]) for n in names])
    axes[0].set_ylim(max(-3.0, float(every.min())) - 0.1, max(0.3, float(every.max()) + 0.1))
    axes[0].set_ylabel("Re s of the closed-loop eigenvalues\n(s = log z / dt; axis cut at -3)")
    fig.suptitle(f"{preset}: closed-loop eigenvalue loci; grey lines: benchmark speeds, u_f = "
                 f"{info['flutter_speed']:.4f}")  # fmt: skip
    fig.savefig(path, dpi=100)


def plot_stabilized_rate(rows: Sequence[Mapping[str, Any]], path: Path, preset: str, u_f: float) -> None:
    """Stabilized share versus flow speed per controller; a panel per torque limit and initial scale."""
    torques = sorted({r["max_torque"] for r in rows}, reverse=True)
    inits = sorted({r["init_scale"] for r in rows})
    gusts = list(dict.fromkeys(r["gust"] for r in rows))
    fig = _figure((3.4 * len(torques), 3.0 * len(inits)))
    axes = fig.subplots(len(inits), len(torques), sharex=True, sharey=True, squeeze=False)
    for i, s0 in enumerate(inits):
        for j, m in enumerate(torques):
            ax = axes[i, j]
            for name in CONTROLLERS:
                for g, style in zip(gusts, ("-", "--", ":"), strict=False):
                    sel = sorted((r for r in rows if r["controller"] == name and r["max_torque"] == m
                                  and r["init_scale"] == s0 and r["gust"] == g), key=lambda r: r["flow_speed"])
                    if not sel:
                        continue
                    ax.plot([r["flow_speed_ratio"] for r in sel], [r["stabilized_rate"] for r in sel], style,
                            marker="o", ms=WIDTHS[name] + 1.5, lw=WIDTHS[name], color=COLORS[name],
                            label=f"{LABELS[name]}" + (f", gust {g}" if g != "none" else ""))  # fmt: skip
            ax.set_title(f"τ_max = {m:g}, init = {s0:g}", fontsize=10)
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
            if i == len(inits) - 1:
                ax.set_xlabel("flow speed / u_f")
            if j == 0:
                ax.set_ylabel("stabilized share")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{preset}: share of episodes stabilized (u_f = {u_f:.4f}; dashed: with gust)")
    fig.savefig(path, dpi=100)
