r"""LQG: a steady-state Kalman filter on the environment's own model, and the LQR gain on its estimate.

The plant is :class:`~flutter_env.plant.linear.LinearModel`, the exact discrete model the
environment steps (``env.unwrapped.linear_model()``, the nominal wing), with the
observation taken *before* the action:

.. math::

    z_{k+1} = A_d z_k + B_d \tau_k + G_d w_k, \qquad y_k = C z_k + v_k, \quad v_k \sim N(0, \operatorname{diag}
    \sigma^2),

``z`` the structural state with the actuator, held and delay states, ``tau`` the commanded
torque, ``sigma`` the env's ``obs_noise``. An observed flow speed is not part of ``C``: that
entry is dropped from the observation.

The filter's model (the *augmented* state ``za``)
-------------------------------------------------
- Dryden turbulence (``gust={"type": "dryden", ...}``): ``za = [z; g]`` with the turbulence
  filter of :attr:`LinearModel.dryden <flutter_env.plant.linear.LinearModel>`,
  ``g_{k+1} = Phi g_k + L eta_k`` and ``w_k = c . g_k``, so that
  ``A_a = [[A_d, G_d c], [0, Phi]]``, ``B_a = [B_d; 0]``, ``C_a = [C, 0]``; its process noise is
  the exact one, ``L L'`` on ``g``;
- no gust or a 1-cosine gust: ``za = z``. A 1-cosine gust is a pulse of unknown start, not a
  stationary process: the filter models it as white ``w`` with the standard deviation
  ``A_max / 2`` (half the largest amplitude the env draws), i.e. ``sigma_w^2 G_d G_d'``.

In every case the filter adds a *model-error allowance*: an unknown torque-shaped force held
over each step, ``sigma_f^2 B_a B_a'`` (``force_noise = sigma_f`` in torque units, default
:data:`FORCE_NOISE` = 0.005). The wing's parameter spreads act exactly like this (a stiffness
or damping error is a generalized force ``dK q + dC q'`` in the directions of the torques
when every coordinate is actuated), and without it the filter would trust the nominal model
for ever. It is the filter's tuning knob; 0.005 gave the least expected episode cost (no
saturation, :meth:`LQGController.expected_cost`) at 2 u_f both on the default accelerometers
with ``obs_noise = 0.01`` (0.067; 0.082 at 0.001, 0.13 at 0.02, 0.91 at 0.1) and on the
noisy whole state (0.027; 0.034 at 0.001, 0.036 at 0.02). Accelerometers do not see slow
motion (a quasi-static displacement has no acceleration): the filter's slowest poles
(``|z|`` about 0.996 there) sit near the double zeros at ``z = 1`` of the force-to-acceleration
transfer, and the estimation error's transient is most of the LQG's episode cost.

Two regularizations keep the Riccati equation regular, both far below the noise that
matters: every state of the model gets the process noise ``(delta^2 max diag W) I`` with
:data:`STATE_FLOOR` ``delta = 1e-3`` (so that no direction is believed known exactly), and a
channel without measurement noise gets the variance ``eps^2 (C_a W C_a')_ii`` with
:data:`NOISE_FLOOR` ``eps = 1e-9``, a noise ``1e-9`` times what one step of process noise moves that
channel. The measurement noise is otherwise ``V = diag(obs_noise^2)``. With the whole state
measured and no noise the gain is then ``M = I`` to ~1e-11: the estimate *is* the observation
and LQG acts as the LQR.

Gains
-----
``P_f``, the a-priori error covariance, solves the filter Riccati equation (``control.dlqe``);
the measurement update uses ``M = P_f C_a' (C_a P_f C_a' + V)^{-1}`` (the *current* estimator,
so the estimate at step ``k`` uses ``y_k``)::

    zh_{k|k}   = zh_{k|k-1} + M (y_k - C_a zh_{k|k-1})
    tau_k      = -K zh_{k|k}
    zh_{k+1|k} = A_a zh_{k|k} + B_a tau_applied_k

``K`` and ``P`` are the discrete LQR on ``(A_a, B_a)`` with the reward's weights ``Q dt, R dt``
(zero on everything but the structural state): without turbulence exactly
:class:`~agents.controllers.lqr.LQRController`'s gain on ``z``; with Dryden turbulence it adds
the optimal feedforward of the estimated gust states. The time update feeds the torque the env
applies, ``max_torque * float32(clip(action))``, so a saturated command does not wind the filter up.
The rate limit is a nonlinearity the filter does not model (the MPC respects it by constraint).

``transient=True`` (:func:`design_kalman`, :meth:`LQGController.from_env`) replaces the constant
``M`` by the Kalman gains of the Riccati recursion started from the known initial distribution,
``P_0 = X0`` (the a-priori covariance of the first step; the angles of variance
``init_scale_rms^2``), ``M_k = P_k C_a' (C_a P_k C_a' + V)^{-1}``,
``P_{k+1} = A_a (I - M_k C_a) P_k A_a' + W``, each row counting its own steps since its episode
started, until they reach the steady ``M`` (to 1e-9 of its largest entry; then ``M``). It is
the optimal linear estimator over an episode that starts from that distribution; its large early gains let
more measurement noise into the estimate while ``P_k`` decays (slowly where the model's process
noise is small), so it trades a lower episode cost for a higher noise floor later on.

Episodes
--------
The controller keeps one filter state per observation row. ``episode_start`` (a bool array,
as Stable-Baselines3 passes it) restarts those rows from the prior mean ``0`` before their
observation is used; :meth:`LQGController.reset` restarts all. With the env's native vector
env (``AutoresetMode.NEXT_STEP``) the rows to restart at a ``predict`` are the ones the step
before it reset (those that ended the step before that)::

    obs, _ = envs.reset(seed=0); lqg.reset(); restarted = np.ones(n, bool); ended = ~restarted
    while ...:
        action, _ = lqg.predict(obs, episode_start=restarted)
        obs, r, term, trunc, info = envs.step(action)
        restarted, ended = ended, term | trunc

A batch of another size than the last one restarts every row.

Its loop
--------
:meth:`LQGController.state_space` gives the controller as a discrete state space
(:class:`~agents.controllers.margins.LinearFeedback`); its margins, closed-loop flutter speed
and stability probability are in :mod:`agents.controllers.margins`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.controllers.base import env_config, episode_starts
from agents.controllers.lqr import (
    design_dlqr,
    design_model,
    design_speeds,
    increasing_speeds,
    require_observed_speed,
)
from agents.controllers.margins import LinearFeedback
from agents.types import BoolArray, ComplexArray, FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.gusts import OneMinusCosineGust
from flutter_env.plant.linear import LinearModel
from flutter_env.validate import integer, real

__all__ = [
    "FORCE_NOISE",
    "NOISE_FLOOR",
    "STATE_FLOOR",
    "AugmentedModel",
    "FilterRows",
    "KalmanDesign",
    "LQGController",
    "ScheduledLQGController",
    "applied_torque",
    "augment",
    "design_augmented_lqr",
    "design_kalman",
    "observation_rows",
]

#: Default model-error allowance of the filter: std of an unknown torque held over each step (torque units).
FORCE_NOISE = 0.005
#: Relative noise floor of a channel without measurement noise (see the module docstring).
NOISE_FLOOR = 1e-9
#: Relative process-noise floor on every state of the filter's model (see the module docstring).
STATE_FLOOR = 1e-3


# ----------------------------------------------------------------------------------------------
# The filter's model
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentedModel:
    """The plant with the turbulence filter's states: ``za_{k+1} = A za + B tau + G eta``, ``y = C za + v``.

    Attributes
    ----------
    A, B, C:
        (na, na), (na, n), (p, na).
    G:
        (na, q) the *true* process-noise input (the Dryden filter's ``L`` on ``g``; ``q = 0``
        without turbulence), ``eta ~ N(0, I)``.
    Q, R:
        The reward's weights times ``dt`` on ``za`` (zero but on ``x``) and on the torques.
    X0:
        (na, na) second moments of the initial state: ``init_scale_rms^2`` on the angles, the
        stationary Dryden covariance ``L0 L0'`` on ``g``.
    n_plant:
        Length of ``z`` (the first ``n_plant`` entries of ``za``).
    state_names, output_names, input_names:
        Names of ``za``, ``y``, ``tau``.
    model:
        The :class:`LinearModel` it augments.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    G: FloatArray
    Q: FloatArray
    R: FloatArray
    X0: FloatArray
    n_plant: int
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    model: LinearModel = field(repr=False)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def flow_speed(self) -> float:
        return self.model.flow_speed

    @property
    def dt(self) -> float:
        return self.model.dt


