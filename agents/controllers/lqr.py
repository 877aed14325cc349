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
from numpy.typing import ArrayLike

from agents.controllers.base import ActuatorStates, StateFeedback, env_config
from agents.types import ComplexArray, FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.model import N_STATE, check_flow_speed
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.validate import integer

__all__ = [
    "ContinuousLQRController",
    "LQRController",
    "LQRDesign",
    "ScheduledLQRController",
    "damping_table",
    "design_continuous_lqr",
    "design_dlqr",
    "design_model",
    "rms_initial_torque",
    "state_or_actuator_states",
]


@dataclass(frozen=True)
class LQRDesign:
    """One LQR design at one flow speed.

    Attributes
    ----------
    K:
        (n, nz) gain in torque units: ``tau = -K z`` (``z`` the plant's state, ``x`` without
        actuator dynamics).
    P:
        (nz, nz) Riccati solution: ``z0' P z0`` is the optimal cost from ``z0``.
    closed_loop_eigenvalues:
        (nz,) eigenvalues of the closed loop (``z`` for the discrete design, ``s`` for the
        continuous one).
    flow_speed:
        Design speed.
    dt:
        Sampling time of the discrete design, ``None`` for a continuous one.
    """

    K: FloatArray
    P: FloatArray
    closed_loop_eigenvalues: ComplexArray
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
    if (
        not np.all(np.isfinite(P))
        or np.linalg.cond(G) > 1e12
        or np.abs(residual).max() > 1e-8 * max(1.0, np.abs(P).max())
    ):
        raise ControlDesignError(
            f"the LQR design at u = {u:g} is ill-conditioned (Riccati residual "
            f"{np.abs(residual).max():.2e}, cond {np.linalg.cond(G):.2e})"
        )
    if np.abs(E).max() >= 1.0:
        raise ControlDesignError(
            f"the LQR design at u = {u:g} does not stabilize the model (closed-loop |z| = {np.abs(E).max():.6f})"
        )
    return LQRDesign(K, P, E, u, dt)


def design_continuous_lqr(model: LinearModel) -> LQRDesign:
    """Continuous LQR (``control.lqr``) on ``x' = A x + B tau`` with the weights ``Q, R`` (for analysis)."""
    c, u = model.continuous, model.flow_speed
    if model.n_states != c.A.shape[0]:
        raise ControlDesignError(
            "the continuous LQR is designed on the structure alone: the env has actuator "
            "dynamics or delays; use the discrete LQRController"
        )
    _check_stabilizable(c.A, c.B, u, discrete=False)
    try:
        K, P, E = control.lqr(c.A, c.B, model.Q, model.R)
    except Exception as exc:
        raise ControlDesignError(f"the continuous Riccati equation has no solution at u = {u:g}: {exc}") from exc
    E = np.asarray(E, dtype=complex)
    if E.real.max() >= 0:
        raise ControlDesignError(f"the continuous LQR design at u = {u:g} does not stabilize the model")
    return LQRDesign(np.asarray(K, dtype=float), np.asarray(P, dtype=float), E, u, None)


def design_model(env: Any, flow_speed: float | None, scheduled: str = "") -> LinearModel:
    """The env's *nominal* linear plant at ``flow_speed`` (its own kernel when there is one).

    ``flow_speed=None``: the env's fixed flow speed; an env that draws its speed per episode is then
    an error, naming the ``scheduled`` counterpart of the design if there is one.
    """
    config = env_config(env)
    if flow_speed is None:
        if config.sampled:
            raise InvalidParameterError(
                "the env draws its flow speed per episode: give flow_speed="
                + (f", or use {scheduled} for gain scheduling" if scheduled else "")
            )
        flow_speed = config.flow_speed[0]
    kernel = getattr(getattr(env, "unwrapped", env), "kernel", None)
    if not isinstance(kernel, Kernel):
        kernel = Kernel(config)
    return kernel.linear_model(float(check_flow_speed(flow_speed, "flow_speed")))


