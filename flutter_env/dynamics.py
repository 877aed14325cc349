"""What the single and the vectorized environment share: validated settings and one transition.

Both environments step with :func:`transition` on the matrix of
:meth:`EnvSettings.transition_matrix`, built from the model's exact
zero-order hold (:meth:`flutter_env.model.StateSpace.discretize`). One matrix
product per step gives the next state, the observed flow speed, the applied
torques and the two square-root cost terms::

    z = [x_k (8), a_k (n, clipped to [-1, 1]), w_k, 1]
    y = z @ T,   y = [x_{k+1} (8), u (if observed), tau_k (n), sqrt(dt) Lq x_k (8), sqrt(dt) Lr tau_k (n)]

with ``tau_k = max_torque * a_k``, ``Lq' Lq = Q`` and ``Lr' Lr = R``, so that
``|sqrt(dt) Lq x_k|^2 + |sqrt(dt) Lr tau_k|^2 = dt (x_k' Q x_k + tau_k' R tau_k)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flutter_env.errors import InvalidParameterError
from flutter_env.gusts import DrydenGust, DrydenMatrices, OneMinusCosineGust, dryden_matrices, parse_gust
from flutter_env.model import (
    DOF_NAMES,
    N_STATE,
    DiscreteStateSpace,
    StateSpace,
    check_actuated,
    state_space,
)
from flutter_env.params import WingParams, get_preset

__all__ = ["NOISE_CHUNK", "OBS_BOUND", "EnvSettings", "LinearModel", "make_settings", "transition",
           "transition_columns"]

FloatArray = NDArray[np.float64]
#: Rows of random normals drawn at once for sensor noise and turbulence (fixed, so that the
#: single and the vector environment draw identical streams).
NOISE_CHUNK = 64
#: Bound of every state in the observation box (angles in rad, rates per unit time). Reached only
#: after the structure has failed (angles beyond ``angle_limit``); observations are clipped to it,
#: the exact state is in ``info["state"]``.
OBS_BOUND = 100.0
RENDER_MODES = ("human", "rgb_array")


def transition(T: FloatArray, z: FloatArray) -> FloatArray:
    """One step of the environment: ``y = z @ T``, ``z`` (k,), ``T`` (k, m)."""
    return np.dot(z, T)  # for a vector, np.dot has less overhead than the @ operator


def transition_columns(Tt: FloatArray, Zt: FloatArray) -> FloatArray:
    """The same step for N environments stored as columns: ``Yt = T' Zt``.

    ``Zt`` is (k, N), one environment per column; ``Tt`` is ``T'`` (m, k) (contiguous,
    see :meth:`EnvSettings.transition_matrix_t`), or (N, m, k) with one per environment.
    Returns (m, N).
    """
    if Tt.ndim == 3:
        return np.einsum("nmk,kn->mn", Tt, Zt)
    return Tt @ Zt


@dataclass(frozen=True)
class LinearModel:
    """The environment's own linear model at one flow speed, for controllers.

    Attributes
    ----------
    continuous:
        ``x' = A x + B tau + G w`` (torques ``tau`` in the model's units).
    discrete:
        Its exact zero-order hold over ``dt``: what ``env.step`` applies.
    Q, R:
        Reward weights: ``reward = -dt (x' Q x + tau' R tau)``.
    dt:
        Step length (nondimensional time).
    max_torque:
        (n,) torque per unit action, ``tau = max_torque * clip(action, -1, 1)``.
    """

    continuous: StateSpace
    discrete: DiscreteStateSpace
    Q: FloatArray
    R: FloatArray
    dt: float
    max_torque: FloatArray

    @property
    def flow_speed(self) -> float:
        return self.continuous.flow_speed

    @property
    def actuated(self) -> tuple[str, ...]:
        return self.continuous.actuated


def _float(name: str, value: Any, *, low: float | None = None, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidParameterError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidParameterError(f"{name} must be finite, got {value!r}")
    if low is not None and (v <= low if low_open else v < low):
        raise InvalidParameterError(f"{name} must be {'>' if low_open else '>='} {low:g}, got {v:g}")
    return v


def _weights(name: str, value: ArrayLike, n: int, *, definite: bool) -> FloatArray:
    """A symmetric positive (semi)definite ``n x n`` matrix (a 1-D array is its diagonal)."""
    W = np.array(value, dtype=float)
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
    return W


def _factor(W: FloatArray) -> FloatArray:
    """``L`` with ``L' L = W`` for symmetric positive semidefinite ``W``."""
    w, V = np.linalg.eigh(W)
    return np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T