def augment(model: LinearModel, init_scale_rms: float = 0.0) -> AugmentedModel:
    """The filter's model of ``model``: ``[z; g]`` with Dryden turbulence, ``z`` otherwise (module docstring)."""
    d = model.discrete
    nz, n = d.Bd.shape
    dr = model.dryden if model.gust == "dryden" else None
    ng = 0 if dr is None else 2
    na = nz + ng
    A = np.zeros((na, na))
    A[:nz, :nz] = d.Ad
    B = np.zeros((na, n))
    B[:nz] = d.Bd
    C = np.zeros((model.C.shape[0], na))
    C[:, :nz] = model.C
    G = np.zeros((na, ng))
    X0 = np.zeros((na, na))
    X0[:4, :4] = init_scale_rms**2 * np.eye(4)
    if dr is not None:
        A[:nz, nz:] = d.Gd @ dr.c[None, :]
        A[nz:, nz:] = dr.Phi
        G[nz:] = dr.L
        X0[nz:, nz:] = dr.L0 @ dr.L0.T
    Q = np.zeros((na, na))
    Q[:nz, :nz] = model.Q * model.dt
    names = tuple(model.state_names) + (("gust_g1", "gust_g2") if ng else ())
    return AugmentedModel(
        A,
        B,
        C,
        G,
        Q,
        np.asarray(model.R, dtype=float) * model.dt,
        X0,
        nz,
        names,
        tuple(model.output_names),
        tuple(model.input_names),
        model,
    )


