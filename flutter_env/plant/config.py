"""Every keyword of ``TwoPlateWing-v0``, declared once: its default, allowed values and meaning.

:class:`EnvConfig` is the single source of the environment's settings. Each field is
declared with :func:`setting` (default, meaning, allowed range, check); construction
validates and normalizes every value in declaration order (a later check may use an
earlier, already normalized field) and names the keyword in every error, like
:class:`~flutter_env.params.WingParams`. The single and the vector environment, the
command line's ``--env-kwargs`` and the ``Arguments`` table of the environment's
docstring (:func:`arguments_table`) all come from it.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.model import DOF_NAMES, N_STATE, check_actuated, n_state, state_names
from flutter_env.params import AERO_LAWS, UnsteadyLift, WingParams, get_preset
from flutter_env.plant.actuators import Actuator, parse_actuator
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust, parse_gust
from flutter_env.plant.sensors import Sensor, parse_sensors
from flutter_env.uncertainty import Fault, Spread, check_valid_share, parse_bias, parse_faults, parse_uncertainty
from flutter_env.validate import boolean, choice, integer, numbers_only, real, real_or_range

__all__ = [
    "MAX_FLOW_SPEED",
    "OBSERVATIONS",
    "OBS_BOUND",
    "RENDER_MODES",
    "EnvConfig",
    "arguments_table",
    "setting",
]

#: Bound of every state in the observation box (angles in rad, rates per unit time). Reached only
#: after the structure has failed (angles beyond ``angle_limit``); observations are clipped to it,
#: the exact state is in ``info["state"]``. Sensor channels have the same bound.
OBS_BOUND = 100.0
#: Largest flow speed (nondimensional): ~35 times the divergence speed of the presets; far
#: beyond it the exact zero-order hold of a step overflows.
MAX_FLOW_SPEED = 100.0
#: Largest torque per unit action (nondimensional, as the spring stiffnesses of order 0.05-1):
#: beyond it the reward's squares leave the range where they are meaningful.
MAX_TORQUE = 1e3
OBSERVATIONS = ("state", "angles", "sensors")
DYNAMICS = ("linear", "nonlinear")
RENDER_MODES = ("human", "rgb_array")


def setting(default: Any, meaning: str, allowed: str, check: Callable[[EnvConfig, Any], Any]) -> Any:
    """Declare one keyword: its default, what it means, what is allowed, and the check that normalizes it."""
    return field(default=default, metadata={"meaning": meaning, "allowed": allowed, "check": check})


# --- the checks, in declaration order ----------------------------------------------------------
def _params(cfg: EnvConfig, value: Any) -> WingParams:
    return get_preset(value)


def _aero(cfg: EnvConfig, value: Any) -> str:
    if value is None:
        return cfg.params.aero
    law = choice("aero", value, AERO_LAWS)
    if law != cfg.params.aero:
        object.__setattr__(cfg, "params", cfg.params.replace(aero=law))
    return law


def _unsteady(cfg: EnvConfig, value: Any) -> UnsteadyLift | None:
    """The lag constants of ``aero="unsteady"`` (``None``: the wing's own); ``None`` for the other laws."""
    if cfg.aero != "unsteady":
        if value is not None:
            raise InvalidParameterError(f"unsteady acts only with aero='unsteady', got aero={cfg.aero!r}")
        return None
    if value is None:
        return cfg.params.unsteady
    if isinstance(value, Mapping):
        value = UnsteadyLift(**value)  # (names the field of a bad value: unsteady.b1 ...)
    elif not isinstance(value, UnsteadyLift):
        raise ParameterTypeError(f"unsteady must be None, an UnsteadyLift or a mapping of its fields, got {value!r}")
    if value != cfg.params.unsteady:
        object.__setattr__(cfg, "params", dataclasses.replace(cfg.params, unsteady=value))
    return value


def _flow_speed(cfg: EnvConfig, value: Any) -> tuple[float, float]:
    lo, hi = real_or_range("flow_speed", value, low=0.0, high=MAX_FLOW_SPEED)
    from flutter_env.analysis import divergence_speed  # deferred: analysis imports the model only

    u_div = divergence_speed(cfg.params)
    if u_div is not None and hi > u_div:
        warnings.warn(
            f"flow_speed {hi:g} is above the divergence speed u_div = {u_div:.4g} of this wing: the "
            "open loop diverges statically there",
            stacklevel=4,
        )
    return lo, hi


def _observe_flow_speed(cfg: EnvConfig, value: Any) -> bool:
    if value is None:
        return cfg.flow_speed[1] > cfg.flow_speed[0]
    return boolean("observe_flow_speed", value)


def _bias(cfg: EnvConfig, value: Any) -> Spread | None:
    bias = parse_bias(0.0 if value is None else value)
    if bias is not None and not cfg.observe_flow_speed:
        raise InvalidParameterError("flow_speed_bias needs observe_flow_speed=True (it biases the observed speed)")
    return bias


def _dt(cfg: EnvConfig, value: Any) -> float:
    return real("dt", value, low=1e-4, high=10.0, what="step length, nondimensional time")


def _episode_length(cfg: EnvConfig, value: Any) -> float | None:
    if value is None:
        return None
    length = real("episode_length", value, low=0.0, low_open=True)
    if length < cfg.dt:
        raise InvalidParameterError(f"episode_length must be >= dt = {cfg.dt:g}, got {length:g}")
    return length


def _actuated(cfg: EnvConfig, value: Any) -> tuple[str, ...]:
    if not isinstance(value, (str, list, tuple)) or not all(
        isinstance(v, str) for v in ([value] if isinstance(value, str) else value)
    ):
        raise ParameterTypeError(f"actuated must be a name or a list of names among {list(DOF_NAMES)}, got {value!r}")
    names = check_actuated(value)
    if not names:
        raise InvalidParameterError(f"actuated must name at least one of {DOF_NAMES}")
    return names


def _max_torque(cfg: EnvConfig, value: Any) -> FloatArray:
    n = len(cfg.actuated)
    numbers_only("max_torque", value, f"a number in (0, {MAX_TORQUE:g}] or one per actuator ({n})")
    try:
        mt = np.array(value, dtype=float)
    except (TypeError, ValueError):
        mt = np.array(np.nan)
    if mt.ndim == 0:
        mt = np.full(n, float(mt))
    if mt.shape != (n,) or not np.all(np.isfinite(mt)) or np.any(mt <= 0) or np.any(mt > MAX_TORQUE):
        raise InvalidParameterError(
            f"max_torque must be a number in (0, {MAX_TORQUE:g}] or one per actuator ({n}), got {value!r}"
        )
    mt.setflags(write=False)
    return mt


def _weights(name: str, value: ArrayLike, n: int, *, definite: bool) -> FloatArray:
    """A symmetric positive (semi)definite ``n x n`` matrix (a 1-D array is its diagonal)."""
    numbers_only(name, value, f"a numeric ({n}, {n}) matrix or its diagonal")
    try:
        W = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterTypeError(f"{name} must be a numeric ({n}, {n}) matrix or its diagonal, got {value!r}") from None
    if W.ndim == 1 and W.shape == (n,):
        W = np.diag(W)
    if W.shape != (n, n):
        raise InvalidParameterError(f"{name} must be ({n}, {n}) or a diagonal of length {n}, got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InvalidParameterError(f"{name} must be finite")
    scale = max(1.0, float(np.abs(W).max()))
    if np.abs(W - W.T).max() > 1e-12 * scale:
        raise InvalidParameterError(f"{name} must be symmetric")
    W = 0.5 * (W + W.T)
    low = float(np.linalg.eigvalsh(W).min())
    if (definite and low <= 0) or (not definite and low < -1e-12 * scale):
        kind = "positive definite" if definite else "positive semidefinite"
        raise InvalidParameterError(f"{name} must be {kind}, its smallest eigenvalue is {low:g}")
    W.setflags(write=False)
    return W


def _Q(cfg: EnvConfig, value: Any) -> FloatArray:
    return _weights("Q", np.eye(N_STATE) if value is None else value, N_STATE, definite=False)


def _R(cfg: EnvConfig, value: Any) -> FloatArray:
    n = len(cfg.actuated)
    return _weights("R", 0.1 * np.eye(n) if value is None else value, n, definite=True)


def _init_scale(cfg: EnvConfig, value: Any) -> tuple[float, float]:
    lo, hi = real_or_range("init_scale", value, low=0.0, high=1.0, what="rad")
    if hi > lo and lo <= 0:
        raise InvalidParameterError(f"init_scale low must be > 0 for a log-uniform range, got {value!r}")
    return lo, hi


def _angle_limit(cfg: EnvConfig, value: Any) -> float:
    return real("angle_limit", value, low=0.0, high=OBS_BOUND, low_open=True, what="rad")


def _observation(cfg: EnvConfig, value: Any) -> str:
    return choice("observation", value, OBSERVATIONS)


def _sensors(cfg: EnvConfig, value: Any) -> tuple[Sensor, ...]:
    if cfg.observation != "sensors":
        if value is not None:
            raise InvalidParameterError(
                f"sensors are read only with observation='sensors', got observation={cfg.observation!r}"
            )
        return ()
    return parse_sensors(value, cfg.params)


def _observe_actuator(cfg: EnvConfig, value: Any) -> bool:
    return boolean("observe_actuator", value)


def _actuator(cfg: EnvConfig, value: Any) -> Actuator | None:
    return parse_actuator(value, len(cfg.actuated))


def _obs_noise(cfg: EnvConfig, value: Any) -> FloatArray:
    p = cfg.n_channels
    numbers_only("obs_noise", value, f"a finite number >= 0 or one per observed channel ({p})")
    try:
        noise = np.array(value, dtype=float)
    except (TypeError, ValueError):
        noise = np.array(np.nan)
    if noise.ndim == 0:
        noise = np.full(p, float(noise))
    if noise.shape != (p,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
        raise InvalidParameterError(
            f"obs_noise must be a finite number >= 0 or one per observed channel ({p}: "
            f"{', '.join(cfg.channel_names)}), got {value!r}"
        )
    noise.setflags(write=False)
    return noise


def _gust(cfg: EnvConfig, value: Any) -> OneMinusCosineGust | DrydenGust | None:
    return parse_gust(value)


def _uncertainty(cfg: EnvConfig, value: Any) -> tuple[tuple[str, Spread], ...]:
    spreads = parse_uncertainty(value)
    check_valid_share(cfg.params, spreads)  # so that a reset's redraws never run out
    return spreads


def _faults(cfg: EnvConfig, value: Any) -> tuple[Fault, ...]:
    return parse_faults(value, cfg.actuated)


def _dynamics(cfg: EnvConfig, value: Any) -> str:
    law = choice("dynamics", value, DYNAMICS)
    if law == "nonlinear":
        if cfg.lag:
            raise InvalidParameterError(
                "dynamics='nonlinear' holds the torque over a step: an actuator bandwidth "
                "(lag) is not supported with it; use delay and rate_limit"
            )
        if cfg.accelerometers:
            raise InvalidParameterError(
                "dynamics='nonlinear' observes angles and rates: accelerometer sensors are not supported with it"
            )
    return law


def _nonlinear_only(name: str, default: Any) -> Callable[[EnvConfig, Any], Any]:
    def check(cfg: EnvConfig, value: Any) -> Any:
        if value != default and cfg.dynamics != "nonlinear":
            raise InvalidParameterError(f"{name} acts only with dynamics='nonlinear', got dynamics={cfg.dynamics!r}")
        if name == "stall_angle":
            return real("stall_angle", value, low=0.0, low_open=True, high=1.5, what="alpha_s, rad")
        if name == "lift":
            return choice("lift", value, ("linear", "stall"))
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise ParameterTypeError(f"{name} must be None or a mapping {{spring: value}}, got {value!r}")
        return dict(value)

    return check


def _substeps(cfg: EnvConfig, value: Any) -> int | None:
    """An explicit count (1 to 100), or ``None``: the fewest exponential RK4 substeps whose measured error
    meets :data:`flutter_env.nonlinear.ERROR_RATE` (:func:`flutter_env.nonlinear.exponential_substeps` at
    the lowest, middle and highest flow speed, for the nominal wing and, with ``uncertainty``, the
    drawn wing of the fastest mode in a fixed sample)."""
    if cfg.dynamics != "nonlinear":
        # (1 passes: the former default, written into saved configurations)
        if value is not None and integer("substeps", value, low=1) != 1:
            raise InvalidParameterError(f"substeps acts only with dynamics='nonlinear', got dynamics={cfg.dynamics!r}")
        return None
    from flutter_env import nonlinear  # deferred: numba, for the nonlinear dynamics only

    if value is not None:
        return integer("substeps", value, low=1, high=nonlinear.MAX_SUBSTEPS, what="Runge-Kutta steps per env step")
    lo, hi = cfg.flow_speed
    speeds = np.unique([lo, 0.5 * (lo + hi), hi])
    wings: list[WingParams] = [cfg.params]
    if cfg.uncertainty:
        from flutter_env.uncertainty import CANDIDATES, draw_params

        rng = np.random.default_rng(0)  # a fixed sample: the same substeps for the same keywords
        drawn = draw_params(cfg.params, cfg.uncertainty, rng.random((256, CANDIDATES * len(cfg.uncertainty))))
        rates = [nonlinear.fastest_rate(w, speeds, cubic_stiffness=cfg.cubic_stiffness) for w in drawn]
        wings.append(drawn[int(np.argmax(rates))])
    models = [
        nonlinear.NonlinearModel(
            w, cubic_stiffness=cfg.cubic_stiffness, freeplay=cfg.freeplay, lift=cfg.lift, stall_angle=cfg.stall_angle
        )
        for w in wings
    ]
    n = nonlinear.exponential_substeps(models, speeds, cfg.dt)
    if n > nonlinear.MAX_SUBSTEPS:
        warnings.warn(
            f"substeps: the nonlinear step at these flow speeds needs more than {nonlinear.MAX_SUBSTEPS} substeps "
            f"per env step of dt = {cfg.dt:g} for the default accuracy; using {nonlinear.MAX_SUBSTEPS} (pass a "
            "smaller dt)",
            stacklevel=4,
        )
        n = nonlinear.MAX_SUBSTEPS
    object.__setattr__(cfg, "_substeps_chosen", True)  # to_kwargs gives None: chosen again on a rebuild
    return n


def _nonlinear_model(cfg: EnvConfig, value: Any) -> None:
    """Validates the nonlinear options together (the model checks each spring's name and value)."""
    if cfg.dynamics == "nonlinear":
        from flutter_env.nonlinear import NonlinearModel

        NonlinearModel(
            cfg.params,
            cubic_stiffness=cfg.cubic_stiffness,
            freeplay=cfg.freeplay,
            lift=cfg.lift,
            stall_angle=cfg.stall_angle,
        )
    return None


def _render_mode(cfg: EnvConfig, value: Any) -> str | None:
    if value is not None and value not in RENDER_MODES:
        raise InvalidParameterError(f"render_mode must be None or one of {RENDER_MODES}, got {value!r}")
    return value


@dataclass(frozen=True, eq=False)
class EnvConfig:
    """The validated keywords of ``TwoPlateWing-v0`` (both environments).

    ``EnvConfig(**kwargs)`` checks and normalizes every keyword (a ``ValueError`` naming a
    bad value; an unknown keyword is a ``TypeError``). Fields hold the normalized values
    (e.g. ``max_torque`` one per actuator, ``flow_speed`` a ``(low, high)`` pair);
    :meth:`to_kwargs` gives keywords that rebuild the same configuration.
    """

    params: WingParams = setting(
        "fig2", "wing: a preset (`fig2`, `fig3`) or a `WingParams`", "`fig2`, `fig3`, `WingParams`", _params
    )
    aero: str | None = setting(
        None,
        "lift law (None: the wing's own, `paper` for the presets)",
        "None, `paper`, `quasi-steady`, `unsteady`",
        _aero,
    )
    unsteady: UnsteadyLift | None = setting(
        None,
        "lag constants of `aero='unsteady'` (None: the wing's own, Jones')",
        "None, `UnsteadyLift` or mapping of its fields",
        _unsteady,
    )
    flow_speed: tuple[float, float] = setting(
        0.3,
        "flow speed `u`, or a `(low, high)` range drawn per episode",
        f"0 to {MAX_FLOW_SPEED:g} (warning above u_div)",
        _flow_speed,
    )
    observe_flow_speed: bool = setting(
        None, "append the (observed) `u` to the observation", "None (when drawn), bool", _observe_flow_speed
    )
    flow_speed_bias: Spread | None = setting(
        0.0,
        "air-data error: observed `u (1 + e)`, `e` per episode (spread `s` or `[lo, hi]`)",
        "0 <= s < 1/3, -1 < lo <= hi",
        _bias,
    )
    dt: float = setting(0.1, "step length (torques and gust held over it)", "1e-4 to 10", _dt)
    episode_length: float | None = setting(
        None, "episode time; must agree with the `TimeLimit` (None: `max_episode_steps * dt`)", ">= dt", _episode_length
    )
    actuated: tuple[str, ...] = setting(
        DOF_NAMES, "coordinates with an actuator torque", "non-empty subset of phi1, phi2, theta1, theta2", _actuated
    )
    max_torque: FloatArray = setting(0.2, "torque per unit action", "(0, 1e3], scalar or one per actuator", _max_torque)
    Q: FloatArray = setting(
        None, "weight of the 8 structural states in the reward (None: `I_8`)", "symmetric PSD (8, 8) or diagonal", _Q
    )
    R: FloatArray = setting(None, "torque weight of the reward (None: `0.1 I`)", "symmetric PD (n, n) or diagonal", _R)
    init_scale: tuple[float, float] = setting(
        0.05, "std of the initial angles, or a log-uniform `(low, high)`", "0 to 1 rad", _init_scale
    )
    angle_limit: float = setting(1.0, "failure angle: termination beyond it", "0 < limit <= 100 rad", _angle_limit)
    observation: str = setting(
        "state",
        "what is observed: the states (8, 12 with lag states), the 4 angles, or `sensors`",
        "`state`, `angles`, `sensors`",
        _observation,
    )
    sensors: tuple[Sensor, ...] = setting(
        None,
        "sensor list for `observation='sensors'` (None: 4 accelerometers at the plates' outer corners)",
        "accel / angle / rate mappings",
        _sensors,
    )
    observe_actuator: bool = setting(False, "append the applied torques to the observation", "bool", _observe_actuator)
    actuator: Actuator | None = setting(
        None,
        "actuator dynamics `{bandwidth, rate_limit, delay}`",
        "None or mapping (bandwidth > 0, rate_limit > 0, delay 0..50)",
        _actuator,
    )
    obs_noise: FloatArray = setting(
        0.0, "measurement noise std per observed channel", ">= 0, scalar or one per channel", _obs_noise
    )
    gust: OneMinusCosineGust | DrydenGust | None = setting(
        None,
        "1-cosine gust or Dryden turbulence (`flutter_env.plant.gusts`)",
        "None, gust object, mapping with `type`",
        _gust,
    )
    uncertainty: tuple[tuple[str, Spread], ...] = setting(
        None, "per-episode wing draws `{field: s or [lo, hi]}`", "numeric `WingParams` fields", _uncertainty
    )
    faults: tuple[Fault, ...] = setting(
        None, "an actuator fault `{actuator, kind, effectiveness, at}`", "kind `stuck` or `loss`", _faults
    )
    dynamics: str = setting(
        "linear",
        "equations of motion: linear (eq. 16, exact ZOH) or unlinearized (RK4)",
        "`linear`, `nonlinear`",
        _dynamics,
    )
    cubic_stiffness: dict[str, float] | None = setting(
        None,
        "nonlinear springs `{spring: kappa}`: k (e + kappa e^3)",
        "springs k1, k2, g1, g2; kappa finite",
        _nonlinear_only("cubic_stiffness", None),
    )
    freeplay: dict[str, float] | None = setting(
        None, "dead bands `{spring: delta}` (rad)", "delta >= 0", _nonlinear_only("freeplay", None)
    )
    lift: str = setting(
        "linear", "lift curve: linear, or `stall` (bounded)", "`linear`, `stall`", _nonlinear_only("lift", "linear")
    )
    stall_angle: float = setting(
        0.2,
        "alpha_s of the stall curve alpha_s tanh(alpha / alpha_s)",
        "0 < alpha_s <= 1.5",
        _nonlinear_only("stall_angle", 0.2),
    )
    substeps: int | None = setting(
        None,
        "exponential RK4 steps per env step (nonlinear; None: the fewest for an error of 1e-4 per 20 time units)",
        "None, 1 to 100",
        _substeps,
    )
    render_mode: str | None = setting(None, "rendering", "None, `rgb_array`, `human`", _render_mode)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, f.metadata["check"](self, getattr(self, f.name)))
        _nonlinear_model(self, None)

    # --- derived quantities ---------------------------------------------------------------------
    @property
    def n_act(self) -> int:
        return len(self.actuated)

    @cached_property
    def n_x(self) -> int:
        """Size of a wing's state ``x``: 8 (``[q, q']``), or 12 with the lag states of ``aero="unsteady"``."""
        return n_state(self.params)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of a wing's state ``x`` (:func:`flutter_env.model.state_names`)."""
        return state_names(self.params)

    @property
    def sampled(self) -> bool:
        """Whether the flow speed is drawn per episode."""
        lo, hi = self.flow_speed
        return hi > lo

    @property
    def flow_speed_range(self) -> tuple[float, float]:
        return self.flow_speed

    @property
    def init_scale_range(self) -> tuple[float, float]:
        return self.init_scale

    @property
    def init_scale_rms(self) -> float:
        """RMS standard deviation of the initial angles: ``sqrt(E[s^2])`` for a log-uniform ``s``.

        ``E[x0' P x0] = init_scale_rms^2 trace(P[:4, :4])`` holds for either kind.
        """
        lo, hi = self.init_scale
        if hi == lo:
            return lo
        return math.sqrt((hi * hi - lo * lo) / (2.0 * math.log(hi / lo)))

    def max_episode_steps(self, time_limit: int | None = None) -> int:
        """Steps per episode: ``round(episode_length / dt)``, or ``time_limit`` when no length is set."""
        if self.episode_length is None:
            return 1000 if time_limit is None else int(time_limit)
        return max(1, round(self.episode_length / self.dt))

    @cached_property
    def channel_names(self) -> tuple[str, ...]:
        """The observed channels before ``u``: states, angles or sensors, then applied torques."""
        if self.observation == "state":
            names = self.state_names
        elif self.observation == "angles":
            names = DOF_NAMES
        else:
            names = tuple(s.name for s in self.sensors)
        return names + tuple(f"torque_{a}" for a in self.actuated) * int(self.observe_actuator)

    @cached_property
    def n_channels(self) -> int:
        return len(self.channel_names)

    @cached_property
    def obs_dim(self) -> int:
        return self.n_channels + int(self.observe_flow_speed)

    @cached_property
    def noisy(self) -> bool:
        return bool(np.any(self.obs_noise > 0))

    @property
    def lag(self) -> bool:
        return self.actuator is not None and self.actuator.lag

    @property
    def delay(self) -> int:
        return 0 if self.actuator is None else self.actuator.delay

    @property
    def rate_limit(self) -> FloatArray | None:
        return None if self.actuator is None else self.actuator.rate_limit

    @property
    def accelerometers(self) -> bool:
        return any(s.type == "accel" for s in self.sensors)

    def observed_speed_bounds(self) -> tuple[float, float]:
        """The range the observed flow speed can take (the bias included)."""
        lo, hi = self.flow_speed
        b = self.flow_speed_bias
        if b is not None:
            e_lo, e_hi = (-3 * b.scale, 3 * b.scale) if b.kind == "lognormal" else (b.low, b.high)
            lo, hi = lo * (1.0 + e_lo), hi * (1.0 + e_hi)
        return lo, hi

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Channels within ``+-OBS_BOUND`` (accelerometers: :meth:`accelerometer_bounds`); ``u`` within its
        observable range (from 0 if it is fixed)."""
        low = np.full(self.obs_dim, -OBS_BOUND, dtype=np.float32)
        high = np.full(self.obs_dim, OBS_BOUND, dtype=np.float32)
        if self.accelerometers:
            b = self.accelerometer_bounds()
            low[: len(b)], high[: len(b)] = -b, b
        if self.observe_flow_speed:
            lo, hi = self.observed_speed_bounds()
            if hi <= lo:  # a fixed speed: a box from 0 (Gymnasium warns about a box of zero width)
                lo, hi = 0.0, max(hi, 1.0)
            low[-1], high[-1] = lo, hi
        return low, high

    def accelerometer_bounds(self) -> np.ndarray:
        """(len(sensors),) float32 bounds of the sensor channels: ``OBS_BOUND`` for angles and rates, for an
        accelerometer the largest reading of the nominal wing at either end of the flow speed range with its
        angles within ``angle_limit``, its rates within ``OBS_BOUND``, the torques within ``max_torque`` and a
        gust within 1 (``inf`` with drawn wings, whose readings no such bound covers). So an intact wing's
        readings are never clipped."""
        from flutter_env.model import N_DOF, downwash_matrix, state_space
        from flutter_env.plant.sensors import output_matrices

        x_box = np.concatenate([np.full(N_DOF, self.angle_limit), np.full(N_STATE - N_DOF, OBS_BOUND)])
        bound = np.zeros(len(self.sensors))
        for u in self.flow_speed:
            box = x_box
            if self.n_x > N_STATE:  # a lag state is a lagged downwash (started at 0): within the downwash's bound
                v = np.abs(downwash_matrix(self.params, float(u))) @ x_box + 1.0
                box = np.concatenate([x_box, np.repeat(v, (self.n_x - N_STATE) // 2)])
            ss = state_space(self.params, float(u), self.actuated)
            Cx, Dt, Dw = output_matrices(self.sensors, ss.A, ss.B, ss.G)
            bound = np.maximum(bound, np.abs(Cx) @ box + np.abs(Dt) @ self.max_torque + np.abs(Dw[:, 0]))
        accel = np.array([sen.type == "accel" for sen in self.sensors])
        bound = np.where(accel, np.inf if self.uncertainty else np.nextafter(bound, np.inf), OBS_BOUND)
        return bound.astype(np.float32)

    # --- conversions ---------------------------------------------------------------------------
    def to_kwargs(self) -> dict[str, Any]:
        """Keywords that rebuild this configuration (plain data where possible)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "flow_speed" or f.name == "init_scale":
                v = v[0] if v[0] == v[1] else list(v)
            elif f.name == "flow_speed_bias":
                v = 0.0 if v is None else v.to_config()
            elif f.name == "sensors":
                v = [s.to_dict() for s in v] if v else None
            elif f.name == "actuator":
                v = None if v is None else v.to_config()
            elif f.name == "uncertainty":
                v = {name: s.to_config() for name, s in v} or None
            elif f.name == "unsteady":
                v = None if v is None else v.to_dict()
            elif f.name == "faults":
                v = v[0].to_config() if v else None
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            elif f.name == "substeps" and getattr(self, "_substeps_chosen", False):
                v = None
            out[f.name] = v
        return out

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with some keywords changed (validated). A noise the same on every channel stays one number, so
        that a change of the observed channels keeps it; a noise per channel must be given anew then."""
        kwargs = self.to_kwargs()
        if "unsteady" not in changes and changes.get("aero", kwargs["aero"]) != "unsteady":
            kwargs["unsteady"] = None  # (the lag constants go with the unsteady law)
        noise = np.asarray(self.obs_noise)
        if "obs_noise" not in changes and noise.size and np.all(noise == noise.flat[0]):
            kwargs["obs_noise"] = float(noise.flat[0])
        kwargs.update(changes)
        return EnvConfig(**kwargs)


def keywords() -> tuple[str, ...]:
    """The environment's keywords, in declaration order."""
    return tuple(f.name for f in fields(EnvConfig))


def _default_text(f: dataclasses.Field) -> str:
    d = f.default
    if d is None:
        return "None"
    if isinstance(d, str):
        return f'"{d}"'
    if f.name == "actuated":
        return "all four"
    return repr(d)


def arguments_table(markdown: bool = False) -> str:
    """The ``Arguments`` table of the environment's docstring (and, ``markdown``, of the README), from the
    declarations of :class:`EnvConfig`."""
    tick = "`" if markdown else "``"
    rows = [("Keyword", "Default", "Allowed", "Meaning")]
    for f in fields(EnvConfig):
        rows.append(
            (
                f"{tick}{f.name}{tick}",
                _default_text(f),
                f.metadata["allowed"].replace("`", tick),
                f.metadata["meaning"].replace("`", tick),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def config_from(value: EnvConfig | Mapping[str, Any] | None = None, **kwargs: Any) -> EnvConfig:
    """An :class:`EnvConfig` from one, from a mapping of keywords, or from keywords."""
    if isinstance(value, EnvConfig):
        return value.replace(**kwargs) if kwargs else value
    merged = {**dict(value or {}), **kwargs}
    return EnvConfig(**merged)


__all__ += ["config_from", "keywords"]
