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

A store that lacks cells (a run killed or still running, cells that failed) gives a report that
says so: ``status`` in ``results.json`` and a line at the top of ``results.md`` count the missing
and failed cells (listed at the end), a row with fewer cells than the set asks for is marked
partial, an extension that a missing cell could raise is given as a lower bound ("≥"), a
reference that a missing cell could change is called provisional, and a controller that is n/a
in some scenarios says in how many. A figure is linked only when it was written.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import CLASSICAL, LABELS, LEARNED, Scenario
from agents.benchmark.store import CellKey, ResultsStore, config_hash, json_safe
from agents.storage import remove_stale_partials, replacing, write_json, write_text

__all__ = ["CSV_KEYS", "TEST_SUFFIX", "build_summary", "citation_text", "expected_keys", "write_reports"]

CSV_KEYS = (
    "track",
    "scenario",
    "controller",
    "seed",
    "flow_speed",
    "flow_speed_ratio",
    "max_torque",
    "init_scale",
    "split",
    "episodes",
    "applicable",
    "stabilized_rate",
    "diverged_rate",
    "mean_cost",
    "total_cost_ratio",
    "mean_cost_ratio",
    "decay_rate",
    "peak_angle",
    "rms_angle",
    "rms_torque",
    "saturated_fraction",
    "settle_time",
    "free_decay_rate",
    "rms_bending",
    "peak_bending",
    "rms_root_moment",
    "peak_root_moment",
    "reason",
)
#: How many missing or failed cells results.md lists by name.
LISTED = 40


def expected_keys(described: Any) -> list[CellKey] | None:
    """Every cell of the set ``described`` (the store's ``set`` metadata), as :func:`agents.benchmark.run.cell_keys`
    orders them; ``None`` when the store has no (readable) set."""
    if not isinstance(described, dict):
        return None
    try:
        specs, controllers, seeds = described["track_specs"], described["controllers"], described["seeds"]
        out = []
        for name in described["tracks"]:
            spec = specs[name]
            split = spec.get("test_split")
            grids = [(spec["speed_factors"], False)]
            if split:
                grids.append((split.get("speed_factors") or spec["speed_factors"], True))
            for factors, test in grids:
                for f in factors:
                    for m in spec["max_torques"]:
                        for s0 in spec["init_scales"]:
                            scenario = Scenario(name, float(f), 0.0, float(m), float(s0), test=test).name
                            for c in controllers:
                                for seed in seeds if c in LEARNED else (0,):
                                    out.append((name, scenario, c, int(seed)))
        return out
    except (KeyError, TypeError, ValueError):
        return None


def _describe(key: CellKey) -> str:
    return f"{key[0]} / {key[1]} / {key[2]} seed {key[3]}"


def _nanmean(values: list[float]) -> float:
    """The mean of the finite-or-infinite entries, NaN (without a warning) when every entry is NaN (no reference)."""
    arr = np.asarray(values, dtype=float)
    keep = arr[~np.isnan(arr)]
    return float(keep.mean()) if keep.size else math.nan


def _reference(rows: list[dict[str, Any]], absent: int = 0) -> tuple[str | None, str]:
    """The track's reference controller and how it was chosen (see the module docstring).

    ``absent``: how many classical cells of the track are missing or failed (the choice is then provisional).
    """
    name, how = _choose_reference(rows)
    if not absent:
        return name, how
    if name is None:
        return None, f"undecided: {absent} classical cell(s) of this track have not run or failed"
    return name, f"provisional, {absent} classical cell(s) of this track have not run or failed; {how}"


def _choose_reference(rows: list[dict[str, Any]]) -> tuple[str | None, str]:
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
    how = (
        "the lowest total cost among the classical controllers that stabilize every episode"
        if not worst
        else "no classical controller stabilizes every episode: the one that stabilizes the most"
    )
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


