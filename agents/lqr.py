"""LQR baselines built from the environment's own model, as dm_control's ``lqr_solver`` does.

:meth:`LQRController.from_env` takes the zero-order-hold model that the
environment steps with (``env.unwrapped.linear_model()``, the very matrices of
its transition) and solves the discrete LQR problem with ``control.dlqr`` for the
weights ``Q dt`` and ``R dt`` of the reward. For an unsaturated episode the
summed cost ``-sum(rewards)`` is then ``x0' P x0`` (``tests/test_lqr.py``).

All controllers implement Stable-Baselines3's predictor protocol
``predict(observation, state=None, episode_start=None, deterministic=True)``
and return normalized actions ``clip(tau / max_torque, -1, 1)``, computed from
the observation only (so sensor noise reaches them as it reaches a learned
policy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flutter_env.dynamics import EnvSettings, LinearModel
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.model import N_STATE, check_flow_speed

__all__ = [
    "ContinuousLQRController",
    "LQRController",
    "LQRDesign",
    "ScheduledLQRController",
    "design_continuous_lqr",
    "design_dlqr",
    "env_settings",
]

FloatArray = NDArray[np.float64]


def env_settings(env: Any) -> EnvSettings:
    """The :class:`~flutter_env.dynamics.EnvSettings` behind a Gymnasium env, vector env or SB3 VecEnv
    (or the settings themselves)."""
    if isinstance(env, EnvSettings):
        return env
    for candidate in (env, getattr(env, "unwrapped", None)):
        settings = getattr(candidate, "settings", None)
        if isinstance(settings, EnvSettings):
            return settings
    if hasattr(env, "get_attr"):  # a Stable-Baselines3 VecEnv
        settings = env.get_attr("settings", indices=[0])[0]
        if isinstance(settings, EnvSettings):
            return settings
    raise InvalidParameterError(f"env must be a TwoPlateWing-v0 environment (or a wrapper of one), got {env!r}")


@dataclass(frozen=True)
class LQRDesign:
    """One LQR design at one flow speed.

    Attributes
    ----------
    K:
        (n, 8) gain in torque units: ``tau = -K x``.
    P:
        (8, 8) Riccati solution: ``x0' P x0`` is the optimal cost from ``x0``.
    closed_loop_eigenvalues:
        (8,) eigenvalues of the closed loop (``z`` for the discrete design, ``s`` for the
        continuous one).
    flow_speed:
        Design speed.
    dt:
        Sampling time of the discrete design, ``None`` for a continuous one.
    """

    K: FloatArray
    P: FloatArray
    closed_loop_eigenvalues: NDArray[np.complex128]
    flow_speed: float
    dt: float | None


def _check_stabilizable(A: FloatArray, B: FloatArray, u: float, discrete: bool) -> None:
    """PBH test: every mode that is not stable must be reachable from the actuators."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1.0 - 1e-12 if discrete else lam.real >= -1e-12
        if not unstable:
            continue
        pbh = np.hstack([lam * np.eye(n) - A, B.astype(complex)])
        s = np.linalg.svd(pbh, compute_uv=False)
        if s[-1] <= 1e-9 * max(1.0, s[0]):
            raise ControlDesignError(
                f"the model at flow speed u = {u:g} is not stabilizable with these actuators: "
                f"the mode with eigenvalue {lam:.6g} cannot be reached by the torques"
            )


def design_dlqr(model: LinearModel) -> LQRDesign:
    """Discrete LQR (``control.dlqr``) on the zero-order-hold model for the weights ``Q dt, R dt``."""
    d, u, dt = model.discrete, model.flow_speed, model.dt
    _check_stabilizable(d.Ad, d.Bd, u, discrete=True)
    Qd, Rd = model.Q * dt, model.R * dt
    try:
        K, P, E = control.dlqr(d.Ad, d.Bd, Qd, Rd)
    except Exception as exc:  # python-control raises several types for a failed Riccati solve
        raise ControlDesignError(f"the discrete Riccati equation has no solution at u = {u:g}: {exc}") from exc
    K, P = np.asarray(K, dtype=float), np.asarray(P, dtype=float)
    E = np.asarray(E, dtype=complex)
    G = Rd + d.Bd.T @ P @ d.Bd
    residual = d.Ad.T @ P @ d.Ad - P - d.Ad.T @ P @ d.Bd @ np.linalg.solve(G, d.Bd.T @ P @ d.Ad) + Qd
    if (not np.all(np.isfinite(P)) or np.linalg.cond(G) > 1e12
            or np.abs(residual).max() > 1e-8 * max(1.0, np.abs(P).max())):  # fmt: skip
        raise ControlDesignError(f"the LQR design at u = {u:g} is ill-conditioned (Riccati residual "
                                 f"{np.abs(residual).max():.2e}, cond {np.linalg.cond(G):.2e})")  # fmt: skip
    if np.abs(E).max() >= 1.0:
        raise ControlDesignError(f"the LQR design at u = {u:g} does not stabilize the model "
                                 f"(closed-loop |z| = {np.abs(E).max():.6f})")  # fmt: skip
    return LQRDesign(K, P, E, u, dt)


