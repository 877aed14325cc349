"""``TwoPlateWing-v0``: active flutter suppression of the Langthjem-Sugiyama two-plate wing."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike, NDArray

from flutter_env.dynamics import (
    NOISE_CHUNK,
    OBS_BOUND,
    EnvSettings,
    LinearModel,
    make_settings,
    transition,
)
from flutter_env.errors import InvalidParameterError
from flutter_env.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.model import DOF_NAMES, N_DOF, N_STATE
from flutter_env.params import WingParams

__all__ = ["EPISODE_CHUNK", "TwoPlateWingEnv", "draw_episode_block", "episode_starts"]

_OPTIONS = ("state", "flow_speed")
#: Episodes whose random start is drawn at once (per environment; the same in the vector env).
EPISODE_CHUNK = 64


def check_options(options: dict[str, Any] | None, allowed: Sequence[str] = _OPTIONS) -> dict[str, Any]:
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise InvalidParameterError(f"unknown reset option(s) {unknown}; allowed: {list(allowed)}")
    return opts


def _gust_ranges(s: EnvSettings) -> list[tuple[float, float]]:
    return s.gust._bounds() if isinstance(s.gust, OneMinusCosineGust) else []


def episode_draw_counts(s: EnvSettings) -> tuple[int, int]:
    """Uniforms and standard normals one episode start takes.

    Uniforms: the flow speed (if sampled), the initial-state scale (if a range), each
    ranged 1-cosine gust parameter. Normals: the four initial angles, the Dryden
    filter's initial state.
    """
    lo, hi = s.init_scale_range
    n_unif = int(s.sampled) + int(hi > lo) + sum(glo != ghi for glo, ghi in _gust_ranges(s))
    n_norm = N_DOF + 2 * int(isinstance(s.gust, DrydenGust))
    return n_unif, n_norm


def draw_episode_block(s: EnvSettings, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random numbers for the next EPISODE_CHUNK episode starts: uniforms, then normals."""
    n_unif, n_norm = episode_draw_counts(s)
    U = rng.random((EPISODE_CHUNK, n_unif))
    Zn = rng.standard_normal((EPISODE_CHUNK, n_norm))
    return U, Zn


@dataclass
class EpisodeStarts:
    """Episode starts of ``k`` environments: flow speeds (k,), initial states (k, 8),
    1-cosine gust parameters (k, 3) and unit normals for the Dryden initial state (k, 2)."""

    u: NDArray[np.float64]
    x0: NDArray[np.float64]
    gust_params: NDArray[np.float64] | None
    gust_normals: NDArray[np.float64] | None


def episode_starts(s: EnvSettings, U: np.ndarray, Zn: np.ndarray) -> EpisodeStarts:
    """Map rows of uniforms (k, n_unif) and normals (k, n_norm) to episode starts.

    Shared by the single and the vector environment, so equal random numbers
    give equal episodes.
    """
    k = U.shape[0]
    col = 0
    lo, hi = s.flow_speed_range
    if hi > lo:
        u = lo + (hi - lo) * U[:, col]
        col += 1
    else:
        u = np.full(k, lo)
    x0 = np.zeros((k, N_STATE))
    s_lo, s_hi = s.init_scale_range
    if s_hi > s_lo:  # log-uniform scale per episode
        scale = np.exp(math.log(s_lo) + (math.log(s_hi) - math.log(s_lo)) * U[:, col])[:, None]
        col += 1
    else:
        scale = s_lo
    np.multiply(Zn[:, :N_DOF], scale, out=x0[:, :N_DOF])
    gust_params = None
    if s.gust is not None and isinstance(s.gust, OneMinusCosineGust):
        gust_params = np.empty((k, 3))
        for j, (glo, ghi) in enumerate(_gust_ranges(s)):
            if glo == ghi:
                gust_params[:, j] = glo
            else:
                gust_params[:, j] = glo + (ghi - glo) * U[:, col]
                col += 1
    normals = Zn[:, N_DOF : N_DOF + 2] if s.gust is not None and isinstance(s.gust, DrydenGust) else None
    return EpisodeStarts(u, x0, gust_params, normals)