def _extension(
    cells: list[dict[str, Any]], share: float, factors: list[float] | None = None
) -> tuple[float | None, bool]:
    """Highest speed factor with every factor at or below it stabilized in at least ``share`` of the episodes.

    ``factors``: the speed factors the set asks for; where one of them has no cell before the sweep
    ends, the result is only a lower bound. Returns ``(factor or None if below the lowest, exact)``.
    """
    if not cells:
        return None, not factors
    torques = sorted({c["max_torque"] for c in cells})
    scales = sorted({c["init_scale"] for c in cells})
    nominal = min(torques, key=lambda m: abs(m - 0.2))
    sel = {c["flow_speed_ratio"]: c for c in cells if c["max_torque"] == nominal and c["init_scale"] == scales[0]}
    best = None
    for f in sorted(set(factors or ()) | set(sel)):
        c = sel.get(f)
        if c is None:
            return best, False
        if not c.get("applicable") or np.mean(c["stabilized"]) < share:
            return best, True
        best = f
    return best, True


#: The end of a test-split scenario's name (:class:`agents.benchmark.config.Scenario`).
TEST_SUFFIX = " (test split)"


def _is_test(cell: dict[str, Any]) -> bool:
    return cell.get("split") == "test"


def _split_entry(cells: list[dict[str, Any]], refs: dict[str, Any], ctl: str, missing: int) -> dict[str, Any]:
    """A controller's figures on its track's test split: stabilized share, both cost ratios (against the
    reference on the same test episodes), and for a learned one the IQM over seeds with its interval."""
    ok = [c for c in cells if c.get("applicable")]
    out: dict[str, Any] = {"cells": len(cells), "missing_cells": missing, "applicable": bool(ok)}
    if not ok:
        if cells:
            out["reason"] = cells[0].get("reason", "")
        return out
    stab = np.concatenate([np.asarray(c["stabilized"], bool) for c in ok])
    J = sum(float(np.sum(c["costs"])) for c in ok)
    J_ref = sum(float(np.sum(refs[c["scenario"]]["costs"])) for c in ok if c["scenario"] in refs)
    out.update(
        stabilized=float(stab.mean()),
        total_cost_ratio=J / J_ref if J_ref else math.nan,
        mean_cost_ratio=_nanmean([c["mean_cost_ratio"] for c in ok]),
        not_applicable_cells=len(cells) - len(ok),
    )
    if ctl in LEARNED:
        seeds = sorted({c["seed"] for c in ok})
        scen = sorted({c["scenario"] for c in ok})
        ratio = {(c["seed"], c["scenario"]): c["total_cost_ratio"] for c in ok}
        per_seed = np.array([[ratio.get((s, sc), math.nan) for sc in scen] for s in seeds])
        out["iqm_total_cost_ratio"], out["ci_low"], out["ci_high"] = _iqm_interval(per_seed)
    return out


def _status(store: ResultsStore, meta: dict[str, Any], have: set[CellKey]) -> dict[str, Any]:
    """Which cells of the set the store lacks: missing (never finished) and failed (with their messages)."""
    failed = store.failures()
    expected = expected_keys(meta.get("set"))
    if expected is None:
        return {
            "complete": False,
            "expected": None,
            "present": len(have),
            "missing": [],
            "failed": [],
            "note": "the store names no benchmark set (its metadata is missing): the cells expected are unknown",
        }
    missing = [k for k in expected if k not in have and k not in failed]
    fails = [{"cell": list(k), "message": m} for k, m in failed.items() if k not in have]
    return {
        "complete": not missing and not fails,
        "expected": len(expected),
        "present": len(have & set(expected)),
        "missing": [list(k) for k in missing],
        "failed": fails,
    }


