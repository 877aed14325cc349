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

Output feedback and its loop
----------------------------
The second half of this module is the linear analysis of any output-feedback controller of
this package with the env's plant (it lives in the controllers layer because the command line
handlers of :mod:`agents.controllers.commands` need it; :mod:`agents.closed_loop` is its public
face): :func:`linear_feedback` gives a controller as a discrete state space from the channels
``y`` to the torques, :func:`closed_loop_matrix` the sampled loop with a plant, and
:func:`loop_margins`, :func:`closed_loop_boundary`, :func:`stability_probability` the margins
at each actuator, the first closed-loop instability above the design speed and the share of
stable loops over drawn wings.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.controllers.base import StateFeedback, env_config
from agents.controllers.lqr import (
    ScheduledLQRController,
    design_dlqr,
    design_model,
    design_speeds,
    increasing_speeds,
    require_observed_speed,
)
from agents.types import BoolArray, ComplexArray, FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.gusts import OneMinusCosineGust
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.uncertainty import CANDIDATES, draw_params
from flutter_env.validate import integer, real

__all__ = [
    "DEFAULT_UNCERTAINTY",
    "FORCE_NOISE",
    "NOISE_FLOOR",
    "STATE_FLOOR",
    "AugmentedModel",
    "Boundary",
    "KalmanDesign",
    "LQGController",
    "LinearFeedback",
    "LoopMargins",
    "StabilityProbability",
    "augment",
    "closed_loop_boundary",
    "closed_loop_matrix",
    "design_augmented_lqr",
    "design_kalman",
    "linear_feedback",
    "loop_margins",
    "stability_probability",
]

#: Default model-error allowance of the filter: std of an unknown torque held over each step (torque units).
FORCE_NOISE = 0.005
#: Relative noise floor of a channel without measurement noise (see the module docstring).
NOISE_FLOOR = 1e-9
#: Relative process-noise floor on every state of the filter's model (see the module docstring).
STATE_FLOOR = 1e-3
#: The default parameter spreads of the robustness analyses (log-normal spreads, see ``uncertainty=``).
DEFAULT_UNCERTAINTY: Mapping[str, float] = {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}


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
    return AugmentedModel(A, B, C, G, Q, np.asarray(model.R, dtype=float) * model.dt, X0, nz, names,
                          tuple(model.output_names), tuple(model.input_names), model)  # fmt: skip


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
        raise ControlDesignError(f"the model at flow speed u = {u:g} is not stabilizable with these actuators: "
                                 f"the mode with eigenvalue {bad:.6g} cannot be reached by the torques")  # fmt: skip
    try:
        K, P, E = control.dlqr(am.A, am.B, am.Q, am.R)
    except Exception as exc:  # python-control raises several types for a failed Riccati solve
        raise ControlDesignError(f"the discrete Riccati equation has no solution at u = {u:g}: {exc}") from exc
    E = np.asarray(E, dtype=complex)
    if np.abs(E).max() >= 1.0:
        raise ControlDesignError(f"the LQR design at u = {u:g} does not stabilize the model "
                                 f"(closed-loop |z| = {np.abs(E).max():.6f})")  # fmt: skip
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


def design_kalman(am: AugmentedModel, *, force_noise: float = FORCE_NOISE, gust_noise: float = 0.0,
                  sensors: Sequence[str] | None = None, transient: bool = False) -> KalmanDesign:  # fmt: skip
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
            f"with eigenvalue {bad:.6g} is seen by none of them")
    Gd = np.zeros((am.n_states, 1))
    Gd[: am.n_plant] = am.model.discrete.Gd
    W = am.G @ am.G.T + sf * sf * (B @ B.T) + sw * sw * (Gd @ Gd.T)
    if not np.any(W):
        raise ControlDesignError("the filter has no process noise (force_noise = 0 and no gust): its gain would "
                                 "ignore the measurements; give force_noise > 0")  # fmt: skip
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
        raise ControlDesignError(f"the filter Riccati equation has no solution at u = {am.flow_speed:g} for the "
                                 f"sensors {names}: {error}") from error  # fmt: skip
    P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
    S = C @ P @ C.T + V
    M = np.linalg.solve(S, C @ P).T
    E = np.linalg.eigvals(A - A @ M @ C)
    if not np.all(np.isfinite(M)) or np.abs(E).max() >= 1.0:
        raise ControlDesignError(f"the Kalman filter at u = {am.flow_speed:g} for the sensors {names} is not "
                                 f"stable (estimator |z| = {np.abs(E).max():.6f})")  # fmt: skip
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
        raise InvalidParameterError(
            f"observation must have shape ({obs_dim},) or (n_envs, {obs_dim}), got {obs.shape}")
    Y = obs.reshape(-1, obs_dim)[:, :p]
    return Y, obs.ndim == 1


