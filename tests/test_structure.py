"""The structure holds: one-way layers, one source for the env's keywords, configs that travel with the package."""

from __future__ import annotations

import inspect
import re
from dataclasses import fields
from pathlib import Path

import pytest

from agents.configs import default_configs
from flutter_env.env import TwoPlateWingEnv
from flutter_env.plant.config import EnvConfig, keywords
from flutter_env.vector_env import TwoPlateWingVectorEnv

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept() -> None:
    importlinter = pytest.importorskip("importlinter.cli")
    assert importlinter.lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0


def test_the_docstring_table_is_the_config() -> None:
    doc = TwoPlateWingEnv.__doc__ or ""
    table = doc[doc.index("## Arguments") : doc.index("An unknown keyword")]
    rows = [r for r in table.splitlines() if r.strip().startswith("| ``")]
    named = [re.match(r"\s*\| ``(\w+)``", r).group(1) for r in rows]  # type: ignore[union-attr]
    assert named == [f.name for f in fields(EnvConfig)]
    for row, f in zip(rows, fields(EnvConfig), strict=True):
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        assert cells[3] == f.metadata["meaning"].replace("`", "``")
        default = f.default
        assert cells[1] == (
            "None"
            if default is None
            else f'"{default}"'
            if isinstance(default, str)
            else "all four"
            if f.name == "actuated"
            else repr(default)
        )


def test_the_signatures_are_the_config() -> None:
    sig = inspect.signature(TwoPlateWingEnv)
    assert list(sig.parameters) == list(keywords())
    assert {name: p.default for name, p in sig.parameters.items()} == {f.name: f.default for f in fields(EnvConfig)}
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['bogus'\]; known: params, aero"):
        TwoPlateWingEnv(bogus=1)
    with pytest.raises(TypeError, match="unknown keyword"):
        TwoPlateWingVectorEnv(2, bogus=1)


def test_the_top_level_configs_are_the_packaged_ones() -> None:
    shipped = default_configs()
    assert {"ppo.yml", "benchmark.yml"} <= set(shipped)
    top = ROOT / "configs"
    for name, path in shipped.items():
        assert (top / name).resolve() == path.resolve(), name
    assert sorted(p.name for p in top.glob("*.yml")) == sorted(shipped)


def test_config_round_trips_through_its_keywords() -> None:
    cfg = EnvConfig(
        flow_speed=(0.2, 0.5),
        actuated=("phi1", "theta2"),
        max_torque=[0.3, 0.1],
        observation="sensors",
        obs_noise=0.01,
        actuator={"bandwidth": 20.0, "delay": 2},
        uncertainty={"k1": 0.2, "g1": [0.8, 1.2]},
        flow_speed_bias=0.05,
        faults={"actuator": "theta2", "kind": "loss", "effectiveness": 0.5, "at": [1.0, 2.0]},
        gust={"type": "dryden", "intensity": 0.01},
    )
    again = EnvConfig(**cfg.to_kwargs())
    assert again.to_kwargs() == cfg.to_kwargs()
    assert cfg.replace(dt=0.05).dt == 0.05 and cfg.replace(dt=0.05).actuated == cfg.actuated
