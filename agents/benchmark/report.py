"""The benchmark's outputs: ``results.json``, ``results.csv``, ``summary.json``, ``results.md`` and the figures."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from agents.benchmark.config import BenchmarkSet
from agents.benchmark.plots import CONTROLLERS, LABELS

__all__ = ["ROW_KEYS", "write_outputs"]

ROW_KEYS = ("scenario", "preset", "controller", "flow_speed", "flow_speed_ratio", "max_torque", "init_scale",
            "gust", "episodes", "stabilized_rate", "diverged_rate", "mean_cost", "cost_ratio_vs_lqr",
            "decay_rate", "peak_angle", "rms_angle", "rms_torque", "settle_time", "saturated_fraction",
            "closed_loop_flutter_speed")  # fmt: skip


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        if math.isinf(v):
            return "∞"
        return f"{v:.{digits}g}" if abs(v) >= 1e3 else f"{v:.{digits}f}"
    return str(v)


def _markdown(rows: list[dict[str, Any]], extras: dict[str, Any], bset: BenchmarkSet) -> str:
    lines = [f"# flutter-env benchmark, set `{bset.name}`", "",
             f"{bset.episodes} matched seeded episodes per scenario (seed {bset.seed}), T = 100. "
             "Cells: stabilized share / mean J / J_LQR (J_LQR: the gain-scheduled LQR, exact at each speed). "
             "Stabilized: no failure, a final state norm below a tenth of the initial, and no growth in a "
             "further T of undisturbed motion. Open loop: J relative to the LQR's (huge where it fails).",
             ""]  # fmt: skip
    for preset, info in extras["presets"].items():
        cl = info["closed_loop_flutter_speed"]
        ppo = info["ppo"]
        lines += [f"## {preset}: open-loop flutter speed u_f = {info['flutter_speed']:.4f}", "",
                  "Closed-loop critical speed (linear analysis of the sampled loop; PPO linearized at rest): "
                  + ", ".join(f"{LABELS[k]} {_fmt(v, 4)}" for k, v in cl.items()) + ".", "",
                  f"PPO: {ppo['source']} ({ppo['run_dir']}"
                  + (f", {ppo['timesteps']} timesteps in {ppo['train_seconds']:.0f} s" if "train_seconds" in ppo
                     else "") + ").", ""]  # fmt: skip
        header = "| u/u_f | τ_max | init | gust | " + " | ".join(LABELS[c] for c in CONTROLLERS) + " |"
        lines += [header, "|" + "---|" * (4 + len(CONTROLLERS))]
        mine = [r for r in rows if r["preset"] == preset]
        for scen in dict.fromkeys(r["scenario"] for r in mine):
            cells = {r["controller"]: r for r in mine if r["scenario"] == scen}
            first = next(iter(cells.values()))
            row = f"| {first['flow_speed_ratio']:g} | {first['max_torque']:g} | {first['init_scale']:g} | " \
                  f"{first['gust']} | "
            row += " | ".join(f"{cells[c]['stabilized_rate']:.0%} / {_fmt(cells[c]['cost_ratio_vs_lqr'], 3)}"
                              for c in CONTROLLERS) + " |"  # fmt: skip
            lines.append(row)
        lines.append("")
    lines += [f"Run time: {extras['seconds']:.0f} s.", ""]
    return "\n".join(lines)


def write_outputs(out: Path, rows: list[dict[str, Any]], extras: dict[str, Any], keep: dict[str, Any],
           bset: BenchmarkSet) -> None:  # fmt: skip
    (out / "results.json").write_text(json.dumps(_json_safe(rows), indent=1), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(_json_safe({k: v for k, v in extras.items()}), indent=1),
                                      encoding="utf-8")  # fmt: skip
    with (out / "results.csv").open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(ROW_KEYS), extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k) for k in ROW_KEYS})
    (out / "results.md").write_text(_markdown(rows, extras, bset), encoding="utf-8")
    from agents.benchmark.plots import plot_eigenvalue_loci, plot_stabilized_rate, plot_time_histories  # matplotlib

    for preset, (sc, batches) in keep.items():
        plot_time_histories(batches, sc, out / f"time_histories_{preset}.png")
    for preset, info in extras["presets"].items():
        plot_eigenvalue_loci(info["sweeps"], info, out / f"eigenvalue_loci_{preset}.png", preset)
        plot_stabilized_rate([r for r in rows if r["preset"] == preset], out / f"stabilized_rate_{preset}.png",
                             preset, info["flutter_speed"])  # fmt: skip