@dataclass(frozen=True)
class EnvSettings:
    """The validated constructor keywords of the environments (see :class:`TwoPlateWingEnv`)."""

    params: WingParams
    flow_speed_range: tuple[float, float]
    observe_flow_speed: bool
    dt: float
    episode_length: float
    actuated: tuple[str, ...]
    max_torque: FloatArray
    Q: FloatArray
    R: FloatArray
    init_scale_range: tuple[float, float]
    angle_limit: float
    obs_noise: FloatArray
    gust: OneMinusCosineGust | DrydenGust | None
    render_mode: str | None
    _cache: dict[float, Any] = field(default_factory=dict, repr=False, compare=False)

    # --- derived sizes and layout of the transition -------------------------------------------
    @property
    def n_act(self) -> int:
        return len(self.actuated)

    @property
    def sampled(self) -> bool:
        """Whether the flow speed is drawn per episode."""
        lo, hi = self.flow_speed_range
        return hi > lo

    @property
    def init_scale(self) -> float:
        """RMS standard deviation of the initial angles: ``sqrt(E[s^2])`` for a log-uniform ``s``.

        ``E[x0' P x0] = init_scale^2 trace(P[:4, :4])`` holds for either kind.
        """
        lo, hi = self.init_scale_range
        if hi == lo:
            return lo
        return math.sqrt((hi * hi - lo * lo) / (2.0 * math.log(hi / lo)))

    @property
    def max_episode_steps(self) -> int:
        return max(1, round(self.episode_length / self.dt))

    @property
    def obs_dim(self) -> int:
        return N_STATE + int(self.observe_flow_speed)

    @property
    def z_dim(self) -> int:
        return N_STATE + self.n_act + 2

    @property
    def torque_slice(self) -> slice:
        return slice(self.obs_dim, self.obs_dim + self.n_act)

    @property
    def state_cost_slice(self) -> slice:
        s = self.obs_dim + self.n_act
        return slice(s, s + N_STATE)

    @property
    def control_cost_slice(self) -> slice:
        s = self.obs_dim + self.n_act + N_STATE
        return slice(s, s + self.n_act)

    @cached_property
    def noisy(self) -> bool:
        return bool(np.any(self.obs_noise > 0))

    @cached_property
    def n_noise(self) -> int:
        """Normals drawn per step: sensor noise (8) and turbulence (2), where present."""
        return N_STATE * int(self.noisy) + 2 * int(isinstance(self.gust, DrydenGust))

    # --- per-speed models (cached) -------------------------------------------------------------
    def linear_model(self, u: float) -> LinearModel:
        """Continuous and discrete model at speed ``u``, with the reward weights."""
        return self._at(u)[0]

    def transition_matrix(self, u: float) -> FloatArray:
        """``T`` of :func:`transition` at speed ``u`` (cached per speed)."""
        return self._at(u)[1]

    def transition_matrix_t(self, u: float) -> FloatArray:
        """Rows ``[x_{k+1}; u]`` of ``T'`` (contiguous, (obs_dim, k)) for :func:`transition_columns`.

        The vector environment takes the next state from these rows and the cost
        terms from :meth:`cost_factors`, blocks of the same matrix: the rows of
        ``T`` for the torques and the costs act on a few columns only, so a
        blockwise product does the same arithmetic with fewer operations.
        """
        return self._at(u)[3]

    @cached_property
    def cost_factors(self) -> tuple[FloatArray, FloatArray]:
        """``(sqrt(dt) Lq, sqrt(dt) Lr diag(max_torque))``: the cost blocks of ``T``.

        ``dt x' Q x = |F_q x|^2`` and ``dt tau' R tau = |F_r a|^2``; independent of ``u``.
        """
        F = self._at(self.flow_speed_range[0])[3 + 1]
        n = self.n_act
        Fq = np.array(F[self.state_cost_slice, :N_STATE])
        Fr = np.array(F[self.control_cost_slice, N_STATE : N_STATE + n])
        return Fq, Fr

    def dryden(self, u: float) -> DrydenMatrices | None:
        return self._at(u)[2]

    def _at(
        self, u: float
    ) -> tuple[LinearModel, FloatArray, DrydenMatrices | None, FloatArray, FloatArray]:
        key = float(u)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if len(self._cache) >= 256:  # sampled speeds: keep the cache bounded
            self._cache.clear()
        ss = state_space(self.params, key, self.actuated)
        d = ss.discretize(self.dt)
        model = LinearModel(ss, d, self.Q, self.R, self.dt, self.max_torque)
        n, r = self.n_act, self.obs_dim
        F = np.zeros((r + n + N_STATE + n, self.z_dim))
        F[:N_STATE, :N_STATE] = d.Ad
        F[:N_STATE, N_STATE : N_STATE + n] = d.Bd * self.max_torque
        F[:N_STATE, N_STATE + n] = d.Gd[:, 0]
        if self.observe_flow_speed:
            F[N_STATE, -1] = key
        F[self.torque_slice, N_STATE : N_STATE + n] = np.diag(self.max_torque)
        sq = math.sqrt(self.dt)
        F[self.state_cost_slice, :N_STATE] = sq * _factor(self.Q)
        F[self.control_cost_slice, N_STATE : N_STATE + n] = sq * _factor(self.R) * self.max_torque
        T = np.ascontiguousarray(F.T)
        T.setflags(write=False)
        F.setflags(write=False)
        gust = dryden_matrices(self.gust, key, self.dt) if isinstance(self.gust, DrydenGust) else None
        rows = np.ascontiguousarray(F[: self.obs_dim])
        rows.setflags(write=False)
        out = (model, T, gust, rows, F)
        self._cache[key] = out
        return out

    # --- spaces ---------------------------------------------------------------------------------
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """States within ``+-OBS_BOUND``; ``u`` within its range."""
        low = np.full(self.obs_dim, -OBS_BOUND, dtype=np.float32)
        high = np.full(self.obs_dim, OBS_BOUND, dtype=np.float32)
        if self.observe_flow_speed:
            low[-1], high[-1] = self.flow_speed_range
        return low, high

    # --- validation of per-episode options ------------------------------------------------------
    def check_state(self, x0: ArrayLike) -> FloatArray:
        x = np.array(x0, dtype=float)
        if x.shape != (N_STATE,):
            raise InvalidParameterError(f"options['state'] must have shape (8,), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InvalidParameterError("options['state'] must be finite")
        return x

    def check_speed(self, u: Any) -> float:
        return _float("options['flow_speed']", u, low=0.0)


def _init_scale(value: Any) -> tuple[float, float]:
    """A fixed standard deviation (>= 0), or a ``(low, high)`` range (0 < low <= high) drawn log-uniformly."""
    if isinstance(value, (tuple, list, np.ndarray)):
        if len(value) != 2:
            raise InvalidParameterError(f"init_scale must be a number or a (low, high) pair, got {value!r}")
        lo = _float("init_scale low", value[0], low=0.0, low_open=True)
        hi = _float("init_scale high", value[1], low=0.0, low_open=True)
        if hi < lo:
            raise InvalidParameterError(f"init_scale must have low <= high, got {value!r}")
        return lo, hi
    v = _float("init_scale", value, low=0.0)
    return v, v


def make_settings(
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
) -> EnvSettings:
    """Validate the environment keywords (a bad value raises ``ValueError`` naming it)."""
    wing = get_preset(params)
    if isinstance(flow_speed, (tuple, list, np.ndarray)):
        if len(flow_speed) != 2:
            raise InvalidParameterError(
                f"flow_speed must be a number or a (low, high) pair, got {flow_speed!r}")
        lo = _float("flow_speed low", flow_speed[0], low=0.0)
        hi = _float("flow_speed high", flow_speed[1], low=0.0)
        if hi < lo:
            raise InvalidParameterError(f"flow_speed must have low <= high, got {flow_speed!r}")
    else:
        lo = hi = _float("flow_speed", flow_speed, low=0.0)
    if observe_flow_speed is None:
        observe_flow_speed = hi > lo
    elif not isinstance(observe_flow_speed, (bool, np.bool_)):
        raise InvalidParameterError(f"observe_flow_speed must be a bool or None, got {observe_flow_speed!r}")
    dt_v = _float("dt", dt, low=0.0, low_open=True)
    length = _float("episode_length", episode_length, low=0.0, low_open=True)
    if length < dt_v:
        raise InvalidParameterError(f"episode_length must be >= dt = {dt_v:g}, got {length:g}")
    names = check_actuated(actuated)
    if not names:
        raise InvalidParameterError(f"actuated must name at least one of {DOF_NAMES}")
    n = len(names)
    mt = np.array(max_torque, dtype=float)
    if mt.ndim == 0:
        mt = np.full(n, float(mt))
    if mt.shape != (n,) or not np.all(np.isfinite(mt)) or np.any(mt <= 0):
        raise InvalidParameterError(
            f"max_torque must be a finite number > 0 or one per actuator ({n}), got {max_torque!r}")
    Qm = _weights("Q", np.eye(N_STATE) if Q is None else Q, N_STATE, definite=False)
    Rm = _weights("R", 0.1 * np.eye(n) if R is None else R, n, definite=True)
    noise = np.array(obs_noise, dtype=float)
    if noise.ndim == 0:
        noise = np.full(N_STATE, float(noise))
    if noise.shape != (N_STATE,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
        raise InvalidParameterError(
            f"obs_noise must be a finite number >= 0 or one per state (8), got {obs_noise!r}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise InvalidParameterError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    return EnvSettings(
        params=wing,
        flow_speed_range=(lo, hi),
        observe_flow_speed=bool(observe_flow_speed),
        dt=dt_v,
        episode_length=length,
        actuated=names,
        max_torque=mt,
        Q=Qm,
        R=Rm,
        init_scale_range=_init_scale(init_scale),
        angle_limit=_float("angle_limit", angle_limit, low=0.0, low_open=True),
        obs_noise=noise,
        gust=parse_gust(gust),
        render_mode=render_mode,
    )