def design_continuous_lqr(model: LinearModel) -> LQRDesign:
    """Continuous LQR (``control.lqr``) on ``x' = A x + B tau`` with the weights ``Q, R`` (for analysis)."""
    c, u = model.continuous, model.flow_speed
    _check_stabilizable(c.A, c.B, u, discrete=False)
    try:
        K, P, E = control.lqr(c.A, c.B, model.Q, model.R)
    except Exception as exc:
        raise ControlDesignError(f"the continuous Riccati equation has no solution at u = {u:g}: {exc}") from exc
    E = np.asarray(E, dtype=complex)
    if E.real.max() >= 0:
        raise ControlDesignError(f"the continuous LQR design at u = {u:g} does not stabilize the model")
    return LQRDesign(np.asarray(K, dtype=float), np.asarray(P, dtype=float), E, u, None)


class _StateFeedback:
    """``tau = -K(u) x`` from observations, as normalized actions (the SB3 predictor protocol)."""

    def __init__(self, settings: EnvSettings) -> None:
        self.settings = settings
        self.max_torque = np.asarray(settings.max_torque, dtype=float)
        self.dt = settings.dt
        self.actuated = settings.actuated
        self._obs_dim = settings.obs_dim

    def gain(self, u: float | None = None) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _gains(self, obs: FloatArray) -> FloatArray:
        return self.gain()

    def _states(self, observation: ArrayLike) -> FloatArray:
        obs = np.asarray(observation, dtype=float)
        if obs.shape[-1:] != (self._obs_dim,) or obs.ndim not in (1, 2):
            raise InvalidParameterError(
                f"observation must have shape ({self._obs_dim},) or (n_envs, {self._obs_dim}), got {obs.shape}")
        return obs

    def torque(self, observation: ArrayLike) -> FloatArray:
        """Torques ``-K x`` (unsaturated) for one observation or a batch."""
        obs = self._states(observation)
        K = self._gains(obs)
        x = obs[..., :N_STATE]
        if K.ndim == 3:  # one gain per observation (scheduled)
            return -np.einsum("nij,nj->ni", K, x)
        return -(x @ K.T)

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions ``clip(-K x / max_torque, -1, 1)`` (float32), and ``state`` unchanged."""
        action = np.clip(self.torque(observation) / self.max_torque, -1.0, 1.0).astype(np.float32)
        return action, state

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]


class LQRController(_StateFeedback):
    """Fixed-gain discrete LQR designed at one flow speed on the environment's own model.

    Attributes
    ----------
    K, P:
        Gain (n, 8), torque units, and Riccati solution (8, 8).
    closed_loop_eigenvalues:
        Eigenvalues ``z`` of ``Ad - Bd K`` at the design speed.
    design_speed:
        The flow speed the gain was designed at.
    """

    def __init__(self, design: LQRDesign, settings: EnvSettings) -> None:
        super().__init__(settings)
        self.design = design
        self.K = design.K
        self.P = design.P
        self.closed_loop_eigenvalues = design.closed_loop_eigenvalues
        self.design_speed = design.flow_speed

    @classmethod
    def from_env(cls, env: Any, flow_speed: float | None = None) -> LQRController:
        """Design on ``env``'s own zero-order-hold model at its current (or the given) flow speed.

        ``env`` may be the Gymnasium env (wrapped or not), the native vector env or
        an SB3 VecEnv of it.
        """
        settings = env_settings(env)
        if flow_speed is None:
            if settings.sampled:
                raise InvalidParameterError(
                    "the env draws its flow speed per episode: give flow_speed=, or use "
                    "ScheduledLQRController for gain scheduling")
            flow_speed = settings.flow_speed_range[0]
        u = float(check_flow_speed(flow_speed, "flow_speed"))
        return cls(cls._design(settings.linear_model(u)), settings)

    @staticmethod
    def _design(model: LinearModel) -> LQRDesign:
        return design_dlqr(model)

    def gain(self, u: float | None = None) -> FloatArray:
        """The gain (the same at every speed)."""
        return self.K

    def cost(self, x0: ArrayLike) -> float:
        """``x0' P x0``: the optimal (unsaturated) episode cost from state ``x0``."""
        x = np.asarray(x0, dtype=float)
        return float(x @ self.P @ x)

    def expected_cost(self, init_scale: float | None = None) -> float:
        """``E[x0' P x0]`` over the env's initial distribution: ``init_scale^2 trace(P[:4, :4])``."""
        s = self.settings.init_scale if init_scale is None else float(init_scale)
        return s * s * float(np.trace(self.P[:4, :4]))