def build_summary(store: ResultsStore) -> dict[str, Any]:
    """References, per-cell ratios, leaderboards and the store's completeness (``status``), from the store."""
    meta = store.all_meta()
    described = meta.get("set") if isinstance(meta.get("set"), dict) else {}
    share = float(described.get("sweep_share", 0.95))
    rows = list(store.rows())
    have = {(r["track"], r["scenario"], r["controller"], int(r["seed"])) for r in rows}
    status = _status(store, meta, have)
    absent = [tuple(k) for k in status["missing"]] + [tuple(f["cell"]) for f in status["failed"]]
    expected = expected_keys(described) or []
    tracks: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        tracks[r["track"]].append(r)
    order = list(described.get("tracks", sorted(tracks)))
    summary: dict[str, Any] = {
        "set": meta.get("set"),
        "citation": _citation(meta),
        "status": status,
        "tracks": {},
        "seconds": meta.get("seconds"),
        "provenance": meta.get("provenance", []),
    }
    for name in [t for t in order if t in tracks]:
        every = tracks[name]
        cells = [c for c in every if not _is_test(c)]  # the training split's cells: the leaderboard's rows
        factors = (described.get("track_specs", {}).get(name) or {}).get("speed_factors")
        gone = [k for k in absent if k[0] == name and not k[1].endswith(TEST_SUFFIX)]
        gone_test = [k for k in absent if k[0] == name and k[1].endswith(TEST_SUFFIX)]
        ref_name, how = _reference(cells, sum(1 for k in gone if k[2] in CLASSICAL and k[2] != "open_loop"))
        refs = {c["scenario"]: c for c in every if c["controller"] == ref_name}
        for c in every:
            c["total_cost_ratio"], c["mean_cost_ratio"] = _ratios(c, refs.get(c["scenario"]))
        board = []
        controllers = [c for c in CLASSICAL + LEARNED if any(x["controller"] == c for x in every)]
        for ctl in controllers:
            mine = [c for c in cells if c["controller"] == ctl]
            ok = [c for c in mine if c.get("applicable")]
            wanted = sum(1 for k in expected if k[0] == name and k[2] == ctl and not k[1].endswith(TEST_SUFFIX))
            entry: dict[str, Any] = {
                "controller": ctl,
                "label": LABELS[ctl],
                "applicable": bool(ok),
                "cells": len(mine),
                "expected_cells": wanted or None,
                "missing_cells": sum(1 for k in gone if k[2] == ctl),
                "not_applicable_cells": len(mine) - len(ok),
            }
            if any(_is_test(c) for c in every) or any(k[1].endswith(TEST_SUFFIX) for k in expected if k[0] == name):
                entry["test_split"] = _split_entry(
                    [c for c in every if _is_test(c) and c["controller"] == ctl],
                    refs,
                    ctl,
                    sum(1 for k in gone_test if k[2] == ctl),
                )
            entry["partial"] = bool(entry["missing_cells"])
            if not ok:
                entry["reason"] = mine[0].get("reason", "") if mine else "no cell of the training split has run"
                board.append(entry)
                continue
            seeds = sorted({c["seed"] for c in ok})
            scen = sorted({c["scenario"] for c in ok})
            stab = np.concatenate([np.asarray(c["stabilized"], bool) for c in ok])
            J = sum(float(np.sum(c["costs"])) for c in ok)
            J_ref = sum(float(np.sum(refs[c["scenario"]]["costs"])) for c in ok if c["scenario"] in refs)
            ext, exact = _extension(ok if len(seeds) == 1 else [c for c in ok if c["seed"] == seeds[0]], share, factors)
            entry.update(
                seeds=seeds,
                stabilized=float(stab.mean()),
                all_stabilized=bool(stab.all()),
                total_cost_ratio=J / J_ref if J_ref else math.nan,
                mean_cost_ratio=_nanmean([c["mean_cost_ratio"] for c in ok]),
                rms_torque=float(np.sqrt(np.mean([c["rms_torque"] ** 2 for c in ok]))),
                rms_root_moment=float(np.sqrt(np.mean([c.get("rms_root_moment", math.nan) ** 2 for c in ok]))),
                peak_root_moment=float(np.max([c.get("peak_root_moment", math.nan) for c in ok])),
                settle_time=float(np.median([c.get("settle_time", math.nan) for c in ok])),
                extension=ext,
                extension_exact=exact,
            )
            if ctl in LEARNED:
                ratio = {(c["seed"], c["scenario"]): c["total_cost_ratio"] for c in ok}
                per_seed = np.array([[ratio.get((s, sc), math.nan) for sc in scen] for s in seeds])
                entry["iqm_total_cost_ratio"], entry["ci_low"], entry["ci_high"] = _iqm_interval(per_seed)
                entry["extension_per_seed"] = [
                    _extension([c for c in ok if c["seed"] == s], share, factors)[0] for s in seeds
                ]
            board.append(entry)
        board.sort(
            key=lambda e: (
                not e["applicable"],
                -(e.get("stabilized") or 0),
                e.get("total_cost_ratio") if np.isfinite(e.get("total_cost_ratio", np.nan)) else math.inf,
            )
        )
        summary["tracks"][name] = {
            "reference": ref_name,
            "reference_rule": how,
            "leaderboard": board,
            **(meta.get("tracks", {}).get(name, {})),
        }
    summary["cells"] = rows
    return summary


