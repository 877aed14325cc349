"""Benchmark sets of ``configs/benchmark.yml``: validated, and the scenarios they span."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.configs import config_path
from agents.learning.config import read_yaml
from flutter_env.errors import InvalidParameterError
from flutter_env.params import get_preset
from flutter_env.plant.gusts import parse_gust

__all__ = ["BenchmarkSet", "Scenario", "load_benchmark"]


@dataclass(frozen=True)
class BenchmarkSet:
    """One named set of ``configs/benchmark.yml`` (validated)."""

    name: str
    presets: tuple[str, ...]
    speed_factors: tuple[float, ...]
    max_torques: tuple[float, ...]
    init_scales: tuple[float, ...]
    gusts: tuple[dict[str, Any] | None, ...]
    episodes: int
    seed: int
    lqr_design_factor: float
    schedule_points: int
    ppo: dict[str, Any] = field(default_factory=dict)


_SET_KEYS = {"presets", "speed_factors", "max_torques", "init_scales", "gusts", "episodes", "seed",
             "lqr_design_factor", "schedule_points", "ppo"}  # fmt: skip
_PPO_KEYS = {"config", "env", "scenario", "timesteps", "seed", "train_env"}


def _positive_list(name: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise InvalidParameterError(f"{name} must be a non-empty list")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise InvalidParameterError(f"{name} entries must be numbers > 0, got {v!r}")
        out.append(float(v))
    return tuple(out)


def load_benchmark(path: str | Path | None, name: str = "quick", **overrides: Any) -> BenchmarkSet:
    """Read set ``name`` of ``path`` (``yaml.safe_load``); unknown keys are errors naming them."""
    path = config_path(path, "benchmark.yml")
    data = read_yaml(path)
    if not isinstance(data, Mapping) or name not in data:
        raise InvalidParameterError(f"{path}: no benchmark set {name!r}; sets: {sorted(data or {})}")
    entry = dict(data[name])
    entry.update({k: v for k, v in overrides.items() if v is not None})
    unknown = sorted(set(entry) - _SET_KEYS)
    if unknown:
        raise InvalidParameterError(f"{path}: set {name}: unknown key(s) {unknown}; allowed: {sorted(_SET_KEYS)}")
    ppo = dict(entry.get("ppo") or {})
    unknown = sorted(set(ppo) - _PPO_KEYS)
    if unknown:
        raise InvalidParameterError(f"{path}: set {name}: ppo: unknown key(s) {unknown}; allowed: {sorted(_PPO_KEYS)}")
    presets = tuple(entry.get("presets") or [])
    for p in presets:
        get_preset(p)
    if not presets:
        raise InvalidParameterError(f"{path}: set {name}: presets must be a non-empty list")
    gusts = tuple(None if g is None else dict(g) for g in entry.get("gusts", [None]))
    for g in gusts:
        parse_gust(g)
    episodes = entry.get("episodes", 50)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InvalidParameterError(f"episodes must be an integer >= 1, got {episodes!r}")
    points = entry.get("schedule_points", 21)
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise InvalidParameterError(f"schedule_points must be an integer >= 2, got {points!r}")
    factors = _positive_list("speed_factors", entry.get("speed_factors"))
    return BenchmarkSet(
        name=name, presets=presets, speed_factors=tuple(sorted(factors)),
        max_torques=_positive_list("max_torques", entry.get("max_torques")),
        init_scales=_positive_list("init_scales", entry.get("init_scales")),
        gusts=gusts, episodes=episodes, seed=int(entry.get("seed", 2_000_000)),
        lqr_design_factor=_positive_list("lqr_design_factor", [entry.get("lqr_design_factor", 2.0)])[0],
        schedule_points=points, ppo=ppo,
    )  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    """One combination of preset, flow speed, torque limit, initial scale and gust."""

    preset: str
    factor: float
    flow_speed: float
    max_torque: float
    init_scale: float
    gust: dict[str, Any] | None

    @property
    def gust_name(self) -> str:
        return "none" if self.gust is None else str(self.gust.get("type"))

    @property
    def name(self) -> str:
        return (f"{self.preset} u={self.factor:g}u_f tau_max={self.max_torque:g} "
                f"init={self.init_scale:g} gust={self.gust_name}")  # fmt: skip

    def env_kwargs(self) -> dict[str, Any]:
        return {"params": self.preset, "flow_speed": self.flow_speed, "observe_flow_speed": True,
                "max_torque": self.max_torque, "init_scale": self.init_scale, "gust": self.gust}  # fmt: skip