def check_state_observed(model: LinearModel) -> None:
    """State feedback reads the plant's state ``z`` from the observation: its first channels must be ``z``."""
    nz = model.n_states
    C = model.C
    if C.shape[0] < nz or not np.array_equal(C[:nz], np.eye(nz)):
        raise ControlDesignError(
            f"state feedback needs the plant's whole state {list(model.state_names)} at the start of the "
            f"observation, which has {list(model.output_names)}: observe the applied torques "
            "(observe_actuator=True) for an actuator lag, or use LQGController (a Kalman filter) for delays and "
            "sensors"
        )


def state_or_actuator_states(model: LinearModel, config: EnvConfig) -> ActuatorStates | None:
    """How a state feedback gets ``z``: ``None`` when the observation starts with it; else, when it starts
    with the structural state ``x`` and the rest of ``z`` are actuator states (a lag, a delay), the
    :class:`~agents.controllers.base.ActuatorStates` that compute them from the commands sent.

    Raises :class:`~flutter_env.errors.ControlDesignError` (naming what is missing) otherwise: sensors instead
    of the state, an actuator fault.
    """
    nz = model.n_states
    C = model.C
    if C.shape[0] >= nz and np.array_equal(C[:nz], np.eye(nz)):
        return None
    x_observed = C.shape[0] >= N_STATE and np.array_equal(C[:N_STATE], np.eye(N_STATE, nz))
    if not x_observed or config.actuator is None:
        check_state_observed(model)  # raises, naming what is missing
    return ActuatorStates(model, config)


class LQRController(StateFeedback):
    """Fixed-gain discrete LQR designed at one flow speed on the environment's own model.

    Attributes
    ----------
    K, P:
        Gain (n, nz), torque units, and Riccati solution (nz, nz).
    closed_loop_eigenvalues:
        Eigenvalues ``z`` of ``Ad - Bd K`` at the design speed.
    design_speed:
        The flow speed the gain was designed at.
    """

    def __init__(self, design: LQRDesign, config: EnvConfig, actuator: ActuatorStates | None = None) -> None:
        super().__init__(config, actuator)
        self.design = design
        self.K = design.K
        self.P = design.P
        self.closed_loop_eigenvalues = design.closed_loop_eigenvalues
        self.design_speed = design.flow_speed

    @classmethod
    def from_env(cls, env: Any, flow_speed: float | None = None) -> LQRController:
        """Design on ``env``'s own zero-order-hold model at its current (or the given) flow speed.

        ``env`` may be the Gymnasium env (wrapped or not), the native vector env or
        an SB3 VecEnv of it. With a known actuator model whose states the observation leaves out (a lag,
        a delay), the controller computes them from its own commands
        (:func:`state_or_actuator_states`): the LQR on the whole plant.
        """
        config = env_config(env)
        model = design_model(env, flow_speed, "ScheduledLQRController")
        return cls(cls._design(model), config, state_or_actuator_states(model, config))

    @staticmethod
    def _design(model: LinearModel) -> LQRDesign:
        return design_dlqr(model)

    def gain(self, u: float | None = None) -> FloatArray:
        """The gain (the same at every speed)."""
        return self.K

    def cost(self, x0: ArrayLike) -> float:
        """``z0' P z0``: the optimal (unsaturated) episode cost from the state ``x0`` (the rest of ``z`` zero)."""
        x = np.asarray(x0, dtype=float)
        z = np.zeros(self.P.shape[0])
        z[: x.size] = x
        return float(z @ self.P @ z)

    def expected_cost(self, init_scale: float | None = None) -> float:
        """``E[x0' P x0]`` over the env's initial distribution: ``init_scale_rms^2 trace(P[:4, :4])``."""
        s = self.config.init_scale_rms if init_scale is None else float(init_scale)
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


