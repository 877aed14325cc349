"""The worked example of docs/maintainers/adding-to-the-plant.md: its code, as written there, behaves as it says."""

from __future__ import annotations

import re
from pathlib import Path

import numba
import numpy as np

PAGE = Path(__file__).resolve().parents[1] / "docs" / "maintainers" / "adding-to-the-plant.md"


def _page_code() -> dict:
    """Run every Python block of the page, in order, in one namespace (with numpy and numba)."""
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)
    assert len(blocks) == 6
    namespace: dict = {"np": np, "numba": numba}
    for block in blocks:
        exec(compile(block, str(PAGE), "exec"), namespace)
    return namespace


def test_the_saturating_sensor_reads_its_range_at_most() -> None:
    ns = _page_code()
    assert "setting(" in ns["SATURATION_SETTING"]
    rec = np.zeros(1, np.dtype([(k, t) for k, (t, _) in ns["saturation_field"](0.5).items()]))
    rec["saturation"] = ns["saturation_field"](0.5)["saturation"][1]
    obs = np.array([[0.2, -0.7, 3.0, np.nan]], dtype=np.float32)
    ns["saturate"](rec[0], obs)
    np.testing.assert_array_equal(obs[0, :3], np.float32([0.2, -0.5, 0.5]))
    assert np.isnan(obs[0, 3])
    assert ns["saturation_field"](None)["saturation"][1] == np.inf


def test_backlash_does_not_pass_a_reversal_smaller_than_its_play() -> None:
    ns = _page_code()
    config, state = ns["backlash_fields"](0.2, 1)
    rec = np.zeros(1, np.dtype([(k, t) for k, (t, _) in config.items()]))
    rec["gap"] = config["gap"][1]
    wing = np.zeros(1, np.dtype([state]))
    outputs = [ns["backlash"](rec[0], wing[0], 0, v) for v in (0.05, 0.5, 0.45, 0.35, 0.3, 0.0)]
    # the play (0.1 each way) is taken up first; a reversal of up to 0.2 leaves the output where it was
    np.testing.assert_allclose(outputs, [0.0, 0.4, 0.4, 0.4, 0.4, 0.1])