def _citation(meta: dict[str, Any]) -> dict[str, Any]:
    """What a table must name to be cited: the flutter-env version(s) and commits that produced its cells, the
    configuration's hash, the learned controllers' seeds and the episodes' seeds, and the stores merged into it."""
    described = meta.get("set") if isinstance(meta.get("set"), dict) else {}
    prov = meta.get("provenance") or []
    versions = list(dict.fromkeys(str(p.get("flutter_env")) for p in prov))
    commits = list(
        dict.fromkeys(
            p["git_commit"] + ("+modified" if p.get("git_dirty") else "") for p in prov if p.get("git_commit")
        )
    )
    episodes, seed = described.get("episodes"), described.get("seed")
    return {
        "flutter_env": versions,
        "git_commits": commits,
        "config_hash": config_hash(meta.get("set")),
        "set": described.get("name"),
        "seeds": described.get("seeds"),
        "episode_seeds": None if episodes is None or seed is None else [seed, seed + episodes - 1],
        "merged_from": len(meta.get("merged_from") or []) or None,
    }


def _citation_line(summary: dict[str, Any]) -> list[str]:
    text = citation_text(summary.get("citation"))
    return [text, ""] if text else []


def citation_text(citation: Any) -> str:
    """The sentence a citation of a table needs (``results.json``'s ``citation``): the flutter-env version(s) and
    commits, the set, the config hash, the seeds; ``""`` without a config hash (a store of an older version)."""
    c = citation if isinstance(citation, dict) else {}
    if not c.get("config_hash"):
        return ""
    versions = ", ".join(c.get("flutter_env") or []) or "unknown"
    commits = ", ".join(x[:10] + (" (modified)" if x.endswith("+modified") else "") for x in c.get("git_commits") or [])
    parts = [
        f"flutter-env {versions}" + (f" (git {commits})" if commits else ""),
        f"benchmark set `{c.get('set')}`",
        f"config hash `{c['config_hash'][:16]}`",
        f"learned controllers' seeds {c.get('seeds')}",
    ]
    if c.get("episode_seeds"):
        parts.append(f"held-out episodes seeded {c['episode_seeds'][0]}-{c['episode_seeds'][1]}")
    if c.get("merged_from"):
        parts.append(f"merged from {c['merged_from']} stores")
    return "**Cite as**: " + ", ".join(parts) + "."


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "∞"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) >= 1e3 else f"{v:.{digits}f}"
    return str(v)