def require_observed_speed(config: EnvConfig) -> None:
    """A scheduled design reads the flow speed from the observation's last entry."""
    if not config.observe_flow_speed:
        raise InvalidParameterError(
            "gain scheduling reads the flow speed from the observation: make the env with "
            "observe_flow_speed=True (the default when flow_speed is a range)"
        )


def increasing_speeds(speeds: Sequence[float]) -> FloatArray:
    """The design speeds of a schedule: at least two, increasing."""
    grid = np.asarray(speeds, dtype=float)
    if grid.size < 2 or np.any(np.diff(grid) <= 0):
        raise InvalidParameterError("speeds must be at least two increasing flow speeds")
    return grid


def design_speeds(config: EnvConfig, speeds: Sequence[float] | int) -> FloatArray:
    """``speeds`` (validated), or that many speeds spanning the env's flow-speed range."""
    if isinstance(speeds, (int, np.integer)) and not isinstance(speeds, bool):
        n = integer("speeds", speeds, low=2)
        lo, hi = config.flow_speed
        if hi <= lo:
            raise InvalidParameterError("give the design speeds: the env's flow speed is fixed")
        return np.linspace(lo, hi, n)
    return increasing_speeds(check_flow_speed(np.asarray(speeds, dtype=float), "speeds"))


class ScheduledLQRController(StateFeedback):
    """Discrete LQR gains designed on a grid of flow speeds, interpolated by the observed speed.

    The speed is read from the observation (the env needs ``observe_flow_speed``);
    outside the grid the nearest end's gain is used.
    """

    def __init__(self, designs: Sequence[LQRDesign], config: EnvConfig, actuator: ActuatorStates | None = None) -> None:
        super().__init__(config, actuator)
        require_observed_speed(config)
        self.designs = list(designs)
        self.speeds = increasing_speeds([d.flow_speed for d in self.designs])
        self.gains_grid = np.stack([d.K for d in self.designs])  # (n_u, n, 8)

    @classmethod
    def from_env(cls, env: Any, speeds: Sequence[float] | int = 21) -> ScheduledLQRController:
        """Design at ``speeds`` (or that many speeds spanning the env's flow-speed range)."""
        config = env_config(env)
        models = [design_model(env, float(u)) for u in design_speeds(config, speeds)]
        actuator = state_or_actuator_states(models[0], config)  # (the actuator rows do not depend on u)
        return cls([design_dlqr(m) for m in models], config, actuator)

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

    def gains(self, obs: FloatArray) -> FloatArray:
        u = np.atleast_1d(obs[..., -1])  # the observed flow speed is the last entry
        K = self._interpolate(u)
        return K if obs.ndim == 2 else K[0]


def rms_initial_torque(controller: LQRController, init_scale: float | None = None) -> FloatArray:
    """RMS of ``-K x0`` per actuator over the initial distribution (angles ``N(0, s^2)``, rates 0)."""
    s = controller.config.init_scale_rms if init_scale is None else float(init_scale)
    Kq = controller.K[:, :4]
    return s * np.sqrt(np.sum(Kq * Kq, axis=1))


def damping_table(eigenvalues: ArrayLike, dt: float | None) -> list[dict[str, float]]:
    """Eigenvalue, continuous equivalent ``s = log(z) / dt``, ``wn`` and ``zeta`` (python-control's ``damp``)."""
    out = []
    for z in np.asarray(eigenvalues, dtype=complex):
        if dt is not None and z == 0:  # a delay or held state: an infinitely fast, critically damped pole
            out.append({"re": 0.0, "im": 0.0, "abs": 0.0, "s_re": -math.inf, "s_im": 0.0, "wn": math.inf, "zeta": 1.0})
            continue
        s = complex(np.log(z) / dt) if dt is not None else complex(z)
        wn = abs(s)
        out.append(
            {
                "re": float(z.real),
                "im": float(z.imag),
                "abs": float(abs(z)),
                "s_re": s.real,
                "s_im": s.imag,
                "wn": wn,
                "zeta": -s.real / wn if wn > 0 else math.nan,
            }
        )
    return out