def _pbh_defect(A: FloatArray, B: FloatArray) -> complex | None:
    """An eigenvalue of ``A`` on or outside the unit circle whose mode ``B`` cannot reach (PBH), or ``None``."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - 1e-12:
            continue
        s = np.linalg.svd(np.hstack([lam * np.eye(n) - A, B.astype(complex)]), compute_uv=False)
        if s[-1] <= 1e-9 * max(1.0, s[0]):
            return complex(lam)
    return None


def design_augmented_lqr(am: AugmentedModel) -> tuple[FloatArray, FloatArray, ComplexArray]:
    """``(K, P, eig(A - B K))``: the discrete LQR on the augmented model for ``Q dt, R dt``.

    Without turbulence this is :func:`~agents.controllers.lqr.design_dlqr` itself (the LQR's
    very gain); with it, ``control.dlqr`` on ``(A_a, B_a)`` (the gust states are stable and
    unreachable, which the Riccati equation allows).
    """
    model = am.model
    u = am.flow_speed
    if am.n_states == am.n_plant:
        design = design_dlqr(model)
        return design.K, design.P, design.closed_loop_eigenvalues
    bad = _pbh_defect(am.A, am.B)
    if bad is not None:
        raise ControlDesignError(
            f"the model at flow speed u = {u:g} is not stabilizable with these actuators: "
            f"the mode with eigenvalue {bad:.6g} cannot be reached by the torques"
        )
    try:
        K, P, E = control.dlqr(am.A, am.B, am.Q, am.R)
    except Exception as exc:  # python-control raises several types for a failed Riccati solve
        raise ControlDesignError(f"the discrete Riccati equation has no solution at u = {u:g}: {exc}") from exc
    E = np.asarray(E, dtype=complex)
    if np.abs(E).max() >= 1.0:
        raise ControlDesignError(
            f"the LQR design at u = {u:g} does not stabilize the model (closed-loop |z| = {np.abs(E).max():.6f})"
        )
    return np.asarray(K, dtype=float), np.asarray(P, dtype=float), E


@dataclass(frozen=True)
class KalmanDesign:
    """A steady-state Kalman filter (current-estimator form) on an :class:`AugmentedModel`.

    Attributes
    ----------
    W, V:
        The design's process-noise (na, na) and measurement-noise (p, p) covariances (module docstring).
    P:
        (na, na) a-priori error covariance, the filter Riccati solution (``control.dlqe``).
    M:
        (na, p) measurement-update gain ``P C' (C P C' + V)^{-1}``.
    eigenvalues:
        (na,) estimator poles ``eig(A - A M C)``.
    force_noise, gust_noise:
        ``sigma_f`` (torque units) and the white-gust standard deviation of a 1-cosine gust (0 otherwise).
    gains:
        ``None`` (the steady filter), or with ``transient=True`` the gains ``M_k`` (K, na, p) of the
        first ``K`` steps of an episode (module docstring), ``M`` after them.
    """

    model: AugmentedModel
    W: FloatArray
    V: FloatArray
    P: FloatArray
    M: FloatArray
    eigenvalues: ComplexArray
    force_noise: float
    gust_noise: float
    gains: FloatArray | None = None

    def gain(self, k: int) -> FloatArray:
        """The measurement-update gain of step ``k`` of an episode (``M`` for the steady filter)."""
        if self.gains is None or k >= len(self.gains):
            return self.M
        return self.gains[k]


def _gust_noise(config: EnvConfig | None, model: LinearModel) -> float:
    if model.gust != "1-cosine" or config is None or not isinstance(config.gust, OneMinusCosineGust):
        return 0.0
    lo, hi = config.gust._bounds()[0]
    return 0.5 * max(abs(lo), abs(hi))


#: The most steps of transient Kalman gains (:func:`design_kalman`); the steady gain after them.
MAX_TRANSIENT_STEPS = 100_000


def design_kalman(
    am: AugmentedModel,
    *,
    force_noise: float = FORCE_NOISE,
    gust_noise: float = 0.0,
    sensors: Sequence[str] | None = None,
    transient: bool = False,
) -> KalmanDesign:
    """The filter of the module docstring on ``am``; ``sensors`` names the channels in error messages;
    ``transient``: the time-varying gains from the initial covariance ``am.X0`` (module docstring)."""
    sf = real("force_noise", force_noise, low=0.0, what="torque units")
    sw = real("gust_noise", gust_noise, low=0.0, what="nondimensional gust speed")
    A, B, C = am.A, am.B, am.C
    names = list(sensors) if sensors is not None else list(am.output_names)
    bad = _pbh_defect(A.T, C.T)
    if bad is not None:
        raise ControlDesignError(
            f"the model at flow speed u = {am.flow_speed:g} is not detectable from the sensors {names}: the mode "
            f"with eigenvalue {bad:.6g} is seen by none of them"
        )
    Gd = np.zeros((am.n_states, 1))
    Gd[: am.n_plant] = am.model.discrete.Gd
    W = am.G @ am.G.T + sf * sf * (B @ B.T) + sw * sw * (Gd @ Gd.T)
    if not np.any(W):
        raise ControlDesignError(
            "the filter has no process noise (force_noise = 0 and no gust): its gain would "
            "ignore the measurements; give force_noise > 0"
        )
    W = 0.5 * (W + W.T) + (STATE_FLOOR**2 * float(np.diag(W).max())) * np.eye(am.n_states)
    sigma = np.asarray(am.model.noise_std, dtype=float)
    floor = NOISE_FLOOR**2 * np.maximum(np.diag(C @ W @ C.T), 1e-300)
    V = np.diag(np.where(sigma > 0, sigma * sigma, floor))
    P = None
    for method in ("slycot", "scipy"):  # SLICOT first; scipy's solver where its reordering fails
        try:
            _, P, _ = control.dlqe(A, np.eye(am.n_states), C, W, V, method=method)
            break
        except Exception as exc:  # python-control and slycot raise several types
            error = exc
    if P is None:
        raise ControlDesignError(
            f"the filter Riccati equation has no solution at u = {am.flow_speed:g} for the sensors {names}: {error}"
        ) from error
    P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
    S = C @ P @ C.T + V
    M = np.linalg.solve(S, C @ P).T
    E = np.linalg.eigvals(A - A @ M @ C)
    if not np.all(np.isfinite(M)) or np.abs(E).max() >= 1.0:
        raise ControlDesignError(
            f"the Kalman filter at u = {am.flow_speed:g} for the sensors {names} is not "
            f"stable (estimator |z| = {np.abs(E).max():.6f})"
        )
    gains = _transient_gains(am, W, V, M) if transient else None
    return KalmanDesign(am, W, V, P, M, E, sf, sw, gains)


def _transient_gains(am: AugmentedModel, W: FloatArray, V: FloatArray, M_steady: FloatArray) -> FloatArray:
    """``M_k`` of the Riccati recursion from ``P_0 = X0`` until it reaches ``M_steady`` (module docstring)."""
    A, C = am.A, am.C
    eye = np.eye(am.n_states)
    P = 0.5 * (am.X0 + am.X0.T)
    tol = 1e-9 * float(np.abs(M_steady).max())
    out = []
    for _ in range(MAX_TRANSIENT_STEPS):
        S = C @ P @ C.T + V
        M = np.linalg.solve(S, C @ P).T
        if float(np.abs(M - M_steady).max()) <= tol:
            break
        out.append(M)
        F = eye - M @ C
        P = A @ (F @ P @ F.T + M @ V @ M.T) @ A.T + W  # (the Joseph form of the update: P stays symmetric PSD)
        P = 0.5 * (P + P.T)
    return np.array(out).reshape(len(out), *M_steady.shape)


# ----------------------------------------------------------------------------------------------
# One internal state per observation row
# ----------------------------------------------------------------------------------------------


def observation_rows(observation: ArrayLike, obs_dim: int, p: int) -> tuple[FloatArray, bool]:
    """``(Y (k, p), single)``: the plant channels of one observation or a batch (the observed speed dropped)."""
    obs = np.asarray(observation, dtype=float)
    if obs.ndim not in (1, 2) or obs.shape[-1] != obs_dim:
        raise InvalidParameterError(f"observation must have shape ({obs_dim},) or (n_envs, {obs_dim}), got {obs.shape}")
    Y = obs.reshape(-1, obs_dim)[:, :p]
    return Y, obs.ndim == 1


def restart_rows(state: FloatArray | None, k: int, n: int, starts: BoolArray) -> FloatArray:
    """A controller's per-row state (k, n): zeros for a new batch size, else the ``starts`` rows zeroed."""
    if state is None or state.shape[0] != k:
        return np.zeros((k, n))
    if starts.any():
        state[starts] = 0.0
    return state