def _settle(v: Any) -> str:
    """A settle time; one never reached within the episode is "> T" (which need not be a failure: a slow stable
    loop, or noise keeping the state at its own level; see the caption)."""
    return "> T" if isinstance(v, float) and math.isinf(v) else _fmt(v, 1)


def _status_lines(status: dict[str, Any]) -> list[str]:
    if status["complete"]:
        return []
    if status["expected"] is None:
        return [f"**Incomplete**: {status['note']}.", ""]
    n_miss, n_fail = len(status["missing"]), len(status["failed"])
    return [
        f"**Incomplete: {status['present']} of {status['expected']} cells** ({n_miss} not run, {n_fail} "
        "failed; listed at the end). Rows marked *partial* lack cells; `flutter-env benchmark ... --resume` "
        "into this folder runs the missing and failed ones.",
        "",
    ]


def _absent_lines(status: dict[str, Any]) -> list[str]:
    if status["complete"] or status["expected"] is None:
        return []
    lines = ["## Cells not in the store", ""]
    if status["failed"]:
        lines += [f"Failed ({len(status['failed'])}):", ""]
        lines += [f"- {_describe(tuple(f['cell']))}: {f['message']}" for f in status["failed"][:LISTED]]
        if len(status["failed"]) > LISTED:
            lines.append(f"- ... and {len(status['failed']) - LISTED} more (results.json lists them all)")
        lines.append("")
    if status["missing"]:
        lines += [f"Not run ({len(status['missing'])}):", ""]
        lines += [f"- {_describe(tuple(k))}" for k in status["missing"][:LISTED]]
        if len(status["missing"]) > LISTED:
            lines.append(f"- ... and {len(status['missing']) - LISTED} more (results.json lists them all)")
        lines.append("")
    return lines


def _provenance_line(summary: dict[str, Any]) -> list[str]:
    entries = summary.get("provenance") or []
    if not entries:
        return []
    out = []
    for p in entries:
        commit = p.get("git_commit")
        dirty = ", modified" if p.get("git_dirty") else ""
        code = f"flutter-env {p.get('flutter_env')}" + (f" (git {commit[:10]}{dirty})" if commit else "")
        m = p.get("machine") or {}
        libs = ", ".join(f"{k} {v}" for k, v in (p.get("libraries") or {}).items() if v)
        out.append(f"{code} on {m.get('platform')} ({m.get('cpu_count')} CPUs, Python {m.get('python')}): {libs}")
    uniq = list(dict.fromkeys(out))
    return [
        "Produced by "
        + ("; ".join(uniq) if len(uniq) == 1 else "several versions (cells of more than one run): " + "; ".join(uniq))
        + ".",
        "",
    ]


def _split_lines(t: dict[str, Any]) -> list[str]:
    """The sentence under a track's header that names its training and test splits."""
    spec = t.get("test_split")
    if not spec:
        return []
    factors = t.get("speed_factors") or []
    train = (
        (f"u = {min(factors):g}-{max(factors):g} u_f" if len(factors) > 1 else f"u = {factors[0]:g} u_f")
        if factors
        else "its grid's speeds"
    )
    parts = []
    if spec.get("speed_factors"):
        parts.append("u = " + ", ".join(f"{float(f):g}" for f in spec["speed_factors"]) + " u_f")
    if spec.get("spread_scale", 1.0) != 1.0 and (t.get("env") or {}).get("uncertainty"):
        parts.append(f"the wing spreads times {spec['spread_scale']:g}")
    if spec.get("env"):
        parts.append("env " + ", ".join(f"{k}={v}" for k, v in spec["env"].items()))
    return [
        f"Training split: {train}, the track's wings; test split: {'; '.join(parts) or 'as trained'} (the classical "
        "designs made at the nearest training speed). The test-split columns score the same controllers there, "
        "against the same reference on the same test episodes.",
        "",
    ]


