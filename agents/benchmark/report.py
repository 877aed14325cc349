"""What a person reads, rebuilt from the results store alone: leaderboards, tables, figures.

``flutter-env report DIR`` (and the end of every benchmark run) reads ``DIR/results.db`` and
writes, each atomically: ``results.json`` (every cell, the references, the leaderboards),
``results.csv`` (one row per cell), ``results.md`` (a leaderboard per track) and the figures
(stabilized share versus speed per track, matched time histories, gust spectra).

Per track, the *reference* is the classical controller (not the open loop) with the lowest
total cost among those that stabilize every episode of every scenario of the track; if none
does, the one that stabilizes the most episodes (ties: the lower cost), and the table says so.
Cost ratios are against the reference on the same episodes, in both definitions: the total
cost ratio ``sum J / sum J_ref`` and the mean of per-episode ratios ``mean(J / J_ref)``. A learned
controller's figures are across its seeds: the interquartile mean (IQM) of the per-seed total
cost ratios with a 95 % stratified-bootstrap interval (``rliable``; scenarios as tasks). The
*flutter-speed extension* is the highest speed factor of the track's grid up to which (every
factor at or below it) at least ``sweep_share`` of the episodes are stabilized, at the nominal
torque limit and the smallest initial scale.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import CLASSICAL, LABELS, LEARNED
from agents.benchmark.store import ResultsStore, json_safe
from agents.storage import replacing, write_json, write_text

__all__ = ["CSV_KEYS", "build_summary", "write_reports"]

CSV_KEYS = ("track", "scenario", "controller", "seed", "flow_speed", "flow_speed_ratio", "max_torque", "init_scale",
            "episodes", "applicable", "stabilized_rate", "diverged_rate", "mean_cost", "total_cost_ratio",
            "mean_cost_ratio", "decay_rate", "peak_angle", "rms_angle", "rms_torque", "saturated_fraction",
            "settle_time", "rms_bending", "peak_bending", "rms_root_moment", "peak_root_moment", "reason")



def _nanmean(values: list[float]) -> float:
    """The mean of the finite-or-infinite entries, NaN (without a warning) when every entry is NaN (no reference)."""
    arr = np.asarray(values, dtype=float)
    keep = arr[~np.isnan(arr)]
    return float(keep.mean()) if keep.size else math.nan

def _reference(rows: list[dict[str, Any]]) -> tuple[str | None, str]:
    """The track's reference controller and how it was chosen (see the module docstring)."""
    by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if r["controller"] in CLASSICAL and r["controller"] != "open_loop":
            by[r["controller"]].append(r)
    scenarios = {r["scenario"] for r in rows}
    candidates = []
    for name, cells in by.items():
        if not all(c.get("applicable") for c in cells) or {c["scenario"] for c in cells} != scenarios:
            continue
        stab = np.concatenate([np.asarray(c["stabilized"], dtype=bool) for c in cells])
        cost = float(sum(np.sum(c["costs"]) for c in cells))
        candidates.append((not stab.all(), -stab.mean(), cost, name))
    if not candidates:
        return None, "no classical controller applies to every scenario"
    candidates.sort()
    worst, _, _, name = candidates[0]
    how = ("the lowest total cost among the classical controllers that stabilize every episode" if not worst else
           "no classical controller stabilizes every episode: the one that stabilizes the most")  # fmt: skip
    return name, how