class FilterRows:
    """The Kalman filter's state for each observation row: ``prior`` (k, na) and the last ``posterior``."""

    def __init__(self, design: KalmanDesign) -> None:
        self.design = design
        am = design.model
        self._A_T = np.ascontiguousarray(am.A.T)
        self._B_T = np.ascontiguousarray(am.B.T)
        self._C_T = np.ascontiguousarray(am.C.T)
        self._M_T = np.ascontiguousarray(design.M.T)
        # transient gains (k, p, na) and the steady one last, indexed by each row's step in its episode
        self._gains_T = (
            None
            if design.gains is None
            else np.ascontiguousarray(np.concatenate([design.gains, design.M[None]]).transpose(0, 2, 1))
        )
        self.prior: FloatArray | None = None
        self.posterior: FloatArray | None = None
        self.steps: NDArray[np.int64] | None = None  # each row's steps since its episode started

    def reset(self) -> None:
        self.prior = self.posterior = None
        self.steps = None

    def correct(self, Y: FloatArray, starts: BoolArray) -> FloatArray:
        """The measurement update of every row (rows ``starts`` and all rows of a new batch size from the prior 0)."""
        k = Y.shape[0]
        prior = self.prior = restart_rows(self.prior, k, self._A_T.shape[0], starts)
        innovation = Y - prior @ self._C_T
        if self._gains_T is None:
            self.posterior = prior + innovation @ self._M_T
            return self.posterior
        if self.steps is None or self.steps.shape[0] != k:
            self.steps = np.zeros(k, dtype=np.int64)
        self.steps[starts] = 0
        gains = self._gains_T[np.minimum(self.steps, len(self._gains_T) - 1)]
        self.posterior = prior + np.einsum("rp,rpa->ra", innovation, gains)
        self.steps += 1
        return self.posterior

    def advance(self, torque: FloatArray) -> None:
        """The time update with the applied torques (k, n)."""
        assert self.posterior is not None
        self.prior = self.posterior @ self._A_T + torque @ self._B_T