def _split_cells(e: dict[str, Any]) -> str:
    x = e.get("test_split")
    if not x:
        return " – | – | – |"
    if not x.get("applicable"):
        return " n/a | – | – |" if x.get("cells") else " not run | – | – |"
    stab = f"{x['stabilized']:.1%}" + (" (*partial*)" if x.get("missing_cells") else "")
    iqm = "–"
    if "iqm_total_cost_ratio" in x:
        iqm = f"{_fmt(x['iqm_total_cost_ratio'])} [{_fmt(x['ci_low'])}, {_fmt(x['ci_high'])}]"
    return f" {stab} | {_fmt(x['total_cost_ratio'])} | {iqm} |"


def _markdown(summary: dict[str, Any], figures: set[str] | None = None) -> str:
    figures = set() if figures is None else figures
    s = summary.get("set") or {}
    share = s.get("sweep_share", 0.95) if isinstance(s, dict) else 0.95
    status = summary.get("status") or {"complete": True}
    lines = [
        f"# flutter-env benchmark, set `{s.get('name', '?')}`",
        "",
        *_citation_line(summary),
        *_status_lines(status),
        f"{s.get('episodes', '?')} matched seeded episodes per cell (seeds {s.get('seed', '?')} + i, never used "
        "for training or selection), T = 100. Stabilized: no failure, no growth in a further T of undisturbed "
        "motion, and a state norm below a tenth of the initial at the end of the episode or of that motion, or "
        "that motion decaying faster than 1e-3 per unit time (slow is not unstable); settle time: the median "
        "time to stay below a tenth (> T: not within the episode, as in a failure, a slow stable loop or under "
        "noise). Cost ratios against the track's reference (the best classical controller, chosen by the run): "
        "total = sum J / sum J_ref, mean = mean of per-episode ratios. Learned controllers: IQM over seeds with "
        "its 95 % bootstrap interval. "
        "Extension: the highest speed (in units of the track's u_f) up to which every grid speed keeps "
        f"{share:.0%} of the episodes stabilized.",
        "",
    ]
    for name, t in summary["tracks"].items():
        split = any("test_split" in e for e in t["leaderboard"])
        lines += [
            f"## Track `{name}`: {t.get('description', '')}",
            "",
            f"u_f = {t.get('flutter_speed', math.nan):.4f}; reference: "
            f"{LABELS.get(t['reference'], '–') if t['reference'] else '–'} ({t['reference_rule']}).",
            "",
            *_split_lines(t),
            "| controller | stabilized | settle time | total cost ratio | mean cost ratio | "
            "IQM [95 % CI] (seeds) | extension (u/u_f) | RMS torque | RMS / peak root moment |"
            + (" test split: stabilized | test split: total cost ratio | test split: IQM [95 % CI] |" if split else ""),
            "|---|---|---|---|---|---|---|---|---|" + ("---|---|---|" if split else ""),
        ]
        for e in t["leaderboard"]:
            label = e["label"]
            if e.get("partial"):
                label += f" (*partial*: {e['cells']} of {e['expected_cells']} cells)"
            tail = _split_cells(e) if split else ""
            if not e["applicable"]:
                lines.append(f"| {label} | n/a | – | – | – | – | – | – | – |{tail}")
                continue
            iqm = "–"
            if "iqm_total_cost_ratio" in e:
                iqm = (
                    f"{_fmt(e['iqm_total_cost_ratio'])} [{_fmt(e['ci_low'])}, {_fmt(e['ci_high'])}] ({len(e['seeds'])})"
                )
            ext = e.get("extension")
            exact = e.get("extension_exact", True)
            if ext is None:
                ext_text = f"< {_fmt(min(t.get('speed_factors') or [1.0]), 2)}" if exact else "unknown"
            else:
                ext_text = _fmt(ext, 2) if exact else f"≥ {_fmt(ext, 2)}"
            stab = f"{e['stabilized']:.1%}"
            if e.get("not_applicable_cells"):
                stab += (
                    f" (of the {e['cells'] - e['not_applicable_cells']} cells where it applies; n/a in "
                    f"{e['not_applicable_cells']})"
                )
            lines.append(
                f"| {label} | {stab} | {_settle(e.get('settle_time'))} | {_fmt(e['total_cost_ratio'])} | "
                f"{_fmt(e['mean_cost_ratio'])} | {iqm} | {ext_text} | {_fmt(e['rms_torque'], 4)} | "
                f"{_fmt(e.get('rms_root_moment'), 4)} / {_fmt(e.get('peak_root_moment'), 4)} |{tail}"
            )
        na = [e for e in t["leaderboard"] if not e["applicable"]]
        for e in na:
            reason = str(e.get("reason", "")).split(":")[0]  # the first clause says why
            lines.append(f"\n*{e['label']}: n/a — {reason}.*")
        lines.append("")
        for file, caption in (
            (f"stabilized_{name}.png", "stabilized share"),
            (f"time_histories_{name}.png", "one matched episode"),
            (f"loci_{name}.png", "closed-loop loci"),
            (f"spectra_{name}.png", "bending spectra"),
        ):
            if file in figures:
                lines += [f"![{caption}, {name}]({file})", ""]
    for name in (s.get("tracks") or []) if isinstance(s, dict) else []:
        if name not in summary["tracks"]:
            lines += [f"## Track `{name}`", "", "No cell of this track is in the store yet.", ""]
    lines += _absent_lines(status)
    if summary.get("seconds") is not None:
        lines += [f"Run time (all runs into this folder): {summary['seconds']:.0f} s.", ""]
    lines += _provenance_line(summary)
    return "\n".join(lines)


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_KEYS), extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r.get(k) for k in CSV_KEYS})
    return buf.getvalue()