def episode_starts(episode_start: Any, k: int) -> BoolArray:
    """``episode_start`` (None, a bool or a (k,) bool array, as SB3 passes it) as a (k,) bool array."""
    if episode_start is None:
        return np.zeros(k, dtype=bool)
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.size == 1:
        return np.full(k, bool(starts[0]))
    if starts.shape != (k,):
        raise InvalidParameterError(f"episode_start must be None, a bool or ({k},) bools, got shape {starts.shape}")
    return starts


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
        self._gains_T = None if design.gains is None else np.ascontiguousarray(
            np.concatenate([design.gains, design.M[None]]).transpose(0, 2, 1))  # fmt: skip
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

    def __init__(self, kalman: KalmanDesign, K: FloatArray, P: FloatArray, regulator_eigenvalues: ComplexArray,
                 config: EnvConfig) -> None:  # fmt: skip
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
    def from_env(cls, env: Any, flow_speed: float | None = None, *, force_noise: float = FORCE_NOISE,
                 gust_noise: float | None = None, transient: bool = False) -> LQGController:  # fmt: skip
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
            raise ControlDesignError(f"{exc} (actuators {list(config.actuated)}, sensors "
                                     f"{list(config.channel_names)})") from exc  # fmt: skip
        sw = _gust_noise(config, model) if gust_noise is None else gust_noise
        kalman = design_kalman(am, force_noise=force_noise, gust_noise=sw, sensors=config.channel_names,
                               transient=bool(transient))  # fmt: skip
        return cls(kalman, K, P, E, config)

    # --- the SB3 protocol -------------------------------------------------------------------------
    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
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
            Phi = np.block([[am.A + am.B @ Kx[:, :na], am.B @ Kx[:, na:]],
                            [(am.A - am.B @ K) @ M @ am.C, (am.A - am.B @ K) @ F]])  # fmt: skip
            Gv = np.vstack([am.B @ Kv, (am.A - am.B @ K) @ M])
            noise = Gv @ Vt @ Gv.T + Gn @ Gn.T
            const = float(np.trace(am.R @ Kv @ Vt @ Kv.T))
            Ex = np.hstack([np.eye(na) - M @ am.C, -F])  # error e = za - zh_{k|k} = Ex xi - M v
            return Phi, noise, Qz + Kx.T @ am.R @ Kx, const, Ex, M @ Vt @ M.T

        steady = loop(kalman.M)
        n_transient = 0 if kalman.gains is None else len(kalman.gains)
        X = np.zeros((2 * na, 2 * na))
        X[:na, :na] = am.X0
        total = estimation = 0.0
        for k in range(T):
            Phi, noise, Qxi, const, Ex, MVM = loop(kalman.gains[k]) if k < n_transient else steady  # type: ignore[index]
            total += float(np.sum(Qxi * X)) + const
            Z = Ex @ X @ Ex.T + MVM
            estimation += float(np.sum(KSK * Z))
            X = Phi @ X @ Phi.T + noise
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
        return {"total": total, "initial": initial, "final": final, "process": process, "estimation": estimation,
                "riccati_total": initial - final + process + estimation, "stationary_per_step": stationary,
                "steps": float(T)}  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Output feedback: a controller as a discrete state space, and its loop with the plant
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinearFeedback:
    """A linear controller from the plant's channels ``y`` (p) to the torques (n): ``s+ = A s + B y``,
    ``tau = C s + D y`` (discrete, ``dt``; a static gain has no state)."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    dt: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def to_control(self) -> Any:
        """A discrete ``control.StateSpace``."""
        return control.ss(self.A, self.B, self.C, self.D, self.dt, inputs=list(self.inputs),
                          outputs=list(self.outputs))  # fmt: skip


def static_feedback(K: FloatArray, model: LinearModel) -> LinearFeedback:
    """``tau = -K z`` read from the first ``nz`` channels (the state feedback of :class:`StateFeedback`)."""
    p, n, nz = model.C.shape[0], K.shape[0], K.shape[1]
    D = np.zeros((n, p))
    D[:, :nz] = -K
    return LinearFeedback(np.zeros((0, 0)), np.zeros((0, p)), np.zeros((n, 0)), D, model.dt,
                          tuple(model.output_names), tuple(model.input_names))  # fmt: skip


def linear_feedback(controller: Any, flow_speed: float | None = None) -> LinearFeedback:
    """The linear controller of ``controller`` (at ``flow_speed`` for a scheduled gain).

    LQR (fixed or scheduled): ``tau = -K(u) z`` on the observed state; LQG, H-infinity and MPC:
    their ``state_space()`` (for MPC the unconstrained loop, which is the LQR's or the LQG's).
    """
    if hasattr(controller, "state_space"):
        return controller.state_space()
    if isinstance(controller, StateFeedback):
        config = controller.config
        if isinstance(controller, ScheduledLQRController):
            if flow_speed is None:
                raise InvalidParameterError("a scheduled gain needs the flow speed")
            K = controller.gain(float(flow_speed))
            u = float(flow_speed)
        else:
            K = controller.gain()
            u = float(getattr(controller, "design_speed", config.flow_speed[0]))
        return static_feedback(K, Kernel(config).linear_model(u))
    raise InvalidParameterError(f"controller must be a linear controller of agents.controllers (LQR, scheduled "
                                f"LQR, LQG, H-infinity, MPC), got {type(controller).__name__}")  # fmt: skip


def closed_loop_matrix(model: LinearModel, fb: LinearFeedback) -> FloatArray:
    """``[[A + B D C, B Cc], [Bc C, Ac]]``: the sampled loop of the plant ``model`` with ``fb``
    (the state ``[z; s]``; ``D = 0`` in the plant, so the loop is well posed)."""
    A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
    if fb.D.shape != (B.shape[1], C.shape[0]):
        raise InvalidParameterError(f"the controller maps {fb.D.shape[1]} channels to {fb.D.shape[0]} torques, "
                                    f"the plant has {C.shape[0]} channels and {B.shape[1]} torques")  # fmt: skip
    top = np.hstack([A + B @ fb.D @ C, B @ fb.C])
    bottom = np.hstack([fb.B @ C, fb.A])
    return np.vstack([top, bottom])


def _controller_family(controller: Any) -> tuple[Callable[[float], LinearFeedback], float, EnvConfig]:
    """``(u -> feedback at u, design speed, config)``: a fixed controller, or a scheduled gain's K(u)."""
    config = controller.config
    if isinstance(controller, ScheduledLQRController):
        return (lambda u: linear_feedback(controller, u)), float(controller.speeds[0]), config
    fb = linear_feedback(controller)
    speed = getattr(controller, "design_speed", None)
    return (lambda u: fb), float(config.flow_speed[0] if speed is None else speed), config


