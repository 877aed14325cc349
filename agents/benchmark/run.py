"""``flutter-env benchmark``: LQR versus learned control versus open loop, on matched seeded episodes.

For each preset of a benchmark set (``configs/benchmark.yml``) the flow speeds
are multiples of its open-loop flutter speed ``u_f``; every combination of speed,
torque limit, initial-state scale and gust is a scenario, and every controller
runs the same seeded episodes in it. The scores come from the trajectories
(:func:`agents.evaluation.episode_metrics`), not from the reward; the linear and
linearized controllers also get their closed-loop flutter speed from the shared
eigen-analysis.

Controllers:

- ``open_loop``: zero torque;
- ``lqr_fixed``: discrete LQR designed at ``lqr_design_factor * u_f`` and used at every speed;
- ``lqr_scheduled``: discrete LQR designed on a grid of speeds containing every
  scenario speed, interpolated by the observed speed: the exact LQR of each scenario,
  and the reference ``J_LQR`` of the cost ratio;
- ``ppo``: trained once per preset on the nominal env with the flow speed drawn from
  the scenario range (observed), or loaded from a run folder. Its torque law is the
  one it was trained with; under another torque limit its torque is clipped to that
  limit.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import BenchmarkSet, Scenario
from agents.benchmark.controllers import TorqueLaw, ppo_policy
from agents.benchmark.report import write_outputs
from agents.closed_loop import closed_loop_speeds
from agents.controllers import LQRController, LQRDesign, OpenLoop, ScheduledLQRController, design_dlqr, design_model
from agents.evaluation import episode_metrics, rollout
from flutter_env.analysis import eigen_sweep, flutter_speed
from flutter_env.errors import InvalidParameterError
from flutter_env.params import get_preset
from flutter_env.plant.config import EnvConfig

__all__ = ["run_benchmark"]


def _design_grid(bset: BenchmarkSet, speeds: np.ndarray, design_speed: float) -> np.ndarray:
    grid = np.linspace(speeds.min(), speeds.max(), bset.schedule_points)
    return np.unique(np.concatenate([grid, speeds, [design_speed]]))


def run_benchmark(
    bset: BenchmarkSet,
    out: str | Path,
    *,
    ppo_runs: Mapping[str, str | Path] | None = None,
    progress: bool = True,
    verbose: bool = True,
) -> list[dict[str, Any]]:
    """Run the benchmark set into ``out``; returns the result rows (also written as JSON, CSV, markdown)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {k: Path(v) for k, v in (ppo_runs or {}).items()}
    unknown = sorted(set(runs) - set(bset.presets))
    if unknown:
        raise InvalidParameterError(f"--ppo-run for preset(s) {unknown} not in the set's presets {bset.presets}")
    log = print if verbose else (lambda *a, **k: None)
    start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    extras: dict[str, Any] = {"set": bset.name, "presets": {}}
    keep: dict[str, Any] = {}
    for preset in bset.presets:
        params = get_preset(preset)
        u_f = flutter_speed(params)
        if u_f is None:
            raise InvalidParameterError(f"preset {preset} has no flutter speed below u_max")
        speeds = np.array(bset.speed_factors) * u_f
        design_u = bset.lqr_design_factor * u_f
        policy, how = ppo_policy(bset, preset, speeds, out, runs, progress, log)
        nominal = EnvConfig(params=preset, flow_speed=float(design_u), observe_flow_speed=True)
        fixed_design = design_dlqr(design_model(nominal, design_u))
        grid = _design_grid(bset, speeds, design_u)
        designs = [design_dlqr(design_model(nominal, float(u))) for u in grid]
        analysis = _closed_loop(nominal, fixed_design, designs, policy, speeds, u_f)
        extras["presets"][preset] = {"flutter_speed": u_f, "speeds": speeds.tolist(), "lqr_design_speed": design_u,
                                     "ppo": how, "closed_loop_flutter_speed": analysis}  # fmt: skip
        scenarios = [Scenario(preset, f, float(u), m, s0, g) for (f, u), m, s0, g in itertools.product(
            zip(bset.speed_factors, speeds, strict=True), bset.max_torques, bset.init_scales, bset.gusts)]
        iterator = _progress(scenarios, f"benchmark {preset}", progress)
        for sc in iterator:
            config = EnvConfig(**sc.env_kwargs())
            controllers = {
                "open_loop": OpenLoop(config.n_act),
                "lqr_fixed": LQRController(fixed_design, config),
                "lqr_scheduled": ScheduledLQRController(designs, config),
                "ppo": TorqueLaw(policy, policy.env_config.max_torque, config.max_torque),
            }
            batches = {name: rollout(c, episodes=bset.episodes, seed=bset.seed, env_kwargs=sc.env_kwargs())
                       for name, c in controllers.items()}  # fmt: skip
            ref = batches["lqr_scheduled"].cost
            for name, batch in batches.items():
                m = episode_metrics(batch, ref)
                rows.append({"scenario": sc.name, "preset": preset, "controller": name,
                             "flow_speed": sc.flow_speed, "flow_speed_ratio": sc.factor,
                             "max_torque": sc.max_torque, "init_scale": sc.init_scale, "gust": sc.gust_name,
                             **m, "closed_loop_flutter_speed": analysis[name]})  # fmt: skip
            if _is_showcase(bset, sc):
                keep[preset] = (sc, batches)
        extras["presets"][preset]["sweeps"] = _sweeps(nominal, fixed_design, designs, policy, speeds, u_f)
    extras["seconds"] = time.perf_counter() - start
    write_outputs(out, rows, extras, keep, bset)
    log(f"benchmark {bset.name}: {len(rows)} rows in {extras['seconds']:.1f} s -> {out}")
    return rows


