"""The benchmark's results store: every finished cell committed as it finishes, so a run survives a kill.

One SQLite file (``results.db`` in the output folder) with one table of cells keyed by
``(track, scenario, controller, seed)``; a cell's row is its metrics as JSON. A cell is
written in one transaction when it is complete, so a killed run leaves complete cells and
nothing else; ``--resume`` computes only the cells the store does not have, and the
reports (markdown, CSV, JSON, plots) are rebuilt from the store alone
(``flutter-env report DIR``). The run's metadata (the set, the tracks' references,
trained runs) goes into a key-value table the same way.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path
from typing import Any

__all__ = ["CellKey", "ResultsStore", "json_safe"]

CellKey = tuple[str, str, str, int]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS cells (
    track TEXT NOT NULL, scenario TEXT NOT NULL, controller TEXT NOT NULL, seed INTEGER NOT NULL,
    row TEXT NOT NULL, finished REAL NOT NULL,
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


class ResultsStore:
    """The SQLite store of one benchmark output folder (see the module docstring)."""

    FILE = "results.db"

    def __init__(self, folder: str | Path) -> None:
        self.path = Path(folder) / self.FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with closing(self._connect()) as db, db:
            db.executescript(_SCHEMA)

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=60.0)
        db.execute("PRAGMA journal_mode=WAL")  # a killed writer never corrupts what was committed
        db.execute("PRAGMA synchronous=NORMAL")
        return db

    # --- cells ---------------------------------------------------------------------------------------
    def put(self, key: CellKey, row: dict[str, Any]) -> None:
        """Commit one finished cell (replacing an older one with the same key)."""
        track, scenario, controller, seed = key
        text = json.dumps(json_safe(row), sort_keys=True)
        with closing(self._connect()) as db, db:
            db.execute("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?, ?, ?)",
                       (track, scenario, controller, int(seed), text, time.time()))  # fmt: skip

    def keys(self) -> set[CellKey]:
        with closing(self._connect()) as db:
            return {(t, s, c, int(k)) for t, s, c, k in db.execute(
                "SELECT track, scenario, controller, seed FROM cells")}  # fmt: skip

    def rows(self) -> Iterator[dict[str, Any]]:
        """Every cell's row, in a stable order (track, scenario, controller, seed)."""
        with closing(self._connect()) as db:
            cur = db.execute("SELECT row FROM cells ORDER BY track, scenario, controller, seed")
            for (text,) in cur:
                yield _json_restore(json.loads(text))

    def __len__(self) -> int:
        with closing(self._connect()) as db:
            return int(db.execute("SELECT COUNT(*) FROM cells").fetchone()[0])

    # --- metadata -------------------------------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        with closing(self._connect()) as db, db:
            db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(json_safe(value))))

    def meta(self, key: str, default: Any = None) -> Any:
        with closing(self._connect()) as db:
            found = db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return default if found is None else _json_restore(json.loads(found[0]))

    def all_meta(self) -> dict[str, Any]:
        with closing(self._connect()) as db:
            return {k: _json_restore(json.loads(v)) for k, v in db.execute("SELECT key, value FROM meta")}