def _spectral_radius(model: LinearModel, fb: LinearFeedback) -> tuple[float, complex]:
    ev = np.linalg.eigvals(closed_loop_matrix(model, fb))
    i = int(np.argmax(np.abs(ev)))
    return float(abs(ev[i])), complex(ev[i])


@dataclass(frozen=True)
class Boundary:
    """The first closed-loop instability above the design speed (:func:`closed_loop_boundary`).

    Attributes
    ----------
    flow_speed:
        The speed at which an eigenvalue of the sampled loop reaches the unit circle (``None``: stable up to
        ``u_max``); ``design_speed`` itself if the loop is unstable there.
    kind:
        ``"flutter"`` (a complex pair leaves), ``"divergence"`` (a real eigenvalue through +1),
        ``"sampling"`` (through -1) or ``None``.
    eigenvalue:
        The eigenvalue on the circle at ``flow_speed``.
    tolerance:
        Width of the final bracket: the true crossing lies within ``[flow_speed - tolerance, flow_speed]``
        unless the loop is unstable in a band narrower than the grid step (see the function).
    """

    flow_speed: float | None
    kind: str | None
    eigenvalue: complex | None
    design_speed: float
    u_max: float
    tolerance: float
    open_loop_flutter_speed: float | None

    @property
    def ratio(self) -> float | None:
        """``flow_speed / u_f``."""
        if self.flow_speed is None or not self.open_loop_flutter_speed:
            return None
        return self.flow_speed / self.open_loop_flutter_speed

    def to_dict(self) -> dict[str, Any]:
        ev = self.eigenvalue
        return {"flow_speed": self.flow_speed, "kind": self.kind, "eigenvalue": None if ev is None else [ev.real,
                ev.imag], "design_speed": self.design_speed, "u_max": self.u_max, "tolerance": self.tolerance,
                "open_loop_flutter_speed": self.open_loop_flutter_speed, "ratio": self.ratio}  # fmt: skip


