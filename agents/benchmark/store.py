"""The benchmark's results store: every finished cell committed as it finishes, so a run survives a kill.

One SQLite file (``results.db`` in the output folder) with one table of cells keyed by
``(track, scenario, controller, seed)``; a cell's row is its metrics as JSON. A cell is
written in one transaction when it is complete, so a killed run leaves complete cells and
nothing else; ``--resume`` computes only the cells the store does not have, and the
reports (markdown, CSV, JSON, plots) are rebuilt from the store alone
(``flutter-env report DIR``). The run's metadata (the set, the tracks' references,
trained runs, the provenance of each run) goes into a key-value table the same way. A cell
that failed is recorded in a third table with its message (until a later run computes it),
so that the report can list it.

:func:`config_hash` names the configuration a store's cells belong to (the set, its tracks, budgets
and seeds); :func:`merge_stores` merges the stores of several machines or runs of one configuration
into one, and refuses stores of different configurations.

A damaged file (not SQLite, a row that is not JSON) raises
:class:`~flutter_env.errors.InvalidParameterError` naming the file and what to do;
``readonly=True`` (the report) never writes into the file.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from contextlib import closing, contextmanager
from pathlib import Path
from typing import Any

from flutter_env.errors import InvalidParameterError

__all__ = ["CellKey", "ResultsStore", "config_hash", "json_safe", "merge_stores"]

CellKey = tuple[str, str, str, int]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS cells (
    track TEXT NOT NULL, scenario TEXT NOT NULL, controller TEXT NOT NULL, seed INTEGER NOT NULL,
    row TEXT NOT NULL, finished REAL NOT NULL,
    PRIMARY KEY (track, scenario, controller, seed)
);
CREATE TABLE IF NOT EXISTS failures (
    track TEXT NOT NULL, scenario TEXT NOT NULL, controller TEXT NOT NULL, seed INTEGER NOT NULL,
    message TEXT NOT NULL, finished REAL NOT NULL,
    PRIMARY KEY (track, scenario, controller, seed)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as ``None``, ``"inf"`` or ``"-inf"`` and numpy scalars as Python ones."""
    import math

    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return json_safe(value.item())
    return value