def _progress(items: list[Any], desc: str, enabled: bool) -> Any:
    if not enabled:
        return items
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is in the train extra
        return items
    return tqdm(items, desc=desc, unit="scenario")


def _is_showcase(bset: BenchmarkSet, sc: Scenario) -> bool:
    """The scenario whose episode the time-history plot shows: ~4 u_f, nominal torque, first scale, no gust."""
    target_f = min(bset.speed_factors, key=lambda f: abs(f - 4.0))
    target_m = min(bset.max_torques, key=lambda m: abs(m - 0.2))
    return (sc.factor == target_f and sc.max_torque == target_m and sc.init_scale == bset.init_scales[0]
            and sc.gust is None)  # fmt: skip


def _closed_loop(nominal: EnvConfig, fixed: LQRDesign, designs: Sequence[LQRDesign], policy: Any,
                 speeds: np.ndarray, u_f: float) -> dict[str, float | None]:  # fmt: skip
    """Closed-loop critical speeds (sampled loop) of the linear and linearized controllers."""
    from agents.learning.policy_io import gain_function

    u_max = float(max(5.0, 2 * speeds.max()))
    fixed_c = LQRController(fixed, nominal)
    sched = ScheduledLQRController(designs, nominal)
    ppo_gain = gain_function(policy)
    out: dict[str, float | None] = {"open_loop": u_f}
    out["lqr_fixed"] = closed_loop_speeds(fixed_c, u_max=u_max).speeds.critical_speed
    out["lqr_scheduled"] = closed_loop_speeds(sched, u_max=u_max, n_grid=101).speeds.critical_speed
    s = policy.env_config
    out["ppo"] = closed_loop_speeds(ppo_gain, s.params, actuated=s.actuated, dt=s.dt, u_max=u_max,
                                    n_grid=61).speeds.critical_speed  # fmt: skip
    return out


def _sweeps(nominal: EnvConfig, fixed: LQRDesign, designs: Sequence[LQRDesign], policy: Any,
            speeds: np.ndarray, u_f: float) -> dict[str, Any]:  # fmt: skip
    """Closed-loop eigenvalues (sampled loop, s = log z / dt) versus u, for the loci plot."""
    from agents.learning.policy_io import gain_function

    u = np.linspace(0.0, 1.25 * speeds.max(), 121)
    sched = ScheduledLQRController(designs, nominal)
    s = policy.env_config
    gains = {"open_loop": None, "lqr_fixed": fixed.K, "lqr_scheduled": sched.gain, "ppo": gain_function(policy)}
    out = {}
    for name, gain in gains.items():
        sw = eigen_sweep(s.params, u, gain=gain, actuated=s.actuated, dt=s.dt)
        out[name] = {"u": u.tolist(), "re": sw.eigenvalues.real.tolist()}
    return out