def closed_loop_boundary(controller: Any, *, u_max: float = 5.0, n_grid: int = 200, rtol: float = 1e-7,
                         u_min: float | None = None) -> Boundary:  # fmt: skip
    """First speed above the design speed where the sampled loop of the nominal plant and ``controller`` loses
    stability (its closed-loop flutter, or divergence, speed).

    At each speed ``u`` the plant is the env's own model ``linear_model(u)`` and the controller its fixed
    state space (a scheduled LQR its ``K(u)``). The spectral radius of :func:`closed_loop_matrix` is
    evaluated on ``n_grid`` evenly spaced speeds from the design speed (or ``u_min``) to ``u_max``; the
    first interval where it reaches 1 is bisected to a width of ``rtol * max(u, 1)``. Accuracy: the
    reported speed is at most that width above the crossing; an unstable band narrower than the grid
    step ``(u_max - u_min) / (n_grid - 1)`` can be missed.
    """
    family, design, config = _controller_family(controller)
    lo = design if u_min is None else real("u_min", u_min, low=0.0)
    u_max = real("u_max", u_max, low=lo, low_open=True)
    n_grid = integer("n_grid", n_grid, low=2)
    kernel = Kernel(config)
    from flutter_env.analysis import flutter_speed

    u_f = flutter_speed(config.params, u_max=max(u_max, 1.0))

    def radius(u: float) -> tuple[float, complex]:
        return _spectral_radius(kernel.linear_model(u), family(u))

    grid = np.linspace(lo, u_max, n_grid)
    prev = float(grid[0])
    r, ev = radius(prev)
    if r >= 1.0:
        return Boundary(prev, _kind(ev), ev, design, u_max, 0.0, u_f)
    for u in grid[1:]:
        r, ev = radius(float(u))
        if r >= 1.0:
            a, b = prev, float(u)
            while b - a > rtol * max(b, 1.0):
                mid = 0.5 * (a + b)
                rm, em = radius(mid)
                if rm >= 1.0:
                    b, ev = mid, em
                else:
                    a = mid
            return Boundary(b, _kind(ev), ev, design, u_max, b - a, u_f)
        prev = float(u)
    return Boundary(None, None, None, design, u_max, float(grid[1] - grid[0]), u_f)