def _ratios(cell: dict[str, Any], ref: dict[str, Any] | None) -> tuple[float, float]:
    if ref is None or not cell.get("applicable") or not ref.get("applicable"):
        return math.nan, math.nan
    J, Jr = np.asarray(cell["costs"], float), np.asarray(ref["costs"], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(J.sum() / Jr.sum()), float(np.mean(J / Jr))


def _iqm_interval(values: np.ndarray) -> tuple[float, float, float]:
    """IQM over seeds (rows) and scenarios (columns) with its 95 % stratified-bootstrap interval (rliable)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0 or not np.isfinite(values).all():
        return math.nan, math.nan, math.nan
    from agents.learning.seeds import iqm_interval

    return iqm_interval(values, reps=2000)


def _extension(cells: list[dict[str, Any]], share: float) -> float | None:
    """Highest speed factor with every factor at or below it stabilized in at least ``share`` of the episodes."""
    if not cells:
        return None
    torques = sorted({c["max_torque"] for c in cells})
    scales = sorted({c["init_scale"] for c in cells})
    nominal = min(torques, key=lambda m: abs(m - 0.2))
    sel = sorted((c for c in cells if c["max_torque"] == nominal and c["init_scale"] == scales[0]),
                 key=lambda c: c["flow_speed_ratio"])  # fmt: skip
    best = None
    for c in sel:
        if not c.get("applicable"):
            return best
        if np.mean(c["stabilized"]) < share:
            break
        best = c["flow_speed_ratio"]
    return best


def build_summary(store: ResultsStore) -> dict[str, Any]:
    """References, per-cell ratios and leaderboards, from the store."""
    meta = store.all_meta()
    share = float(meta.get("set", {}).get("sweep_share", 0.95)) if isinstance(meta.get("set"), dict) else 0.95
    rows = list(store.rows())
    tracks: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        tracks[r["track"]].append(r)
    order = list(meta.get("set", {}).get("tracks", sorted(tracks)))
    summary: dict[str, Any] = {"set": meta.get("set"), "tracks": {}, "seconds": meta.get("seconds")}
    for name in [t for t in order if t in tracks]:
        cells = tracks[name]
        ref_name, how = _reference(cells)
        refs = {c["scenario"]: c for c in cells if c["controller"] == ref_name}
        for c in cells:
            c["total_cost_ratio"], c["mean_cost_ratio"] = _ratios(c, refs.get(c["scenario"]))
        board = []
        controllers = [c for c in CLASSICAL + LEARNED if any(x["controller"] == c for x in cells)]
        for ctl in controllers:
            mine = [c for c in cells if c["controller"] == ctl]
            ok = [c for c in mine if c.get("applicable")]
            entry: dict[str, Any] = {"controller": ctl, "label": LABELS[ctl], "applicable": bool(ok)}
            if not ok:
                entry["reason"] = mine[0].get("reason", "")
                board.append(entry)
                continue
            seeds = sorted({c["seed"] for c in ok})
            scen = sorted({c["scenario"] for c in ok})
            stab = np.concatenate([np.asarray(c["stabilized"], bool) for c in ok])
            J = sum(float(np.sum(c["costs"])) for c in ok)
            J_ref = sum(float(np.sum(refs[c["scenario"]]["costs"])) for c in ok if c["scenario"] in refs)
            entry.update(seeds=seeds, stabilized=float(stab.mean()), all_stabilized=bool(stab.all()),
                         total_cost_ratio=J / J_ref if J_ref else math.nan,
                         mean_cost_ratio=_nanmean([c["mean_cost_ratio"] for c in ok]),
                         rms_torque=float(np.sqrt(np.mean([c["rms_torque"] ** 2 for c in ok]))),
                         rms_root_moment=float(np.sqrt(np.mean([c.get("rms_root_moment", math.nan) ** 2 for c in ok]))),
                         peak_root_moment=float(np.max([c.get("peak_root_moment", math.nan) for c in ok])),
                         extension=_extension(ok if len(seeds) == 1 else [c for c in ok if c["seed"] == seeds[0]],
                                              share))  # fmt: skip
            if ctl in LEARNED:
                ratio = {(c["seed"], c["scenario"]): c["total_cost_ratio"] for c in ok}
                per_seed = np.array([[ratio.get((s, sc), math.nan) for sc in scen] for s in seeds])
                entry["iqm_total_cost_ratio"], entry["ci_low"], entry["ci_high"] = _iqm_interval(per_seed)
                entry["extension_per_seed"] = [_extension([c for c in ok if c["seed"] == s], share) for s in seeds]
            board.append(entry)
        board.sort(key=lambda e: (not e["applicable"], -(e.get("stabilized") or 0),
                                  e.get("total_cost_ratio") if np.isfinite(e.get("total_cost_ratio", np.nan))
                                  else math.inf))  # fmt: skip
        summary["tracks"][name] = {"reference": ref_name, "reference_rule": how, "leaderboard": board,
                                   **(meta.get("tracks", {}).get(name, {}))}  # fmt: skip
    summary["cells"] = rows
    return summary


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "∞"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) >= 1e3 else f"{v:.{digits}f}"
    return str(v)


def _markdown(summary: dict[str, Any]) -> str:
    s = summary.get("set") or {}
    share = s.get("sweep_share", 0.95) if isinstance(s, dict) else 0.95
    lines = [f"# flutter-env benchmark, set `{s.get('name', '?')}`", "",
             f"{s.get('episodes', '?')} matched seeded episodes per cell (seeds {s.get('seed', '?')} + i, never used "
             "for training or selection), T = 100. Stabilized: no failure, a final state norm below a tenth of the "
             "initial, and no growth in a further T of undisturbed motion. Cost ratios against the track's "
             "reference (the best classical controller, chosen by the run): total = sum J / sum J_ref, mean = "
             "mean of per-episode ratios. Learned controllers: IQM over seeds with its 95 % bootstrap interval. "
             "Extension: the highest speed (in units of the track's u_f) up to which every grid speed keeps "
             f"{share:.0%} of the episodes stabilized.", ""]  # fmt: skip
    for name, t in summary["tracks"].items():
        lines += [f"## Track `{name}`: {t.get('description', '')}", "",
                  f"u_f = {t.get('flutter_speed', math.nan):.4f}; reference: "
                  f"{LABELS.get(t['reference'], '–') if t['reference'] else '–'} ({t['reference_rule']}).", "",
                  "| controller | stabilized | total cost ratio | mean cost ratio | IQM [95 % CI] (seeds) | "
                  "extension (u/u_f) | RMS torque | RMS / peak root moment |", "|---|---|---|---|---|---|---|---|"]
        for e in t["leaderboard"]:
            if not e["applicable"]:
                lines.append(f"| {e['label']} | n/a | – | – | – | – | – | – |")
                continue
            iqm = "–"
            if "iqm_total_cost_ratio" in e:
                iqm = (f"{_fmt(e['iqm_total_cost_ratio'])} [{_fmt(e['ci_low'])}, {_fmt(e['ci_high'])}] "
                       f"({len(e['seeds'])})")  # fmt: skip
            ext = e.get("extension")
            ext_text = f"< {_fmt(min(t.get('speed_factors') or [1.0]), 2)}" if ext is None else _fmt(ext, 2)
            lines.append(f"| {e['label']} | {e['stabilized']:.1%} | {_fmt(e['total_cost_ratio'])} | "
                         f"{_fmt(e['mean_cost_ratio'])} | {iqm} | {ext_text} | {_fmt(e['rms_torque'], 4)} | "
                         f"{_fmt(e.get('rms_root_moment'), 4)} / {_fmt(e.get('peak_root_moment'), 4)} |")
        na = [e for e in t["leaderboard"] if not e["applicable"]]
        for e in na:
            reason = str(e.get("reason", "")).split(":")[0]  # the first clause says why
            lines.append(f"\n*{e['label']}: n/a — {reason}.*")
        lines += ["", f"![stabilized share, {name}](stabilized_{name}.png)", "",
                  f"![one matched episode, {name}](time_histories_{name}.png)", "",
                  f"![closed-loop loci, {name}](loci_{name}.png)", ""]
        if "gust" in (t.get("env") or {}):
            lines += [f"![bending spectra, {name}](spectra_{name}.png)", ""]
    if summary.get("seconds") is not None:
        lines += [f"Run time (all runs into this folder): {summary['seconds']:.0f} s.", ""]
    return "\n".join(lines)


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_KEYS), extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r.get(k) for k in CSV_KEYS})
    return buf.getvalue()


def write_reports(out: str | Path, store: ResultsStore | None = None) -> dict[str, Any]:
    """Write every report of ``out`` from its store (each file atomically); returns the summary."""
    out = Path(out)
    store = store if store is not None else ResultsStore(out)
    summary = build_summary(store)
    rows = summary["cells"]
    public = [{k: v for k, v in r.items() if k not in ("costs", "stabilized", "showcase")} for r in rows]
    for r in public:  # the leaderboard's ratios, per cell
        r.setdefault("total_cost_ratio", math.nan)
    write_json(out / "results.json", json_safe({**{k: v for k, v in summary.items() if k != "cells"},
                                                 "cells": public}))  # fmt: skip
    write_text(out / "results.csv", _csv(public))
    write_text(out / "results.md", _markdown(summary))
    from agents.benchmark.plots import plot_loci, plot_spectra, plot_stabilized, plot_time_histories

    meta = store.all_meta()
    for name, t in summary["tracks"].items():
        mine = [r for r in rows if r["track"] == name]
        with replacing(out / f"stabilized_{name}.png") as tmp:
            plot_stabilized(mine, t, tmp, name)
        with replacing(out / f"time_histories_{name}.png") as tmp:
            plot_time_histories(mine, tmp, name)
        if meta.get(f"loci:{name}"):
            with replacing(out / f"loci_{name}.png") as tmp:
                plot_loci(meta[f"loci:{name}"], tmp, name)
        if "gust" in (t.get("env") or {}):
            with replacing(out / f"spectra_{name}.png") as tmp:
                plot_spectra(mine, tmp, name)
    return summary