def write_reports(out: str | Path, store: ResultsStore | None = None) -> dict[str, Any]:
    """Write every report of ``out`` from its store (each file atomically); returns the summary.

    Figures first (a figure with nothing to draw is not written, and an older one of that name is
    removed), then the tables, which link only the figures that exist. Temporaries of killed
    writers are removed first.
    """
    out = Path(out)
    store = store if store is not None else ResultsStore(out, readonly=True)
    remove_stale_partials(out)
    summary = build_summary(store)
    rows = summary["cells"]
    from agents.benchmark.plots import plot_loci, plot_spectra, plot_stabilized, plot_time_histories

    meta = store.all_meta()
    figures: set[str] = set()

    def figure(file: str, wanted: bool, draw: Any, *args: Any) -> None:
        if not wanted:
            with contextlib.suppress(FileNotFoundError):
                (out / file).unlink()
            return
        with replacing(out / file) as tmp:
            draw(*args[:-1], tmp, args[-1])
        figures.add(file)

    for name, t in summary["tracks"].items():
        mine = [r for r in rows if r["track"] == name]
        figure(f"stabilized_{name}.png", True, plot_stabilized, mine, t, name)
        figure(f"time_histories_{name}.png", any(r.get("showcase") for r in mine), plot_time_histories, mine, name)
        figure(f"loci_{name}.png", bool(meta.get(f"loci:{name}")), plot_loci, meta.get(f"loci:{name}"), name)
        figure(
            f"spectra_{name}.png",
            "gust" in (t.get("env") or {}) and any(r.get("showcase") and r["showcase"].get("psd_phi1") for r in mine),
            plot_spectra,
            mine,
            name,
        )
    public = [{k: v for k, v in r.items() if k not in ("costs", "stabilized", "showcase")} for r in rows]
    for r in public:  # the leaderboard's ratios, per cell
        r.setdefault("total_cost_ratio", math.nan)
    write_json(out / "results.json", json_safe({**{k: v for k, v in summary.items() if k != "cells"}, "cells": public}))
    write_text(out / "results.csv", _csv(public))
    write_text(out / "results.md", _markdown(summary, figures))
    return summary
