"""scripts/learning_curves.py: the flattening step and the table of a benchmark folder's trainings."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # (subprocesses)

ROOT = Path(__file__).resolve().parents[1]


def _run(folder: Path, name: str, ratios: list[float], step: int = 100) -> None:
    run = folder / "runs" / name
    run.mkdir(parents=True)
    curve = [
        {"timesteps": i * step, "seconds": 2.0 * i, "eval_total_cost_ratio": r, "best": True}
        for i, r in enumerate(ratios)
    ]
    (run / "curve.json").write_text(json.dumps(curve), encoding="utf-8")


def test_the_table_gives_each_curve_its_flattening_step(tmp_path: Path) -> None:
    # best so far 10, 5, 2, 1.03, 1.03, 1.01: within 2 % of 1.01 from step 300 on
    _run(tmp_path, "sensors-ppo-seed0", [10.0, 5.0, 2.0, 1.03, 1.2, 1.01])
    _run(tmp_path, "sensors-ppo-seed1", [10.0, 5.0, 2.0, 1.03, 1.2, 1.01])
    _run(tmp_path, "ideal-ars-seed0", [1.5, 1.0, 1.0], step=1000)  # flat from its second evaluation
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "learning_curves.py"), str(tmp_path), "--out", str(tmp_path / "c.png")],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line for line in out.splitlines() if line.startswith("| ")}
    assert "| 2 | 500 | 1.01 | 300 | 10 |" in rows[("sensors", "ppo")]
    assert "| 1 | 2,000 | 1 | 1,000 | 4 |" in rows[("ideal", "ars")]
    assert (tmp_path / "c.png").stat().st_size > 0


def test_a_folder_without_runs_is_named(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "learning_curves.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "has no runs/ folder" in proc.stderr