class ContinuousLQRController(LQRController):
    """Continuous-time LQR (``control.lqr`` on ``A, B, Q, R``) for analysis.

    Applied in the sampled environment it is a zero-order-hold implementation of a
    continuous design, not optimal for the env's cost; ``closed_loop_eigenvalues``
    are continuous poles ``s``.
    """

    @staticmethod
    def _design(model: LinearModel) -> LQRDesign:
        return design_continuous_lqr(model)


class ScheduledLQRController(_StateFeedback):
    """Discrete LQR gains designed on a grid of flow speeds, interpolated by the observed speed.

    The speed is read from the observation (the env needs ``observe_flow_speed``);
    outside the grid the nearest end's gain is used.
    """

    def __init__(self, designs: Sequence[LQRDesign], settings: EnvSettings) -> None:
        super().__init__(settings)
        if not settings.observe_flow_speed:
            raise InvalidParameterError(
                "gain scheduling reads the flow speed from the observation: make the env with "
                "observe_flow_speed=True (the default when flow_speed is a range)")
        self.designs = list(designs)
        self.speeds = np.array([d.flow_speed for d in self.designs])
        if self.speeds.size < 2 or np.any(np.diff(self.speeds) <= 0):
            raise InvalidParameterError("speeds must be at least two increasing flow speeds")
        self.gains_grid = np.stack([d.K for d in self.designs])  # (n_u, n, 8)

    @classmethod
    def from_env(cls, env: Any, speeds: Sequence[float] | int = 21) -> ScheduledLQRController:
        """Design at ``speeds`` (or that many speeds spanning the env's flow-speed range)."""
        settings = env_settings(env)
        if isinstance(speeds, (int, np.integer)):
            lo, hi = settings.flow_speed_range
            if hi <= lo:
                raise InvalidParameterError("give the design speeds: the env's flow speed is fixed")
            grid = np.linspace(lo, hi, int(speeds))
        else:
            grid = check_flow_speed(np.asarray(speeds, dtype=float), "speeds")
        return cls([design_dlqr(settings.linear_model(float(u))) for u in grid], settings)

    def gain(self, u: float | None = None) -> FloatArray:
        """``K(u)`` by linear interpolation between the design speeds (clamped at the ends)."""
        if u is None:
            raise InvalidParameterError("a scheduled gain needs the flow speed u")
        return self._interpolate(np.array([float(u)]))[0]

    def _interpolate(self, u: FloatArray) -> FloatArray:
        s = self.speeds
        uc = np.clip(u, s[0], s[-1])
        i = np.clip(np.searchsorted(s, uc, side="right") - 1, 0, len(s) - 2)
        w = ((uc - s[i]) / (s[i + 1] - s[i]))[:, None, None]
        return (1.0 - w) * self.gains_grid[i] + w * self.gains_grid[i + 1]

    def _gains(self, obs: FloatArray) -> FloatArray:
        u = np.atleast_1d(obs[..., N_STATE])
        K = self._interpolate(u)
        return K if obs.ndim == 2 else K[0]


def rms_initial_torque(controller: LQRController, init_scale: float | None = None) -> FloatArray:
    """RMS of ``-K x0`` per actuator over the initial distribution (angles ``N(0, s^2)``, rates 0)."""
    s = controller.settings.init_scale if init_scale is None else float(init_scale)
    Kq = controller.K[:, :4]
    return s * np.sqrt(np.sum(Kq * Kq, axis=1))


def damping_table(eigenvalues: ArrayLike, dt: float | None) -> list[dict[str, float]]:
    """Eigenvalue, continuous equivalent ``s = log(z) / dt``, ``wn`` and ``zeta`` (python-control's ``damp``)."""
    out = []
    for z in np.asarray(eigenvalues, dtype=complex):
        s = complex(np.log(z) / dt) if dt is not None else complex(z)
        wn = abs(s)
        out.append({"re": float(z.real), "im": float(z.imag), "abs": float(abs(z)),
                    "s_re": s.real, "s_im": s.imag, "wn": wn,
                    "zeta": -s.real / wn if wn > 0 else math.nan})  # fmt: skip
    return out


__all__ += ["damping_table", "rms_initial_torque"]