@dataclass
class Episode:
    """The current episode of a single environment."""

    u: float
    x0: NDArray[np.float64]
    gust_params: NDArray[np.float64] | None  # (A, t0, L) of a 1-cosine gust
    gust_state: NDArray[np.float64] | None  # Dryden filter state
    noise: NDArray[np.float64] | None  # (NOISE_CHUNK, n_noise) standard normals


class TwoPlateWingEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Suppress flutter of the two-plate wing of Langthjem & Sugiyama (2011) with joint torques.

    ## Description

    Two rigid plates joined by bending springs (``phi1``, ``phi2``) and torsion
    springs (``theta1``, ``theta2``) in an air flow of nondimensional speed ``u``,
    with lift proportional to the angle of attack (eqs. 1-3 of the paper). The
    linear equations of motion, eq. (16), with actuator torques ``tau`` on the
    generalized coordinates and a vertical gust ``w``,

    .. math:: M q'' + C(u) q' + K(u^2) q = B_\tau \tau + b_w(u) w,

    are written in first-order form (eq. 21), ``x = [q, q']``, and stepped with
    their *exact* zero-order-hold discretization over ``dt`` (torques and gust held
    over a step): ``x[k+1] = Ad x[k] + Bd tau[k] + Gd w[k]``. Above the flutter
    speed (``u_f = 0.1518`` for the ``fig2`` preset; ``flutter-env analyze``) the
    open loop is unstable: the lower bending mode grows until the structure fails.
    All quantities are nondimensional (eq. 15; time ``tau = omega0 t``).

    ## Action Space

    ``Box(-1, 1, (n,), float32)`` with ``n = len(actuated)``; torques are
    ``tau = max_torque * clip(action, -1, 1)``. A wrongly shaped or non-finite
    action raises ``ValueError``.

    | Index | Action                                     | Min | Max |
    |-------|--------------------------------------------|-----|-----|
    | j     | torque on ``actuated[j]`` / ``max_torque`` | -1  | 1   |

    ## Observation Space

    ``Box(float32)`` of shape ``(8,)``, or ``(9,)`` with ``observe_flow_speed``,
    plus additive Gaussian sensor noise of standard deviation ``obs_noise`` on the
    eight states:

    | Index | Observation           | Min           | Max          | Unit                     |
    |-------|-----------------------|---------------|--------------|--------------------------|
    | 0     | ``phi1``              | -100          | 100          | rad                      |
    | 1     | ``phi2``              | -100          | 100          | rad                      |
    | 2     | ``theta1``            | -100          | 100          | rad                      |
    | 3     | ``theta2``            | -100          | 100          | rad                      |
    | 4-7   | their rates d/dtau    | -100          | 100          | rad per unit time        |
    | 8     | ``u`` (if observed)   | ``low``       | ``high``     | nondimensional           |

    The angles stay within ``+-angle_limit`` on every step but the last of a
    terminated episode. Observations are clipped to the box, which binds only
    after the structure has failed; ``info["state"]`` is the exact state.

    ## Rewards

    .. math:: r_k = -dt\,(x_k^T Q x_k + \tau_k^T R \tau_k)

    with ``x_k`` the (true, noise-free) state at the start of the step and
    ``tau_k`` the applied torques, so that a discrete LQR with weights
    ``Q dt, R dt`` on the environment's own discretization
    (:meth:`linear_model`) is exactly optimal. ``info`` carries
    ``state_cost = dt x_k' Q x_k`` and ``control_cost = dt tau_k' R tau_k``, the
    float64 ``state`` after the step, the applied ``torque``, the ``flow_speed``
    and the ``gust`` velocity of the step.

    ## Starting State

    Angles ``~ N(0, s^2)`` independently with ``s = init_scale`` (or drawn
    log-uniformly from an ``init_scale`` range per episode), rates zero; the flow speed is
    ``flow_speed`` or drawn uniformly from ``(low, high)``; a 1-cosine gust's
    random parameters and a Dryden gust's stationary initial state are drawn too.
    ``reset(options={"state": x0, "flow_speed": u})`` sets either exactly for one
    episode.

    ## Episode End

    - **Termination**: an angle exceeds ``angle_limit`` in magnitude (the structure
      has failed) or the state is not finite.
    - **Truncation**: by the ``TimeLimit`` wrapper of ``gymnasium.make``, after
      ``max_episode_steps = 1000`` steps (the registered value; ``episode_length``
      100 at ``dt`` 0.1). The environment itself never truncates. If you change
      ``dt`` or ``episode_length``, pass ``max_episode_steps=env.unwrapped.max_episode_steps``
      (``round(episode_length / dt)``) to ``gymnasium.make``.

    ## Arguments

    | Keyword                | Default  | Meaning                                                  |
    |------------------------|----------|----------------------------------------------------------|
    | ``params``             | "fig2"   | preset ("fig2", "fig3") or a ``WingParams``              |
    | ``flow_speed``         | 0.3      | ``u``, or ``(low, high)`` drawn per episode              |
    | ``observe_flow_speed`` | None     | append ``u`` to the observation (None: when sampled)     |
    | ``dt``                 | 0.1      | step length                                              |
    | ``episode_length``     | 100.0    | sets ``max_episode_steps = round(episode_length / dt)``  |
    | ``actuated``           | all four | subset of ``phi1, phi2, theta1, theta2`` with actuators  |
    | ``max_torque``         | 0.2      | torque per unit action (scalar or one per actuator)      |
    | ``Q``                  | ``I_8``  | state weight: symmetric PSD (8, 8), or its diagonal      |
    | ``R``                  | 0.1 I    | torque weight: symmetric PD (n, n), or its diagonal      |
    | ``init_scale``         | 0.05     | std of the initial angles (rad), or a log-uniform range  |
    | ``angle_limit``        | 1.0      | failure angle (rad)                                      |
    | ``obs_noise``          | 0.0      | sensor noise standard deviation (scalar or one per state)|
    | ``gust``               | None     | ``OneMinusCosineGust``, ``DrydenGust`` or a mapping with |
    |                        |          | ``type`` "1-cosine" / "dryden" (``flutter_env.gusts``)   |
    | ``render_mode``        | None     | None, "rgb_array" or "human" (pygame window)             |

    An unknown keyword is a ``TypeError``; a bad value a ``ValueError`` naming it.

    .. code-block:: python

        import gymnasium as gym
        import flutter_env  # registers the id (or use "flutter_env:TwoPlateWing-v0")

        env = gym.make("TwoPlateWing-v0", flow_speed=(0.2, 0.6), max_torque=0.3)
        envs = gym.make_vec("TwoPlateWing-v0", num_envs=64, vectorization_mode="vector_entry_point")

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        params: str | WingParams = "fig2",
        flow_speed: float | Sequence[float] = 0.3,
        observe_flow_speed: bool | None = None,
        dt: float = 0.1,
        episode_length: float = 100.0,
        actuated: str | Iterable[str] = DOF_NAMES,
        max_torque: float | Sequence[float] = 0.2,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        init_scale: float | Sequence[float] = 0.05,
        angle_limit: float = 1.0,
        obs_noise: float | Sequence[float] = 0.0,
        gust: Any = None,
        render_mode: str | None = None,
    ) -> None:
        self.settings = s = make_settings(
            params=params, flow_speed=flow_speed, observe_flow_speed=observe_flow_speed, dt=dt,
            episode_length=episode_length, actuated=actuated, max_torque=max_torque, Q=Q, R=R,
            init_scale=init_scale, angle_limit=angle_limit, obs_noise=obs_noise, gust=gust,
            render_mode=render_mode,
        )  # fmt: skip
        self.render_mode = s.render_mode
        self.max_episode_steps = s.max_episode_steps
        n = s.n_act
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        low, high = s.observation_bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._n = n
        self._obs_dim = s.obs_dim
        self._torque = s.torque_slice
        self._qx, self._qu = s.state_cost_slice, s.control_cost_slice
        self._noise_std = np.zeros(s.obs_dim)
        self._noise_std[:N_STATE] = s.obs_noise
        self._renderer: Any = None
        self._x: list[float] | None = None  # state as floats: the step is cheapest that way
        self._u = s.flow_speed_range[0]
        self._T = s.transition_matrix(self._u) if not s.sampled else None
        self._k = 0
        self._episode: Episode | None = None
        self._starts: tuple[np.ndarray, np.ndarray] | None = None
        self._n_episodes = 0
        self._last_torque: np.ndarray | None = None
        self._done = False
        # step()'s hot path reads these flags instead of the settings
        self._action_shape = (n,)
        self._has_gust = s.gust is not None
        self._has_noise = s.n_noise > 0
        self._obs_noisy = s.noisy
        self._lim = s.angle_limit
        self._quiet = min(s.angle_limit, OBS_BOUND)

    # ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        s = self.settings
        opts = check_options(options)
        if seed is not None or self._starts is None:
            self._n_episodes = 0
        e = self._n_episodes % EPISODE_CHUNK
        if e == 0:
            self._starts = draw_episode_block(s, self.np_random)
        U, Zn = self._starts
        start = episode_starts(s, U[e : e + 1], Zn[e : e + 1])
        self._n_episodes += 1
        u = s.check_speed(opts["flow_speed"]) if "flow_speed" in opts else float(start.u[0])
        x0 = s.check_state(opts["state"]) if "state" in opts else start.x0[0]
        gust_state = None
        if start.gust_normals is not None:
            d = s.dryden(u)
            assert d is not None
            gust_state = d.L0 @ start.gust_normals[0]
        noise = self.np_random.standard_normal((NOISE_CHUNK, s.n_noise)) if s.n_noise else None
        gp = None if start.gust_params is None else start.gust_params[0]
        ep = Episode(u, x0, gp, gust_state, noise)
        self._episode = ep
        self._u = ep.u
        self._T = s.transition_matrix(ep.u)
        self._x = ep.x0.tolist()
        self._k = 0
        self._done = False
        self._last_torque = None
        obs = np.array(self._x + ([ep.u] if s.observe_flow_speed else []))
        if ep.noise is not None and s.noisy:
            obs = obs + self._noise_std * ep.noise[0, : self._obs_dim]
        if self.render_mode == "human":
            self.render()
        return self._clip(obs.astype(np.float32)), {"state": ep.x0.copy(), "flow_speed": ep.u}

    def _gust(self) -> float:
        """This step's gust velocity ``w_k`` (held over the step)."""
        ep = self._episode
        assert ep is not None
        if ep.gust_params is not None:
            return float(OneMinusCosineGust.value(ep.gust_params, self._k * self.settings.dt))
        if ep.gust_state is not None:
            d = self.settings.dryden(self._u)
            assert d is not None
            return float(d.c @ ep.gust_state)
        return 0.0

    def _advance_noise(self) -> None:
        """Turbulence state to the next step, and fresh normals every NOISE_CHUNK steps."""
        ep = self._episode
        assert ep is not None and ep.noise is not None
        s = self.settings
        k = self._k  # the step just taken
        if ep.gust_state is not None:
            d = s.dryden(self._u)
            assert d is not None
            eta = ep.noise[k % NOISE_CHUNK, N_STATE * int(s.noisy) :]
            ep.gust_state = d.Phi @ ep.gust_state + d.L @ eta
        if (k + 1) % NOISE_CHUNK == 0:
            ep.noise = self.np_random.standard_normal((NOISE_CHUNK, s.n_noise))

    def step(self, action: ArrayLike) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._x is None:
            raise ResetNeeded("call reset() before step()")
        if type(action) is np.ndarray and action.shape == self._action_shape:
            a = action.tolist()
        else:
            a = _action_list(action, self._n)
        if not math.hypot(*a) <= 1.0:  # else every |a_i| <= 1 and finite: nothing to check
            if not math.isfinite(sum(a)):
                raise InvalidParameterError(f"action must be finite, got {a}")
            if max(a) > 1.0 or min(a) < -1.0:
                a = [-1.0 if v < -1.0 else (1.0 if v > 1.0 else v) for v in a]
        if self._done:
            logger.warn("step() called after the episode terminated; call reset() first")
        w = self._gust() if self._has_gust else 0.0
        assert self._T is not None
        y = transition(self._T, np.array(self._x + a + [w, 1.0]))
        yl = y.tolist()
        # sums of squares of the cost rows: dt x'Qx and dt tau'R tau
        state_cost = math.hypot(*yl[self._qx]) ** 2
        control_cost = math.hypot(*yl[self._qu]) ** 2
        x = yl[:N_STATE]
        self._x = x
        # |x| <= min(angle_limit, OBS_BOUND): no angle beyond the limit, nothing to clip, finite
        inside = math.hypot(*x) <= self._quiet
        if inside:
            terminated = False
        else:
            angles = x[:N_DOF]
            lim = self._lim
            terminated = max(angles) > lim or min(angles) < -lim or not math.isfinite(sum(x))
        self._done = self._done or terminated
        ep = self._episode
        if self._has_noise:
            assert ep is not None and ep.noise is not None
            self._advance_noise()
        self._k += 1
        if self._obs_noisy:
            assert ep is not None and ep.noise is not None
            row = ep.noise[self._k % NOISE_CHUNK, : self._obs_dim]
            obs = self._clip((y[: self._obs_dim] + self._noise_std * row).astype(np.float32))
        else:
            obs = y[: self._obs_dim].astype(np.float32)
            if not inside and (max(x) > OBS_BOUND or min(x) < -OBS_BOUND or not math.isfinite(sum(x))):
                obs = self._clip(obs)
        torque = y[self._torque]
        info = {"state_cost": state_cost, "control_cost": control_cost, "state": y[:N_STATE],
                "torque": torque, "flow_speed": self._u, "gust": w}  # fmt: skip
        if self.render_mode is not None:
            self._last_torque = torque
            if self.render_mode == "human":
                self.render()
        return obs, -(state_cost + control_cost), terminated, False, info

    def _clip(self, obs: np.ndarray) -> np.ndarray:
        space = self.observation_space
        return np.clip(obs, space.low, space.high, out=obs)

    # ------------------------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """The current (noise-free) state ``[phi1, phi2, theta1, theta2, rates]``, float64."""
        if self._x is None:
            raise ResetNeeded("call reset() first")
        return np.array(self._x)

    @property
    def flow_speed(self) -> float:
        """The flow speed of the current episode."""
        return self._u

    @property
    def time(self) -> float:
        """Nondimensional time since the reset."""
        return self._k * self.settings.dt

    def linear_model(self) -> LinearModel:
        """Continuous and discrete state-space matrices at the current flow speed, with Q, R, dt.

        Built by the same function that builds the matrix ``step`` applies.
        """
        if self.settings.sampled and self._episode is None:
            raise ResetNeeded("the flow speed is drawn per episode: call reset() first")
        return self.settings.linear_model(self._u)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make()")
            return None
        if self._renderer is None:
            from flutter_env.rendering import WingRenderer

            s = self.settings
            self._renderer = WingRenderer(s.params, s.actuated, s.max_torque)
        state = np.zeros(N_STATE) if self._x is None else np.array(self._x)
        if self.render_mode == "rgb_array":
            return self._renderer.rgb_array(state, self._u, self.time, self._last_torque)
        self._renderer.human(state, self._u, self.time, self._last_torque, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # figures are not picklable; a new one is made on demand
        return state


def _action_list(action: ArrayLike, n: int) -> list[float]:
    try:
        arr = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"action must be a numeric array of shape ({n},), got {action!r}") from None
    if arr.shape != (n,):
        raise InvalidParameterError(f"action must have shape ({n},), got {arr.shape}")
    return arr.tolist()
