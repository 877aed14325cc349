"""Benchmark sets and tracks of ``configs/benchmark.yml``: validated before anything runs.

A *track* is one problem: the env keywords that differ from the default
(``env``; ``eval_env`` adds what only the evaluation sees, e.g. a wider uncertainty) and a
grid of scenarios (flow speed factors of the track's own open-loop flutter speed ``u_f``,
torque limits, initial-state scales). A *set* names the tracks to run, the controllers, the
seeds of the learned ones and their training budgets, and the number of matched episodes.

A track trains (its learned controllers) and designs (its classical ones) on its grid's speed
range and its ``env``'s wing distribution; its *test split* (``test_split``, in the set for
every track or in the track, which overrides the set's; ``test_split: null`` in a track: none)
names scenarios beyond them: ``speed_factors`` outside the grid's range, ``spread_scale`` (the
track's wing spreads, those of ``env``'s ``uncertainty``, times it; ignored by a track that draws
no wing) and ``env`` (keywords of the test split's env only). A test-split scenario is evaluated
like the others, on the test split's env, with the classical designs made at the nearest speed of
the training range (they extrapolate as the learned ones do).
Every value is checked here, with the key named, so that a bad set fails in a second, not
after minutes of training.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.configs import config_path
from agents.learning.config import load_config, read_yaml
from flutter_env.errors import InvalidParameterError
from flutter_env.params import get_preset
from flutter_env.plant.config import EnvConfig

__all__ = ["CLASSICAL", "LEARNED", "BenchmarkSet", "Scenario", "TestSplit", "Track", "load_benchmark"]

#: Controllers designed on the nominal model, and learned ones (trained per track and seed).
CLASSICAL = ("open_loop", "lqr_fixed", "lqr", "lqg", "lqg_transient", "mpc", "hinf")
LEARNED = ("ppo", "sac", "td3", "ppo_lstm", "ars")
LABELS = {  # in tables and figures
    "open_loop": "open loop",
    "lqr_fixed": "LQR (fixed gain)",
    "lqr": "LQR (at each speed)",
    "lqg": "LQG",
    "lqg_transient": "LQG (transient filter)",
    "mpc": "MPC",
    "hinf": "H-infinity",
    "ppo": "PPO",
    "sac": "SAC",
    "td3": "TD3",
    "ppo_lstm": "RecurrentPPO",
    "ars": "ARS",
}
_SET_KEYS = {
    "tracks",
    "controllers",
    "seeds",
    "episodes",
    "seed",
    "grid",
    "learning",
    "preset",
    "lqr_design_factor",
    "mpc_horizon",
    "sweep_share",
    "test_split",
}
_TRACK_KEYS = {"description", "env", "eval_env", "grid", "preset", "lqr_design_factor", "test_split"}
_SPLIT_KEYS = {"speed_factors", "spread_scale", "env"}
_GRID_KEYS = {"speed_factors", "max_torques", "init_scales"}
_LEARN_KEYS = {"timesteps", "config", "scenario", "n_envs", "tracks"}
_FORBIDDEN_ENV = {"flow_speed", "observe_flow_speed", "max_torque", "init_scale", "params", "render_mode"}


def _numbers(
    where: str, value: Any, *, low: float = 0.0, distinct: bool = True, at_least: int = 1
) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) < at_least:
        raise InvalidParameterError(f"{where} must be a list of at least {at_least} number(s), got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= low:
            raise InvalidParameterError(f"{where} entries must be numbers > {low:g}, got {v!r}")
        out.append(float(v))
    if distinct and len(set(out)) != len(out):
        raise InvalidParameterError(f"{where} must not repeat a value, got {value!r}")
    return tuple(sorted(out))


def _mapping(where: str, value: Any, allowed: set[str] | None = None) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InvalidParameterError(f"{where} must be a mapping, got {value!r}")
    if allowed is not None:
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise InvalidParameterError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    return dict(value)


@dataclass(frozen=True)
class Scenario:
    """One cell row of a track: speed factor (of the track's ``u_f``), torque limit, initial scale, and whether it
    belongs to the track's test split."""

    track: str
    factor: float
    flow_speed: float
    max_torque: float
    init_scale: float
    test: bool = False

    @property
    def name(self) -> str:
        return f"u={self.factor:g}u_f tau_max={self.max_torque:g} init={self.init_scale:g}" + (
            " (test split)" if self.test else ""
        )


@dataclass(frozen=True)
class TestSplit:
    """A track's scenarios beyond its training and design conditions (see the module docstring).

    ``speed_factors``: ``()`` for the grid's own speeds; ``spread_scale``: the factor on the track's wing
    spreads (1: as trained); ``env``: the test split's own env keywords.
    """

    speed_factors: tuple[float, ...] = ()
    spread_scale: float = 1.0
    env: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        return {"speed_factors": list(self.speed_factors), "spread_scale": self.spread_scale, "env": self.env}


def scaled_spreads(uncertainty: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """The ``uncertainty`` keyword with every spread times ``scale``: a log spread ``s`` becomes ``scale s``, a
    range of factors ``[lo, hi]`` keeps its midpoint and widens its half-width by ``scale``."""
    out: dict[str, Any] = {}
    for name, spec in uncertainty.items():
        if isinstance(spec, (list, tuple)):
            lo, hi = float(spec[0]), float(spec[1])
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale
            out[name] = [mid - half, mid + half]
        else:
            out[name] = float(spec) * scale
    return out


@dataclass(frozen=True)
class Track:
    """One problem of the benchmark (see the module docstring)."""

    name: str
    description: str
    preset: str
    env: dict[str, Any]
    eval_env: dict[str, Any]
    speed_factors: tuple[float, ...]
    max_torques: tuple[float, ...]
    init_scales: tuple[float, ...]
    flutter_speed: float  # of the track's nominal wing (its own lift law)
    lqr_design_factor: float | None = None  # the track's own design speed of lqr_fixed (else the set's)
    test_split: TestSplit | None = None

    @property
    def speeds(self) -> tuple[float, ...]:
        return tuple(f * self.flutter_speed for f in self.speed_factors)

    def scenarios(self) -> list[Scenario]:
        return [
            Scenario(self.name, f, f * self.flutter_speed, m, s)
            for f, m, s in itertools.product(self.speed_factors, self.max_torques, self.init_scales)
        ]

    def test_scenarios(self) -> list[Scenario]:
        """The scenarios of the test split (none without one)."""
        if self.test_split is None:
            return []
        factors = self.test_split.speed_factors or self.speed_factors
        return [
            Scenario(self.name, f, f * self.flutter_speed, m, s, test=True)
            for f, m, s in itertools.product(factors, self.max_torques, self.init_scales)
        ]

    def all_scenarios(self) -> list[Scenario]:
        """The training split's scenarios, then the test split's."""
        return self.scenarios() + self.test_scenarios()

    def design_speed(self, sc: Scenario) -> float:
        """The speed a classical design of ``sc`` is made at: the scenario's own, or for a test-split scenario the
        nearest speed of the training range."""
        if not sc.test:
            return sc.flow_speed
        return min(max(sc.factor, min(self.speed_factors)), max(self.speed_factors)) * self.flutter_speed

    def test_env(self) -> dict[str, Any]:
        """What the test split's env changes over the evaluation's (its spreads, its own keywords)."""
        split = self.test_split
        if split is None:
            return {}
        out: dict[str, Any] = {}
        spreads = self.env.get("uncertainty")
        if split.spread_scale != 1.0 and spreads:
            out["uncertainty"] = scaled_spreads(spreads, split.spread_scale)
        return {**out, **split.env}

    def env_kwargs(self, sc: Scenario, evaluation: bool = True) -> dict[str, Any]:
        """The keywords of the env of scenario ``sc`` (``evaluation``: with ``eval_env`` on top, and a test-split
        scenario's :meth:`test_env` on top of that)."""
        extra = {**self.eval_env, **(self.test_env() if sc.test else {})} if evaluation else {}
        return {
            **self.env,
            **extra,
            "params": self.preset,
            "flow_speed": sc.flow_speed,
            "observe_flow_speed": True,
            "max_torque": sc.max_torque,
            "init_scale": sc.init_scale,
        }

    def training_kwargs(self) -> dict[str, Any]:
        """The training env: the track's plant over its speed range (observed), nominal torque limit and scales."""
        speeds = self.speeds
        lo_s, hi_s = min(self.init_scales), max(self.init_scales)
        return {
            **self.env,
            "params": self.preset,
            "flow_speed": [min(speeds), max(speeds)],
            "observe_flow_speed": True,
            "max_torque": max(self.max_torques),
            "init_scale": lo_s if lo_s == hi_s else [lo_s, hi_s],
        }

    @property
    def observes_state(self) -> bool:
        return EnvConfig(**self.env_kwargs(self.scenarios()[0])).observation == "state"


@dataclass(frozen=True)
class BenchmarkSet:
    """One set of ``configs/benchmark.yml`` (validated)."""

    name: str
    tracks: tuple[Track, ...]
    controllers: tuple[str, ...]
    seeds: tuple[int, ...]
    episodes: int
    seed: int
    learning: dict[str, dict[str, Any]]
    lqr_design_factor: float
    mpc_horizon: int
    sweep_share: float
    source: str = field(default="", compare=False)

    def learning_spec(self, algo: str, track: str) -> dict[str, Any]:
        """The training budget of ``algo`` on ``track``: the set's ``learning.<algo>`` with its
        ``tracks.<track>`` entry on top (a track's own scenario, config or timesteps)."""
        spec = dict(self.learning.get(algo, {}))
        override = spec.pop("tracks", None) or {}
        return {**spec, **override.get(track, {})}

    @property
    def learned(self) -> tuple[str, ...]:
        return tuple(c for c in self.controllers if c in LEARNED)

    @property
    def classical(self) -> tuple[str, ...]:
        return tuple(c for c in self.controllers if c in CLASSICAL)

    def design_factor(self, track: Track) -> float:
        """The speed (in units of the track's u_f) at which ``lqr_fixed`` and the loci's designs are made."""
        return track.lqr_design_factor if track.lqr_design_factor is not None else self.lqr_design_factor

    def describe(self) -> dict[str, Any]:
        """Everything the cells' results depend on (a resumed run must match it), and the source file."""
        tracks = {
            t.name: {
                "preset": t.preset,
                "env": t.env,
                "eval_env": t.eval_env,
                "speed_factors": list(t.speed_factors),
                "max_torques": list(t.max_torques),
                "init_scales": list(t.init_scales),
                "design_factor": self.design_factor(t),
                "test_split": None if t.test_split is None else t.test_split.describe(),
            }
            for t in self.tracks
        }
        return {
            "name": self.name,
            "tracks": [t.name for t in self.tracks],
            "controllers": list(self.controllers),
            "seeds": list(self.seeds),
            "episodes": self.episodes,
            "seed": self.seed,
            "learning": self.learning,
            "mpc_horizon": self.mpc_horizon,
            "sweep_share": self.sweep_share,
            "track_specs": tracks,
            "source": self.source,
        }


def _test_split(where: str, value: Any, factors: tuple[float, ...], env: dict[str, Any]) -> TestSplit | None:
    """The validated test split of a track whose grid has ``factors`` and whose env is ``env``."""
    if value is None:
        return None
    spec = _mapping(where, value, _SPLIT_KEYS)
    speeds: tuple[float, ...] = ()
    if spec.get("speed_factors") is not None:
        speeds = _numbers(f"{where}.speed_factors", spec["speed_factors"])
        lo, hi = min(factors), max(factors)
        inside = [f for f in speeds if lo <= f <= hi]
        if inside:
            raise InvalidParameterError(
                f"{where}.speed_factors: {inside} lie within the training range {lo:g}-{hi:g} u_f of the grid; a "
                "test split's speeds must lie beyond it"
            )
    scale = spec.get("spread_scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 1.0 <= scale <= 10.0:
        raise InvalidParameterError(f"{where}.spread_scale must be a number in [1, 10], got {scale!r}")
    extra = _mapping(f"{where}.env", spec.get("env"))
    for key in sorted(set(extra) & _FORBIDDEN_ENV):
        raise InvalidParameterError(f"{where}.env: key {key!r} is set by the scenario grid, not the test split")
    split = TestSplit(speeds, float(scale), extra)
    if not speeds and not extra and not (scale != 1.0 and env.get("uncertainty")):
        raise InvalidParameterError(
            f"{where}: the test split equals the training split (no speed_factors, no env, and no wing spreads for "
            "spread_scale to widen): give speed_factors beyond the grid or env keywords, or test_split: null"
        )
    return split


def _track(name: str, spec: Any, grid: dict[str, Any], preset: str, split: Any = None) -> Track:
    from flutter_env.analysis import flutter_speed

    where = f"tracks.{name}"
    spec = _mapping(where, spec, _TRACK_KEYS)
    env = _mapping(f"{where}.env", spec.get("env"))
    eval_env = _mapping(f"{where}.eval_env", spec.get("eval_env"))
    for key in sorted((set(env) | set(eval_env)) & _FORBIDDEN_ENV):
        raise InvalidParameterError(f"{where}: env key {key!r} is set by the scenario grid, not the track")
    preset = str(spec.get("preset", preset))
    get_preset(preset)
    g = {**grid, **_mapping(f"{where}.grid", spec.get("grid"), _GRID_KEYS)}
    for key in _GRID_KEYS:
        if key not in g:
            raise InvalidParameterError(f"{where}: the grid needs {key!r} (in the set's or the track's grid)")
    factors = _numbers(f"{where}.grid.speed_factors", g["speed_factors"], at_least=1)
    torques = _numbers(f"{where}.grid.max_torques", g["max_torques"])
    scales = _numbers(f"{where}.grid.init_scales", g["init_scales"])
    try:  # the track's env must be valid with every scenario's keywords: check one now, with the key named
        # the track's own wing: its lift law and, for aero='unsteady', its lag constants
        wing = EnvConfig(params=preset, **{k: env[k] for k in ("aero", "unsteady") if k in env}).params
        u_f = flutter_speed(wing, u_max=10.0)
        if u_f is None:
            raise InvalidParameterError(f"{where}: the {preset} wing has no flutter speed below u = 10")
        for kw in (env, {**env, **eval_env}):
            EnvConfig(**{**kw, "params": preset, "flow_speed": max(factors) * u_f, "observe_flow_speed": True})
    except (ValueError, TypeError) as exc:
        raise InvalidParameterError(f"{where}: {exc}") from None
    design = spec.get("lqr_design_factor")
    if design is not None:
        design = _numbers(f"{where}.lqr_design_factor", [design])[0]
    split_where = f"{where}.test_split" if "test_split" in spec else f"the set's test_split (track {name})"
    test_split = _test_split(split_where, spec["test_split"] if "test_split" in spec else split, factors, env)
    track = Track(
        name,
        str(spec.get("description", "")),
        preset,
        env,
        eval_env,
        factors,
        torques,
        scales,
        float(u_f),
        design,
        test_split,
    )
    for sc in track.test_scenarios()[:1]:  # the test split's env must be valid too, with the key named
        try:
            EnvConfig(**{**track.env_kwargs(sc), "flow_speed": max(s.flow_speed for s in track.test_scenarios())})
        except (ValueError, TypeError) as exc:
            raise InvalidParameterError(f"{split_where}: {exc}") from None
    return track


def _learning(
    where: str, value: Any, algo: str, path: Path, trust_config: bool, complete: bool = True
) -> dict[str, Any]:
    """One ``learning`` entry checked (its config's path resolved; ``complete``: its config loaded too)."""
    spec = _mapping(where, value, _LEARN_KEYS)
    t = spec.get("timesteps")
    if t is not None and (isinstance(t, bool) or not isinstance(t, int) or t < 1):
        raise InvalidParameterError(f"{where}.timesteps must be an integer >= 1, got {t!r}")
    if spec.get("config") is not None:  # a relative path is the YAML file's neighbour, not the cwd's
        given = Path(str(spec["config"])).expanduser()
        spec["config"] = str(given if given.is_absolute() else (Path(path).parent / given).resolve())
    if complete:
        try:  # the hyperparameters must exist and be valid now, not after the other trainings
            load_config(spec.get("config"), scenario=spec.get("scenario"), algo=algo, trust_config=trust_config)
        except (ValueError, TypeError) as exc:
            raise InvalidParameterError(f"{where}: {exc}") from None
    return spec


def load_benchmark(
    path: str | Path | None, name: str = "quick", *, trust_config: bool = False, **overrides: Any
) -> BenchmarkSet:
    """Read set ``name`` of ``path`` (``None``: the shipped ``configs/benchmark.yml``), validated.

    ``trust_config``: the training configs may name classes outside the allow-list of
    :mod:`agents.learning.names` (recorded as ``learning.<algo>.trust_config`` for the trainings)."""
    import warnings

    path = config_path(path, "benchmark.yml")
    data = read_yaml(path)
    if not isinstance(data, Mapping) or "sets" not in data or "tracks" not in data:
        raise InvalidParameterError(f"{path}: the top level must have 'tracks' and 'sets'")
    sets, tracks = _mapping(f"{path}: sets", data["sets"]), _mapping(f"{path}: tracks", data["tracks"])
    if name not in sets:
        raise InvalidParameterError(f"{path}: no benchmark set {name!r}; sets: {sorted(sets)}")
    entry = _mapping(f"sets.{name}", sets[name], _SET_KEYS)
    entry.update({k: v for k, v in overrides.items() if v is not None})
    where = f"{path}: sets.{name}"
    names = entry.get("tracks")
    if not isinstance(names, list) or not names:
        raise InvalidParameterError(f"{where}.tracks must be a non-empty list of track names")
    unknown = sorted(set(names) - set(tracks))
    if unknown:
        raise InvalidParameterError(f"{where}.tracks: unknown track(s) {unknown}; tracks: {sorted(tracks)}")
    controllers = entry.get("controllers", list(CLASSICAL))
    if not isinstance(controllers, list) or not controllers:
        raise InvalidParameterError(f"{where}.controllers must be a non-empty list")
    bad = sorted(set(controllers) - set(CLASSICAL) - set(LEARNED))
    if bad:
        raise InvalidParameterError(f"{where}.controllers: unknown {bad}; known: {list(CLASSICAL + LEARNED)}")
    seeds = entry.get("seeds", [0])
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise InvalidParameterError(f"{where}.seeds must be a list of distinct integers >= 0, got {seeds!r}")
    episodes = entry.get("episodes", 50)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InvalidParameterError(f"{where}.episodes must be an integer >= 1, got {episodes!r}")
    learning = _mapping(f"{where}.learning", entry.get("learning"))
    for algo in [c for c in controllers if c in LEARNED]:
        spec = _learning(f"{where}.learning.{algo}", learning.get(algo), algo, path, trust_config)
        tracks_spec = _mapping(f"{where}.learning.{algo}.tracks", spec.pop("tracks", None))
        unknown = sorted(set(tracks_spec) - set(names))
        if unknown:
            raise InvalidParameterError(
                f"{where}.learning.{algo}.tracks: {unknown} not among the set's tracks {sorted(names)}"
            )
        per_track = {}
        for t, override in tracks_spec.items():
            given = _mapping(f"{where}.learning.{algo}.tracks.{t}", override, _LEARN_KEYS - {"tracks"})
            _learning(f"{where}.learning.{algo}.tracks.{t}", {**spec, **given}, algo, path, trust_config)
            per_track[t] = _learning(f"{where}.learning.{algo}.tracks.{t}", given, algo, path, trust_config, False)
        if per_track:
            spec["tracks"] = per_track
        learning[algo] = {**spec, "trust_config": True} if trust_config else spec
    grid = _mapping(f"{where}.grid", entry.get("grid"), _GRID_KEYS)
    preset = str(entry.get("preset", "fig2"))
    get_preset(preset)
    design = entry.get("lqr_design_factor", 2.0)
    horizon = entry.get("mpc_horizon", 20)
    share = entry.get("sweep_share", 0.95)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= 200:
        raise InvalidParameterError(f"{where}.mpc_horizon must be an integer 1..200, got {horizon!r}")
    if not isinstance(share, (int, float)) or not 0 < share <= 1:
        raise InvalidParameterError(f"{where}.sweep_share must be in (0, 1], got {share!r}")
    with warnings.catch_warnings():  # speeds above divergence are a track's business; the env warns when it runs
        warnings.simplefilter("ignore", UserWarning)
        built = tuple(_track(t, tracks[t], grid, preset, entry.get("test_split")) for t in names)
    return BenchmarkSet(
        name,
        built,
        tuple(controllers),
        tuple(seeds),
        episodes,
        int(entry.get("seed", 2_000_000)),
        learning,
        _numbers(f"{where}.lqr_design_factor", [design])[0],
        horizon,
        float(share),
        str(path),
    )