def applied_torque(action: np.ndarray, max_torque: FloatArray) -> FloatArray:
    """The torque the env applies for a float32 action in [-1, 1]: ``max_torque * float64(action)``."""
    return np.asarray(action, dtype=np.float64) * max_torque


# ----------------------------------------------------------------------------------------------
# LQG
# ----------------------------------------------------------------------------------------------


def _propagated_sums(
    Phi: FloatArray, noise: FloatArray, weights: tuple[FloatArray, FloatArray], X0: FloatArray, steps: int
) -> tuple[float, float, FloatArray]:
    """``(sum_k tr(W1 X_k), sum_k tr(W2 X_k), X_steps)`` over ``k < steps`` of ``X_{k+1} = Phi X_k Phi' + noise``.

    By doubling: a block of ``m`` steps is ``(Phi^m, N_m, S_m, c_m)`` with ``X_m = Phi^m X_0 Phi^m' + N_m`` and
    ``sum_{k<m} tr(W X_k) = tr(X_0 S_m) + c_m``; blocks ``a`` then ``b`` compose as ``Phi_b Phi_a``,
    ``Phi_b N_a Phi_b' + N_b``, ``S_a + Phi_a' S_b Phi_a``, ``c_a + c_b + tr(N_a S_b)``. The same sums as the
    step-by-step recursion to rounding, in ``~2 log2(steps)`` compositions (a loop of 400 states over 1000
    steps: ~20 instead of 1000 products of its size).
    """

    def compose(a: tuple[Any, ...], b: tuple[Any, ...]) -> tuple[Any, ...]:
        Pa, Na, Sa, ca = a
        Pb, Nb, Sb, cb = b
        return (
            Pb @ Pa,
            Pb @ Na @ Pb.T + Nb,
            [sa + Pa.T @ sb @ Pa for sa, sb in zip(Sa, Sb, strict=True)],
            [x + y + float(np.sum(Na * sb)) for x, y, sb in zip(ca, cb, Sb, strict=True)],
        )

    block: tuple[Any, ...] = (Phi, noise, [w.copy() for w in weights], [0.0, 0.0])  # one step
    acc: tuple[Any, ...] | None = None
    m = int(steps)
    while m:
        if m & 1:
            acc = block if acc is None else compose(acc, block)
        m >>= 1
        if m:
            block = compose(block, block)
    assert acc is not None
    Pm, Nm, Sm, cm = acc
    sums = [float(np.sum(X0 * S)) + c for S, c in zip(Sm, cm, strict=True)]
    return sums[0], sums[1], Pm @ X0 @ Pm.T + Nm