def _json_restore(value: Any) -> Any:
    if value == "inf":
        return float("inf")
    if value == "-inf":
        return float("-inf")
    if isinstance(value, dict):
        return {k: _json_restore(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_restore(v) for v in value]
    return value


def _describe(key: CellKey) -> str:
    return f"{key[0]} / {key[1]} / {key[2]} seed {key[3]}"


class ResultsStore:
    """The SQLite store of one benchmark output folder (see the module docstring).

    ``readonly`` opens an existing store without writing to it (``flutter-env report``): a missing
    file, or one without the store's tables (empty, or another program's database), is an error.
    A file that is not an SQLite database, or a row that is not JSON, is an
    :class:`~flutter_env.errors.InvalidParameterError` that names the file and what to do.
    """

    FILE = "results.db"

    def __init__(self, folder: str | Path, *, readonly: bool = False) -> None:
        self.path = Path(folder) / self.FILE
        self.readonly = readonly
        if readonly:
            if not self.path.is_file():
                raise InvalidParameterError(f"{Path(folder)} holds no benchmark results ({self.FILE} is missing)")
            with self._guard(), closing(self._connect()) as db:
                tables = {n for (n,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"cells", "meta"} <= tables:
                raise InvalidParameterError(
                    f"{self.path} holds no benchmark results (an empty or foreign SQLite "
                    "file, no 'cells' table): run flutter-env benchmark into this folder, "
                    "or remove the file"
                )
            self._has_failures = "failures" in tables
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._guard(), closing(self._connect()) as db, db:
            db.executescript(_SCHEMA)
        self._has_failures = True

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """SQLite's errors as one line naming the file and what to do."""
        try:
            yield
        except sqlite3.DatabaseError as exc:
            raise InvalidParameterError(
                f"{self.path} is not a readable benchmark results store ({exc}): move it "
                "away and rerun the benchmark, or choose another --out"
            ) from None

    def _connect(self) -> sqlite3.Connection:
        if self.readonly:
            return sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=60.0)
        db = sqlite3.connect(self.path, timeout=60.0)
        db.execute("PRAGMA journal_mode=WAL")  # a killed writer never corrupts what was committed
        db.execute("PRAGMA synchronous=NORMAL")
        return db

    def _decode(self, text: str, what: str, delete: str) -> Any:
        try:
            return _json_restore(json.loads(text))
        except json.JSONDecodeError as exc:
            raise InvalidParameterError(
                f"{self.path}: {what} is not valid JSON ({exc}): the store is damaged; "
                f'delete it (sqlite3 {self.path} "{delete}") and rerun flutter-env '
                "benchmark with --resume"
            ) from None

    # --- cells ---------------------------------------------------------------------------------------
    def put(self, key: CellKey, row: dict[str, Any]) -> None:
        """Commit one finished cell (replacing an older one with the same key, and its failure if any)."""
        track, scenario, controller, seed = key
        text = json.dumps(json_safe(row), sort_keys=True)
        with self._guard(), closing(self._connect()) as db, db:
            db.execute(
                "INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?, ?, ?)",
                (track, scenario, controller, int(seed), text, time.time()),
            )
            db.execute(
                "DELETE FROM failures WHERE track = ? AND scenario = ? AND controller = ? AND seed = ?",
                (track, scenario, controller, int(seed)),
            )

    def put_failure(self, key: CellKey, message: str) -> None:
        """Record that cell ``key`` failed (``--resume`` runs it again; the report lists it)."""
        track, scenario, controller, seed = key
        with self._guard(), closing(self._connect()) as db, db:
            db.execute(
                "INSERT OR REPLACE INTO failures VALUES (?, ?, ?, ?, ?, ?)",
                (track, scenario, controller, int(seed), str(message), time.time()),
            )

    def failures(self) -> dict[CellKey, str]:
        """The cells that failed and are not in the store since, with their messages."""
        if not self._has_failures:
            return {}
        with self._guard(), closing(self._connect()) as db:
            return {
                (t, s, c, int(k)): m
                for t, s, c, k, m in db.execute(
                    "SELECT track, scenario, controller, seed, message FROM failures "
                    "ORDER BY track, scenario, controller, seed"
                )
            }

    def keys(self) -> set[CellKey]:
        with self._guard(), closing(self._connect()) as db:
            return {
                (t, s, c, int(k)) for t, s, c, k in db.execute("SELECT track, scenario, controller, seed FROM cells")
            }

    def rows(self) -> Iterator[dict[str, Any]]:
        """Every cell's row, in a stable order (track, scenario, controller, seed)."""
        with self._guard(), closing(self._connect()) as db:
            found = db.execute(
                "SELECT track, scenario, controller, seed, row FROM cells ORDER BY track, scenario, controller, seed"
            ).fetchall()
        for t, s, c, k, text in found:
            where = f"track = '{t}' AND scenario = '{s}' AND controller = '{c}' AND seed = {int(k)}"
            yield self._decode(
                text, f"the row of cell {_describe((t, s, c, int(k)))}", f"DELETE FROM cells WHERE {where}"
            )

    def __len__(self) -> int:
        with self._guard(), closing(self._connect()) as db:
            return int(db.execute("SELECT COUNT(*) FROM cells").fetchone()[0])

    # --- metadata -------------------------------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        with self._guard(), closing(self._connect()) as db, db:
            db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(json_safe(value))))

    def meta(self, key: str, default: Any = None) -> Any:
        with self._guard(), closing(self._connect()) as db:
            found = db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        if found is None:
            return default
        return self._decode(found[0], f"the metadata {key!r}", f"DELETE FROM meta WHERE key = '{key}'")

    def all_meta(self) -> dict[str, Any]:
        with self._guard(), closing(self._connect()) as db:
            found = db.execute("SELECT key, value FROM meta").fetchall()
        return {k: self._decode(v, f"the metadata {k!r}", f"DELETE FROM meta WHERE key = '{k}'") for k, v in found}


