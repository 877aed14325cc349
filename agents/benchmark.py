"""``flutter-env benchmark``: LQR versus learned control versus open loop, on matched seeded episodes.

For each preset of a benchmark set (``configs/benchmark.yml``) the flow speeds
are multiples of its open-loop flutter speed ``u_f``; every combination of speed,
torque limit, initial-state scale and gust is a scenario, and every controller
runs the same seeded episodes in it. The scores come from the trajectories
(:func:`agents.evaluate.episode_metrics`), not from the reward; the linear and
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

import csv
import itertools
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.closed_loop import closed_loop_speeds
from agents.evaluate import episode_metrics, rollout
from agents.lqr import LQRController, LQRDesign, ScheduledLQRController, design_dlqr
from agents.plots import CONTROLLERS, LABELS
from flutter_env.analysis import eigen_sweep, flutter_speed
from flutter_env.dynamics import EnvSettings, make_settings
from flutter_env.errors import InvalidParameterError, require
from flutter_env.gusts import parse_gust
from flutter_env.params import get_preset

__all__ = ["BenchmarkSet", "Scenario", "load_benchmark", "run_benchmark"]

ROW_KEYS = ("scenario", "preset", "controller", "flow_speed", "flow_speed_ratio", "max_torque", "init_scale",
            "gust", "episodes", "stabilized_rate", "diverged_rate", "mean_cost", "cost_ratio_vs_lqr",
            "decay_rate", "peak_angle", "rms_angle", "rms_torque", "settle_time", "saturated_fraction",
            "closed_loop_flutter_speed")  # fmt: skip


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


def load_benchmark(path: str | Path, name: str = "quick", **overrides: Any) -> BenchmarkSet:
    """Read set ``name`` of ``path`` (``yaml.safe_load``); unknown keys are errors naming them."""
    require("yaml", "train")
    import yaml

    data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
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


class OpenLoop:
    """Zero torque (the SB3 predictor protocol)."""

    def __init__(self, n_act: int) -> None:
        self.n_act = n_act

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        obs = np.asarray(observation)
        return np.zeros((*obs.shape[:-1], self.n_act), dtype=np.float32), state


class TorqueLaw:
    """A learned policy's own torque law under another torque limit.

    The policy was trained with ``trained_max_torque``: its torque is
    ``action * trained_max_torque``; the scenario's actuators apply at most
    ``max_torque``, so the normalized action becomes ``clip(torque / max_torque, -1, 1)``.
    """

    def __init__(self, policy: Any, trained_max_torque: np.ndarray, max_torque: np.ndarray) -> None:
        self.policy = policy
        self.scale = np.asarray(trained_max_torque, dtype=float) / np.asarray(max_torque, dtype=float)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return np.clip(np.asarray(action) * self.scale, -1.0, 1.0).astype(np.float32), state


def _ppo_policy(bset: BenchmarkSet, preset: str, speeds: np.ndarray, out: Path, ppo_runs: Mapping[str, Path],
                progress: bool, log: Any) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """Load the preset's run from ``ppo_runs`` or train one; returns (policy, how)."""
    from agents.policy_io import load_policy

    if preset in ppo_runs:
        policy = load_policy(ppo_runs[preset])
        how = {"source": "loaded", "run_dir": str(ppo_runs[preset])}
    else:
        from agents.config import load_config
        from agents.train import train

        spec = bset.ppo
        config = load_config(spec.get("config", "configs/ppo.yml"), env_id=spec.get("env", "TwoPlateWing-v0"),
                             scenario=spec.get("scenario"))  # fmt: skip
        config.env_kwargs = {**config.env_kwargs, **dict(spec.get("train_env") or {}), "params": preset,
                             "flow_speed": [float(speeds.min()), float(speeds.max())],
                             "observe_flow_speed": True}  # fmt: skip
        run_dir = out / f"ppo-{preset}"
        log(f"training PPO for {preset}: speeds {speeds.min():.4f}..{speeds.max():.4f}, "
            f"{spec.get('timesteps', config.n_timesteps)} timesteps -> {run_dir}")  # fmt: skip
        result = train(config, run_dir, seed=int(spec.get("seed", 0)), timesteps=spec.get("timesteps"),
                       progress_bar=progress, test_episodes=0, command=["flutter-env", "benchmark"])  # fmt: skip
        policy = load_policy(run_dir)
        how = {"source": "trained", "run_dir": str(run_dir), "train_seconds": result.wall_time,
               "timesteps": result.timesteps}  # fmt: skip
    s = policy.settings
    if s.params != get_preset(preset):
        raise InvalidParameterError(f"the PPO run {how.get('run_dir')} was trained on other wing parameters "
                                    f"than preset {preset}")  # fmt: skip
    if not s.observe_flow_speed:
        raise InvalidParameterError(f"the PPO run {how.get('run_dir')} does not observe the flow speed; "
                                    "the benchmark needs one trained with a speed range")  # fmt: skip
    return policy, how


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
        policy, how = _ppo_policy(bset, preset, speeds, out, runs, progress, log)
        nominal = make_settings(params=preset, flow_speed=float(design_u), observe_flow_speed=True)
        fixed_design = design_dlqr(nominal.linear_model(design_u))
        grid = _design_grid(bset, speeds, design_u)
        designs = [design_dlqr(nominal.linear_model(float(u))) for u in grid]
        analysis = _closed_loop(nominal, fixed_design, designs, policy, speeds, u_f)
        extras["presets"][preset] = {"flutter_speed": u_f, "speeds": speeds.tolist(), "lqr_design_speed": design_u,
                                     "ppo": how, "closed_loop_flutter_speed": analysis}  # fmt: skip
        scenarios = [Scenario(preset, f, float(u), m, s0, g) for (f, u), m, s0, g in itertools.product(
            zip(bset.speed_factors, speeds, strict=True), bset.max_torques, bset.init_scales, bset.gusts)]
        iterator = _progress(scenarios, f"benchmark {preset}", progress)
        for sc in iterator:
            settings = make_settings(**sc.env_kwargs())
            controllers = {
                "open_loop": OpenLoop(settings.n_act),
                "lqr_fixed": LQRController(fixed_design, settings),
                "lqr_scheduled": ScheduledLQRController(designs, settings),
                "ppo": TorqueLaw(policy, policy.settings.max_torque, settings.max_torque),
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
    _write(out, rows, extras, keep, bset)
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


def _closed_loop(nominal: EnvSettings, fixed: LQRDesign, designs: Sequence[LQRDesign], policy: Any,
                 speeds: np.ndarray, u_f: float) -> dict[str, float | None]:  # fmt: skip
    """Closed-loop critical speeds (sampled loop) of the linear and linearized controllers."""
    from agents.policy_io import gain_function

    u_max = float(max(5.0, 2 * speeds.max()))
    fixed_c = LQRController(fixed, nominal)
    sched = ScheduledLQRController(designs, nominal)
    ppo_gain = gain_function(policy)
    out: dict[str, float | None] = {"open_loop": u_f}
    out["lqr_fixed"] = closed_loop_speeds(fixed_c, u_max=u_max).speeds.critical_speed
    out["lqr_scheduled"] = closed_loop_speeds(sched, u_max=u_max, n_grid=101).speeds.critical_speed
    s = policy.settings
    out["ppo"] = closed_loop_speeds(ppo_gain, s.params, actuated=s.actuated, dt=s.dt, u_max=u_max,
                                    n_grid=61).speeds.critical_speed  # fmt: skip
    return out


def _sweeps(nominal: EnvSettings, fixed: LQRDesign, designs: Sequence[LQRDesign], policy: Any,
            speeds: np.ndarray, u_f: float) -> dict[str, Any]:  # fmt: skip
    """Closed-loop eigenvalues (sampled loop, s = log z / dt) versus u, for the loci plot."""
    from agents.policy_io import gain_function

    u = np.linspace(0.0, 1.25 * speeds.max(), 121)
    sched = ScheduledLQRController(designs, nominal)
    s = policy.settings
    gains = {"open_loop": None, "lqr_fixed": fixed.K, "lqr_scheduled": sched.gain, "ppo": gain_function(policy)}
    out = {}
    for name, gain in gains.items():
        sw = eigen_sweep(s.params, u, gain=gain, actuated=s.actuated, dt=s.dt)
        out[name] = {"u": u.tolist(), "re": sw.eigenvalues.real.tolist()}
    return out


# ----------------------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------------------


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


def _write(out: Path, rows: list[dict[str, Any]], extras: dict[str, Any], keep: dict[str, Any],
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
    from agents.plots import plot_eigenvalue_loci, plot_stabilized_rate, plot_time_histories  # matplotlib

    for preset, (sc, batches) in keep.items():
        plot_time_histories(batches, sc, out / f"time_histories_{preset}.png")
    for preset, info in extras["presets"].items():
        plot_eigenvalue_loci(info["sweeps"], info, out / f"eigenvalue_loci_{preset}.png", preset)
        plot_stabilized_rate([r for r in rows if r["preset"] == preset], out / f"stabilized_rate_{preset}.png",
                             preset, info["flutter_speed"])  # fmt: skip