class LQGController:
    """Steady-state Kalman filter plus LQR on the env's own model (module docstring); SB3 predictor protocol.

    Attributes
    ----------
    K, P:
        LQR gain (n, na) in torque units (``tau = -K zh``) and Riccati solution (na, na) on the
        filter's state (``z``, and ``g`` with Dryden turbulence).
    kalman:
        The :class:`KalmanDesign` (``M``, ``P``, ``W``, ``V``, estimator poles).
    regulator_eigenvalues, estimator_eigenvalues:
        ``eig(A - B K)`` and ``eig(A - A M C)``: together the closed loop's eigenvalues (separation).
    design_speed, dt, max_torque, config:
        Of the design and its env.
    """

    def __init__(
        self, kalman: KalmanDesign, K: FloatArray, P: FloatArray, regulator_eigenvalues: ComplexArray, config: EnvConfig
    ) -> None:
        self.kalman = kalman
        self.model = kalman.model
        self.K = K
        self.P = P
        self.regulator_eigenvalues = regulator_eigenvalues
        self.estimator_eigenvalues = kalman.eigenvalues
        self.config = config
        self.design_speed = self.model.flow_speed
        self.dt = config.dt
        self.actuated = config.actuated
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        self._obs_dim = config.obs_dim
        self._p = self.model.C.shape[0]
        self._K_T = np.ascontiguousarray(K.T)
        self.rows = FilterRows(kalman)
        self._single = False

    @classmethod
    def from_env(
        cls,
        env: Any,
        flow_speed: float | None = None,
        *,
        force_noise: float = FORCE_NOISE,
        gust_noise: float | None = None,
        transient: bool = False,
    ) -> LQGController:
        """Design on ``env``'s nominal model at its (or the given) flow speed.

        ``force_noise``: the filter's model-error allowance ``sigma_f`` (torque units, >= 0);
        ``gust_noise``: the white-gust std for a 1-cosine gust (default ``A_max / 2``);
        ``transient``: the time-varying Kalman gains from the initial distribution (module docstring).
        """
        config = env_config(env)
        model = design_model(env, flow_speed, "ScheduledLQGController")
        am = augment(model, config.init_scale_rms)
        try:
            K, P, E = design_augmented_lqr(am)
        except ControlDesignError as exc:
            raise ControlDesignError(
                f"{exc} (actuators {list(config.actuated)}, sensors {list(config.channel_names)})"
            ) from exc
        sw = _gust_noise(config, model) if gust_noise is None else gust_noise
        kalman = design_kalman(
            am, force_noise=force_noise, gust_noise=sw, sensors=config.channel_names, transient=bool(transient)
        )
        return cls(kalman, K, P, E, config)

    # --- the SB3 protocol -------------------------------------------------------------------------
    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions ``clip(-K zh / max_torque, -1, 1)`` (float32) from the filtered estimate; ``state``
        is returned unchanged (the filter's state is kept here, one per row)."""
        Y, single = observation_rows(observation, self._obs_dim, self._p)
        post = self.rows.correct(Y, episode_starts(episode_start, Y.shape[0]))
        torque = -(post @ self._K_T)
        action = np.clip(torque / self.max_torque, -1.0, 1.0).astype(np.float32)
        self.rows.advance(applied_torque(action, self.max_torque))
        self._single = single
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Forget every row's estimate (the next observation starts from the prior mean 0)."""
        self.rows.reset()

    def applied(self, action: ArrayLike) -> None:
        """Tell the filter that the plant received ``action`` (normalized, one row per row of the last
        ``predict``) instead of the action that ``predict`` returned: its prediction of the next state is
        made again with that torque. For a controller that labels another controller's episodes (DAgger)."""
        if self.rows.posterior is None:
            raise InvalidParameterError("applied() needs a predict() first")
        A = np.asarray(action, dtype=float).reshape(self.rows.posterior.shape[0], self.max_torque.size)
        self.rows.advance(applied_torque(np.clip(A, -1.0, 1.0), self.max_torque))

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]

    @property
    def estimate(self) -> FloatArray | None:
        """The filtered estimate ``zh_{k|k}`` of the last ``predict``: (na,) for one observation, (k, na) for a
        batch (names in ``estimate_names``); ``None`` before the first."""
        post = self.rows.posterior
        if post is None:
            return None
        return post[0].copy() if self._single else post.copy()

    @property
    def estimate_names(self) -> tuple[str, ...]:
        return self.model.state_names

    # --- linear analysis -------------------------------------------------------------------------
    def state_space(self) -> LinearFeedback:
        """The controller as a discrete state space from the channels ``y`` to the torques (no saturation).

        State ``s_k = zh_{k|k-1}``; with ``F = I - M C`` and ``Acl = A - B K``:
        ``s+ = Acl F s + Acl M y``, ``tau = -K F s - K M y``.
        """
        am, M = self.model, self.kalman.M
        F = np.eye(am.n_states) - M @ am.C
        Acl = am.A - am.B @ self.K
        return LinearFeedback(Acl @ F, Acl @ M, -self.K @ F, -self.K @ M, self.dt, am.output_names, am.input_names)

    def expected_cost(self, steps: int | None = None) -> float:
        """Expected episode cost ``E[sum_k dt (x'Qx + tau'R tau)]`` of the linear loop (no saturation, no failure).

        Exact for ``steps`` (default: the env's episode, ``max_episode_steps()``) by propagating the joint
        covariance of the plant and the filter from the initial distribution (angles of variance
        ``init_scale_rms^2``, the Dryden state stationary, the filter at its prior mean 0) under the env's
        *true* noise: the measurement noise ``obs_noise`` and the Dryden turbulence (the filter's design
        allowances are not noise the env makes). A 1-cosine gust is not covered (an error).
        Equivalently (:meth:`cost_terms`)::

            E[J_T] = tr(P X0) - tr(P X_T) + T tr(P W) + sum_k tr(K' S K Z_k)

        ``P`` the LQR Riccati solution, ``S = R dt + B'PB``, ``W`` the true process noise,
        ``X_k`` the second moments of the state and ``Z_k`` those of the filtered error ``za - zh_{k|k}``.
        """
        return self.cost_terms(steps)["total"]

    def cost_terms(self, steps: int | None = None) -> dict[str, float]:
        """The parts of :meth:`expected_cost` and the stationary per-step cost (see there).

        Keys: ``total`` (by propagation), ``initial`` ``tr(P X0)``, ``final`` ``tr(P X_T)``,
        ``process`` ``T tr(P W)``, ``estimation`` ``sum_k tr(K'SK Z_k)``, ``riccati_total`` (their sum,
        equal to ``total``), ``stationary_per_step`` ``tr(P W) + tr(K'SK Z_inf)`` and ``steps``.
        """
        if isinstance(self.config.gust, OneMinusCosineGust):
            raise InvalidParameterError("expected_cost covers gust=None or Dryden turbulence, not a 1-cosine gust")
        T = self.config.max_episode_steps() if steps is None else integer("steps", steps, low=1)
        am, K, kalman = self.model, self.K, self.kalman
        na = am.n_states
        sigma = np.asarray(am.model.noise_std, dtype=float)
        Vt = np.diag(sigma * sigma)
        Wt = am.G @ am.G.T
        S = am.R + am.B.T @ self.P @ am.B
        KSK = K.T @ S @ K
        Gn = np.vstack([am.G, np.zeros((na, am.G.shape[1]))])
        Qz = np.zeros((2 * na, 2 * na))
        Qz[:na, :na] = am.Q

        def loop(M: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float, FloatArray, FloatArray]:
            """The loop of one step with the measurement gain ``M``: xi = [za; s], s the filter's prior."""
            F = np.eye(na) - M @ am.C
            Kx = np.hstack([-K @ M @ am.C, -K @ F])  # tau = Kx xi + Kv v
            Kv = -K @ M
            Phi = np.block(
                [[am.A + am.B @ Kx[:, :na], am.B @ Kx[:, na:]], [(am.A - am.B @ K) @ M @ am.C, (am.A - am.B @ K) @ F]]
            )
            Gv = np.vstack([am.B @ Kv, (am.A - am.B @ K) @ M])
            noise = Gv @ Vt @ Gv.T + Gn @ Gn.T
            const = float(np.trace(am.R @ Kv @ Vt @ Kv.T))
            Ex = np.hstack([np.eye(na) - M @ am.C, -F])  # error e = za - zh_{k|k} = Ex xi - M v
            return Phi, noise, Qz + Kx.T @ am.R @ Kx, const, Ex, M @ Vt @ M.T

        steady = loop(kalman.M)
        n_transient = 0 if kalman.gains is None else min(len(kalman.gains), T)
        X = np.zeros((2 * na, 2 * na))
        X[:na, :na] = am.X0
        total = estimation = 0.0
        for k in range(n_transient):  # the transient gains, step by step
            Phi, noise, Qxi, const, Ex, MVM = loop(kalman.gains[k])  # type: ignore[index]
            total += float(np.sum(Qxi * X)) + const
            Z = Ex @ X @ Ex.T + MVM
            estimation += float(np.sum(KSK * Z))
            X = Phi @ X @ Phi.T + noise
        if T > n_transient:  # the steady loop's remaining steps at once (doubling: log2 T products, not T)
            Phi, noise, Qxi, const, Ex, MVM = steady
            L = T - n_transient
            s_cost, s_est, X = _propagated_sums(Phi, noise, (Qxi, Ex.T @ KSK @ Ex), X, L)
            total += s_cost + L * const
            estimation += s_est + L * float(np.sum(KSK * MVM))
        M = kalman.M
        F = np.eye(na) - M @ am.C
        initial = float(np.trace(self.P @ am.X0))
        final = float(np.trace(self.P @ X[:na, :na]))
        process = T * float(np.trace(self.P @ Wt))
        # the stationary filtered-error covariance: prior error e+ = A F e - A M v + G eta
        import scipy.linalg

        AF = am.A @ F
        Pi = scipy.linalg.solve_discrete_lyapunov(AF, am.A @ M @ Vt @ M.T @ am.A.T + Wt)
        Zinf = F @ Pi @ F.T + M @ Vt @ M.T
        stationary = float(np.trace(self.P @ Wt) + np.sum(KSK * Zinf))
        return {
            "total": total,
            "initial": initial,
            "final": final,
            "process": process,
            "estimation": estimation,
            "riccati_total": initial - final + process + estimation,
            "stationary_per_step": stationary,
            "steps": float(T),
        }