def config_hash(described: Any) -> str | None:
    """The SHA-256 (hex) of the set a store's cells belong to (its ``set`` metadata: tracks, env keywords, grids,
    controllers, seeds, episodes, budgets; not the file it was read from), of its canonical JSON; ``None`` without
    one."""
    import hashlib

    if not isinstance(described, dict):
        return None
    canonical = {k: v for k, v in described.items() if k != "source"}
    text = json.dumps(json_safe(canonical), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


#: Row entries that say where and how fast a cell ran, not what it measured (a merge compares the others).
RUN_ENTRIES = ("seconds", "node")


def merge_stores(out: str | Path, sources: list[str | Path], log: Any = print) -> ResultsStore:
    """Merge the stores of the folders ``sources`` (read only) into the store of ``out``.

    Every store (and ``out``'s, if it holds one) must hold cells of the same configuration (the same
    :func:`config_hash`), else :class:`~flutter_env.errors.InvalidParameterError` names each folder's hash. A cell
    in several stores is taken from the first; where their measurements differ (a cell run twice on different
    machines) the first is kept and the count is logged. Failures are kept for cells that no store holds; the
    provenance lists are joined, the run times added, and ``merged_from`` names each source with its count.
    """
    if not sources:
        raise InvalidParameterError("give at least one store to merge")
    out = Path(out)
    stores = [ResultsStore(s, readonly=True) for s in sources]
    hashes = {str(s): config_hash(st.meta("set")) for s, st in zip(sources, stores, strict=True)}
    target_hash = None
    if (out / ResultsStore.FILE).is_file():
        existing = ResultsStore(out, readonly=True)
        target_hash = config_hash(existing.meta("set"))
        if target_hash is not None:
            hashes = {str(out): target_hash, **hashes}
    missing = [k for k, v in hashes.items() if v is None]
    if missing:
        raise InvalidParameterError(f"{missing[0]} names no benchmark set (its metadata is missing): nothing to merge")
    if len(set(hashes.values())) > 1:
        listed = "; ".join(f"{k}: {v[:12]}" for k, v in hashes.items())
        raise InvalidParameterError(
            f"the stores hold results of different benchmark configurations (config hash {listed}): only stores of "
            "the same set, tracks, budgets and seeds can share a table"
        )
    target = ResultsStore(out)
    have = {tuple(r[k] for k in ("track", "scenario", "controller", "seed")): r for r in target.rows()}
    if target_hash is None:
        for key, value in stores[0].all_meta().items():
            if key not in ("provenance", "seconds", "merged_from"):
                target.set_meta(key, value)
    provenance = list(target.meta("provenance", []))
    seconds = float(target.meta("seconds", 0.0) or 0.0)
    merged = list(target.meta("merged_from", []))
    differ = 0
    for folder, st in zip(sources, stores, strict=True):
        meta = st.all_meta()
        for key, value in meta.items():  # the loci and the runs a first store may lack
            if key.startswith("loci:") and target.meta(key) is None:
                target.set_meta(key, value)
        runs = {**meta.get("runs", {}), **target.meta("runs", {})}
        if runs:
            target.set_meta("runs", runs)
        added = 0
        for row in st.rows():
            key = (row["track"], row["scenario"], row["controller"], int(row["seed"]))
            if key in have:
                ours = {k: v for k, v in have[key].items() if k not in RUN_ENTRIES}
                if json_safe(ours) != json_safe({k: v for k, v in row.items() if k not in RUN_ENTRIES}):
                    differ += 1
                continue
            target.put(key, row)
            have[key] = row
            added += 1
        for key, message in st.failures().items():
            if key not in have:
                target.put_failure(key, message)
        provenance += [p for p in meta.get("provenance", []) if p not in provenance]
        seconds += float(meta.get("seconds", 0.0) or 0.0)
        merged.append({"folder": str(Path(folder).resolve()), "cells": added, "config_hash": hashes[str(folder)]})
        log(f"merged {added} cell(s) of {folder}")
    if differ:
        log(f"{differ} cell(s) held by more than one store measured differently: the first store's are kept")
    target.set_meta("provenance", provenance)
    target.set_meta("seconds", seconds)
    target.set_meta("merged_from", merged)
    return target