def _kind(ev: complex) -> str:
    if abs(ev.imag) > 1e-6 * max(1.0, abs(ev)):
        return "flutter"
    return "divergence" if ev.real > 0 else "sampling"


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins with the loop broken at each actuator (the others closed), and disk margins.

    Per actuator (lists in the order of ``actuated``):

    - ``gain_margin_lower``, ``gain_margin_upper``: the loop stays stable for gains ``k`` in between
      (factors on that actuator; ``0`` and ``inf`` when there is no bound), ``gain_margin_db`` the smaller
      distance to them in dB;
    - ``phase_margin``: the least phase (deg, either sign) at that actuator that destabilizes the loop
      (``inf`` if the loop gain never reaches 1); ``gain_crossover``, ``phase_crossover`` the frequencies
      (rad per unit time) where those bounds are reached;
    - ``disk_margin``: the balanced disk margin ``alpha = 1 / max_w |S - T| / 2`` (``S = 1/(1 + L)``), with
      its gain range ``disk_gain_margin`` ``(1 + alpha/2) / (1 - alpha/2)`` (``1 / that`` below) and phase
      ``disk_phase_margin`` ``2 atan(alpha / 2)`` (deg): simultaneous gain and phase changes within the disk
      keep the loop stable.

    ``mimo_disk_margin`` etc.: the balanced disk margin for simultaneous, independent perturbations at every
    actuator (python-control's ``disk_margins`` of the input loop matrix, a mu bound by SLICOT ``AB13MD``).
    """

    actuated: tuple[str, ...]
    gain_margin_lower: list[float]
    gain_margin_upper: list[float]
    gain_margin_db: list[float]
    phase_margin: list[float]
    gain_crossover: list[float]
    phase_crossover: list[float]
    disk_margin: list[float]
    disk_gain_margin: list[float]
    disk_phase_margin: list[float]
    mimo_disk_margin: float | None
    mimo_disk_gain_margin: float | None
    mimo_disk_phase_margin: float | None

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _disk(alpha: float) -> tuple[float, float]:
    """Gain (upper factor) and phase (deg) of a balanced disk margin ``alpha``."""
    gain = math.inf if alpha >= 2.0 else (1.0 + alpha / 2.0) / (1.0 - alpha / 2.0)
    return gain, math.degrees(2.0 * math.atan(alpha / 2.0))


def _input_loop(A: FloatArray, B: FloatArray, C: FloatArray, fb: LinearFeedback,
                i: int | None) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """``(AL, BL, CL)`` of ``L = -(controller output) / (injected input)``: at actuator ``i`` with the others
    closed, or (``i=None``) at every actuator at once."""
    n, ns, nz = B.shape[1], fb.n_states, A.shape[0]
    if i is None:
        AL = np.block([[A, np.zeros((nz, ns))], [fb.B @ C, fb.A]])
        return AL, np.vstack([B, np.zeros((ns, n))]), -np.hstack([fb.D @ C, fb.C])
    E = np.eye(n)
    E[i, i] = 0.0
    AL = np.block([[A + B @ E @ fb.D @ C, B @ E @ fb.C], [fb.B @ C, fb.A]])
    BL = np.vstack([B[:, i : i + 1], np.zeros((ns, 1))])
    return AL, BL, -np.hstack([fb.D[i : i + 1] @ C, fb.C[i : i + 1]])


def loop_margins(controller: Any, model: LinearModel | None = None, *, n_freq: int = 1500) -> LoopMargins:
    """Margins of ``controller`` on ``model`` (default: its env's nominal model at the design speed).

    Loop ``i``: inject ``v`` at actuator ``i`` (its controller output cut), the other actuators driven by
    the controller; ``L_i = -(controller output i) / v``, so that the real loop is the negative feedback
    of ``L_i`` (python-control's convention). The classical margins come from python-control's
    ``stability_margins`` on the frequency response (``n_freq`` frequencies log-spaced from 1e-4 to the
    Nyquist frequency ``pi / dt``): with the nominal loop stable, a gain ``k`` destabilizes first where
    ``k L`` passes through -1 (a phase crossover) and a phase ``phi`` where ``e^{j phi} L`` does (a gain
    crossover), whether or not ``L_i`` itself is stable; the bounds nearest to ``k = 1``, ``phi = 0`` are
    the margins. The disk margins use the same response (single loops) and python-control's
    ``disk_margins`` on 160 frequencies refined around its minimum (all loops at once).
    """
    _, design, config = _controller_family(controller)
    fb = linear_feedback(controller, design)
    if model is None:
        model = Kernel(config).linear_model(design)
    A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
    if np.abs(np.linalg.eigvals(closed_loop_matrix(model, fb))).max() >= 1.0:
        raise ControlDesignError(f"the loop of {type(controller).__name__} and the plant at u = "
                                 f"{model.flow_speed:g} is unstable: no margins")  # fmt: skip
    n, dt = B.shape[1], model.dt
    omega = np.logspace(-4, math.log10(0.999 * math.pi / dt), integer("n_freq", n_freq, low=10))
    out: dict[str, list[float]] = {k: [] for k in ("lo", "hi", "db", "pm", "wgc", "wpc", "dm", "dgm", "dpm")}
    import warnings

    for i in range(n):
        L = control.ss(*_input_loop(A, B, C, fb, i), np.zeros((1, 1)), dt)
        F = control.frd(L, omega)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # python-control warns about crossings it cannot refine
            gm, pm, _, wpc, wgc, _ = control.stability_margins(F, returnall=True, method="frd")
        gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (gm, pm, wpc, wgc))
        below, above = gm[gm < 1.0], gm[gm > 1.0]
        lo = float(below.max()) if below.size else 0.0
        hi = float(above.min()) if above.size else math.inf
        out["lo"].append(lo)
        out["hi"].append(hi)
        out["db"].append(min(20 * math.log10(hi) if math.isfinite(hi) else math.inf,
                             -20 * math.log10(lo) if lo > 0 else math.inf))  # fmt: skip
        j = int(np.argmin(np.abs(pm))) if pm.size else -1
        out["pm"].append(float(abs(pm[j])) if j >= 0 else math.inf)
        out["wgc"].append(float(wgc[j]) if j >= 0 else math.nan)
        k = int(np.argmin(np.abs(np.log(gm)))) if gm.size else -1
        out["wpc"].append(float(wpc[k]) if k >= 0 else math.nan)
        resp = np.asarray(getattr(F, "frdata", None) if hasattr(F, "frdata") else F.fresp).reshape(-1)
        alpha = 1.0 / float(np.max(np.abs((1.0 - resp) / (2.0 * (1.0 + resp)))))
        dg, dp = _disk(alpha)
        out["dm"].append(alpha)
        out["dgm"].append(dg)
        out["dpm"].append(dp)
    mimo: tuple[float | None, float | None, float | None] = (None, None, None)
    try:
        Lm = control.ss(*_input_loop(A, B, C, fb, None), np.zeros((n, n)), dt)
        coarse = np.logspace(-3, math.log10(0.999 * math.pi / dt), 120)
        dms = np.asarray(control.disk_margins(Lm, coarse, returnall=True)[0], dtype=float)
        j = int(np.argmin(dms))
        fine = np.linspace(coarse[max(j - 1, 0)], coarse[min(j + 1, coarse.size - 1)], 40)
        alpha = float(min(dms.min(), np.min(control.disk_margins(Lm, fine, returnall=True)[0])))
        dg, dp = _disk(alpha)
        mimo = (alpha, dg, dp)
    except Exception:  # the MIMO disk margin needs slycot's mu analysis: None without it
        pass
    return LoopMargins(tuple(config.actuated), out["lo"], out["hi"], out["db"], out["pm"], out["wgc"], out["wpc"],
                       out["dm"], out["dgm"], out["dpm"], *mimo)  # fmt: skip


@dataclass(frozen=True)
class StabilityProbability:
    """Share of drawn wings whose sampled loop with the controller is stable (:func:`stability_probability`)."""

    share: float
    stable: int
    draws: int
    standard_error: float
    flow_speed: float
    uncertainty: dict[str, Any]
    seed: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def stability_probability(controller: Any, *, uncertainty: Mapping[str, Any] | None = None, draws: int = 1000,
                          seed: int = 0, flow_speed: float | None = None) -> StabilityProbability:  # fmt: skip
    """Share of ``draws`` wings drawn with ``uncertainty`` (default :data:`DEFAULT_UNCERTAINTY`) whose sampled
    loop with ``controller`` is stable at ``flow_speed`` (default: the design speed).

    The wings come from :func:`~flutter_env.uncertainty.draw_params` (the env's own draws, redraws of
    invalid wings included) with uniforms from ``numpy.random.default_rng(seed)``; each plant is the
    env's ``linear_model(u, params)`` (the sensors move with the wing), the controller its fixed
    design. ``standard_error`` is ``sqrt(share (1 - share) / draws)``.
    """
    family, design, config = _controller_family(controller)
    spreads_in = dict(DEFAULT_UNCERTAINTY if uncertainty is None else uncertainty)
    spreads = EnvConfig(uncertainty=spreads_in).uncertainty
    if not spreads:
        raise InvalidParameterError("uncertainty must name at least one parameter spread")
    draws = integer("draws", draws, low=1)
    u = design if flow_speed is None else real("flow_speed", flow_speed, low=0.0)
    rng = np.random.default_rng(seed)
    wings = draw_params(config.params, spreads, rng.random((draws, CANDIDATES * len(spreads))))
    kernel = Kernel(config)
    fb = family(u)
    stable = 0
    for params in wings:
        r, _ = _spectral_radius(kernel.linear_model(u, params), fb)
        stable += int(r < 1.0)
    share = stable / draws
    return StabilityProbability(share, stable, draws, math.sqrt(share * (1.0 - share) / draws), u,
                                {name: s.to_config() for name, s in spreads}, int(seed))  # fmt: skip


__all__ += ["FilterRows", "applied_torque", "episode_starts", "observation_rows"]


@dataclass(frozen=True)
class MarginsReport:
    """:func:`margins`: loop margins at each actuator, the closed-loop flutter speed, the stability probability."""

    controller: str
    design_speed: float
    loop: LoopMargins
    boundary: Boundary
    stability: StabilityProbability | None

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "design_speed": self.design_speed, "margins": self.loop.to_dict(),
                "closed_loop_boundary": self.boundary.to_dict(),
                "stability_probability": None if self.stability is None else self.stability.to_dict()}  # fmt: skip


def margins(controller: Any, env: Any = None, *, uncertainty: Mapping[str, Any] | None = None, draws: int = 1000,
            seed: int = 0, u_max: float = 5.0, n_grid: int = 200) -> MarginsReport:  # fmt: skip
    """Gain, phase and disk margins at each actuator (:func:`loop_margins`), the first closed-loop instability
    above the design speed (:func:`closed_loop_boundary`) and the share of stable loops over ``draws``
    wings of ``uncertainty`` (:func:`stability_probability`; ``draws=0`` skips it) of a linear controller
    (LQR, scheduled LQR at its first design speed, LQG, H-infinity, MPC's unconstrained loop).

    ``env`` (default: the controller's own configuration) gives the nominal plant the loop is broken on.
    """
    _, design, config = _controller_family(controller)
    model = design_model(env if env is not None else config, design)
    loop = loop_margins(controller, model)
    boundary = closed_loop_boundary(controller, u_max=u_max, n_grid=n_grid)
    draws = integer("draws", draws, low=0)
    prob = stability_probability(controller, uncertainty=uncertainty, draws=draws, seed=seed) if draws else None
    return MarginsReport(type(controller).__name__, design, loop, boundary, prob)


__all__ += ["MarginsReport", "margins"]


class ScheduledLQGController:
    """LQG designs on a grid of flow speeds; each row uses the design nearest its observed speed.

    The gain-scheduled counterpart of :class:`LQGController` for an env that draws its flow
    speed per episode (and observes it: ``observe_flow_speed``, the last observation entry),
    as :class:`~agents.controllers.lqr.ScheduledLQRController` is of the LQR. The Kalman gains
    and the filter's model are not interpolated (a blend of two filters is not a filter of
    either plant): a row's design is the grid speed nearest its observed speed, clamped to the
    grid. All designs share the augmented state, so a row's estimate carries over if its
    design changes. SB3 predictor protocol; ``reset()`` forgets every row's estimate.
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

    @classmethod
    def from_env(cls, env: Any, speeds: Sequence[float] | int = 11, **kwargs: Any) -> ScheduledLQGController:
        """Design at ``speeds`` (or that many speeds spanning the env's flow-speed range); ``kwargs`` go to
        :meth:`LQGController.from_env` (``force_noise``, ``gust_noise``)."""
        config = env_config(env)
        grid = design_speeds(config, speeds)
        return cls([LQGController.from_env(env, float(u), **kwargs) for u in grid], config)

    def design_index(self, observation: ArrayLike) -> np.ndarray:
        """The index of the design each observation row uses (nearest grid speed to its last entry)."""
        obs = np.asarray(observation, dtype=float).reshape(-1, self._obs_dim)
        return np.abs(obs[:, -1:] - self.speeds[None, :]).argmin(axis=1)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        Y, single = observation_rows(observation, self._obs_dim, self._p)
        k = Y.shape[0]
        self.prior = restart_rows(self.prior, k, self._na, episode_starts(episode_start, k))
        which = self.design_index(observation)
        post = np.empty_like(self.prior)
        action = np.empty((k, self.max_torque.size), dtype=np.float32)
        prior_next = np.empty_like(self.prior)
        for i in np.unique(which):
            rows, f, d = which == i, self._rows[i], self.designs[i]
            post[rows] = self.prior[rows] + (Y[rows] - self.prior[rows] @ f._C_T) @ f._M_T
            a = np.clip(-(post[rows] @ d._K_T) / self.max_torque, -1.0, 1.0).astype(np.float32)
            action[rows] = a
            prior_next[rows] = post[rows] @ f._A_T + applied_torque(a, self.max_torque) @ f._B_T
        self.posterior, self.prior = post, prior_next
        self._single = single
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Forget every row's estimate (the next observation starts from the prior mean 0)."""
        self.prior = self.posterior = None

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]

    @property
    def estimate(self) -> FloatArray | None:
        """The filtered estimate of the last ``predict`` ((na,) or (k, na)); ``None`` before the first."""
        if self.posterior is None:
            return None
        return self.posterior[0].copy() if self._single else self.posterior.copy()