class ScheduledLQGController:
    """LQG designs on a grid of flow speeds; each row uses the design nearest its observed speed.

    The gain-scheduled counterpart of :class:`LQGController` for an env that draws its flow
    speed per episode (and observes it: ``observe_flow_speed``, the last observation entry),
    as :class:`~agents.controllers.lqr.ScheduledLQRController` is of the LQR. The Kalman gains
    and the filter's model are not interpolated (a blend of two filters is not a filter of
    either plant): a row's design is the grid speed nearest its observed speed, clamped to the
    grid. All designs share the augmented state, so a row's estimate carries over if its
    design changes. With ``transient=True`` (:meth:`from_env`) each design's filter uses its
    transient Kalman gains, indexed by the row's steps since its episode started.
    SB3 predictor protocol; ``reset()`` forgets every row's estimate.
    """

    def __init__(self, designs: Sequence[LQGController], config: EnvConfig) -> None:
        require_observed_speed(config)
        self.designs = list(designs)
        self.speeds = increasing_speeds([d.design_speed for d in self.designs])
        self.config = config
        self.dt = config.dt
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        self._obs_dim = config.obs_dim
        self._p = self.designs[0].model.C.shape[0]
        self._na = self.designs[0].model.n_states
        self._rows = [FilterRows(d.kalman) for d in self.designs]
        self.prior: FloatArray | None = None
        self.posterior: FloatArray | None = None
        self._single = False
        self._which = np.zeros(0, dtype=np.intp)
        self._steps: NDArray[np.int64] | None = None  # each row's steps since its episode started

    @classmethod
    def from_env(cls, env: Any, speeds: Sequence[float] | int = 11, **kwargs: Any) -> ScheduledLQGController:
        """Design at ``speeds`` (or that many speeds spanning the env's flow-speed range); ``kwargs`` go to
        :meth:`LQGController.from_env` (``force_noise``, ``gust_noise``, ``transient``)."""
        config = env_config(env)
        grid = design_speeds(config, speeds)
        return cls([LQGController.from_env(env, float(u), **kwargs) for u in grid], config)

    def design_index(self, observation: ArrayLike) -> np.ndarray:
        """The index of the design each observation row uses (nearest grid speed to its last entry)."""
        obs = np.asarray(observation, dtype=float).reshape(-1, self._obs_dim)
        return np.abs(obs[:, -1:] - self.speeds[None, :]).argmin(axis=1)

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        Y, single = observation_rows(observation, self._obs_dim, self._p)
        k = Y.shape[0]
        starts = episode_starts(episode_start, k)
        self.prior = restart_rows(self.prior, k, self._na, starts)
        if self._steps is None or self._steps.shape[0] != k:
            self._steps = np.zeros(k, dtype=np.int64)
        self._steps[starts] = 0
        which = self.design_index(observation)
        post = np.empty_like(self.prior)
        action = np.empty((k, self.max_torque.size), dtype=np.float32)
        prior_next = np.empty_like(self.prior)
        for i in np.unique(which):
            rows, f, d = which == i, self._rows[i], self.designs[i]
            innovation = Y[rows] - self.prior[rows] @ f._C_T
            if f._gains_T is None:
                post[rows] = self.prior[rows] + innovation @ f._M_T
            else:  # the transient gains by each row's step, then the steady one
                gains = f._gains_T[np.minimum(self._steps[rows], len(f._gains_T) - 1)]
                post[rows] = self.prior[rows] + np.einsum("rp,rpa->ra", innovation, gains)
            a = np.clip(-(post[rows] @ d._K_T) / self.max_torque, -1.0, 1.0).astype(np.float32)
            action[rows] = a
            prior_next[rows] = post[rows] @ f._A_T + applied_torque(a, self.max_torque) @ f._B_T
        self.posterior, self.prior = post, prior_next
        self._which = which
        self._single = single
        self._steps += 1
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Forget every row's estimate (the next observation starts from the prior mean 0)."""
        self.prior = self.posterior = None
        self._steps = None

    def applied(self, action: ArrayLike) -> None:
        """Tell the filter that the plant received ``action`` (normalized, one row per row of the last
        ``predict``) instead of the action that ``predict`` returned: its prediction of the next state is
        made again with that torque. For a controller that labels another controller's episodes (DAgger)."""
        if self.posterior is None:
            raise InvalidParameterError("applied() needs a predict() first")
        A = np.asarray(action, dtype=float).reshape(self.posterior.shape[0], self.max_torque.size)
        torque = applied_torque(np.clip(A, -1.0, 1.0), self.max_torque)
        for i in np.unique(self._which):
            rows, f = self._which == i, self._rows[i]
            self.prior[rows] = self.posterior[rows] @ f._A_T + torque[rows] @ f._B_T

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]

    @property
    def estimate(self) -> FloatArray | None:
        """The filtered estimate of the last ``predict`` ((na,) or (k, na)); ``None`` before the first."""
        if self.posterior is None:
            return None
        return self.posterior[0].copy() if self._single else self.posterior.copy()
