r"""The step of N wings, each part of it defined once (compiled with numba).

Both environments run these functions: the single environment is the batch of one. A step of
wing ``j`` from its action ``a_k``:

1. :func:`costs_in`: ``state_cost = dt x_k' Q x_k`` and ``control_cost = dt tau_cmd' R tau_cmd``
   of the clipped action ``a_k = clip(action, -1, 1)`` and the commanded torque
   ``tau_cmd = max_torque a_k`` (:func:`quadratic`).
2. :func:`actuator_path`: the actuator input ``v_k`` from ``tau_cmd``: the delay line, the
   rate limit and the fault (:mod:`flutter_env.plant.actuators`, :mod:`flutter_env.uncertainty`).
3. :func:`gust_value`: the gust ``w_k`` held over the step (a 1-cosine gust's value, or
   Dryden's ``c . g_k``).
4. :func:`product`: ``y = F z`` (:mod:`flutter_env.plant.layout`): the next state, the lag state
   and the noise-free observation channels of the linear plant. The unlinearized dynamics
   replace the state and channel rows by those of their own next state (:func:`nonlinear_rows`).
5. :func:`state_out`: the next state into ``z`` and the termination test: an angle beyond
   ``angle_limit``, or ``|x|`` beyond :data:`STATE_BOUND` (not finite).
6. :func:`dryden_advance`: the turbulence filter's next state; :func:`draw_noise`: the normals
   of the next step (:mod:`flutter_env.plant.noise`).
7. :func:`observe`: the observation ``clip(y + noise_std * normals, low, high)`` as float32.

:func:`step_linear` runs 1-7 for every wing; the unlinearized dynamics run 1-4 with
:func:`inputs`, their compiled RK4 (:mod:`flutter_env.nonlinear`), then 4b-7 with
:func:`outputs_nonlinear`.

What a configuration fixes reaches the compiled code by name, as one record
(:func:`config_record`); a batch's state is :class:`Wings` (batch-first arrays), a step's
results :class:`Outputs`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF, N_STATE
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.plant.layout import Layout, factor
from flutter_env.plant.noise import KEY_DTYPE, row_into

__all__ = ["STATE_BOUND", "Outputs", "Wings", "config_record", "inputs", "observe_rows", "outputs_nonlinear",
           "step_linear"]

#: A state of a larger norm counts as not finite: its square, the reward, would overflow.
STATE_BOUND = 1e150
#: A cost above this is infinite (its sum of squares overflowed, or was not finite).
COST_BOUND = 1e300
FAULT_NONE, FAULT_STUCK, FAULT_LOSS = 0, 1, 2
GUST_NONE, GUST_COSINE, GUST_DRYDEN = 0, 1, 2
#: Dryden filter entries of :attr:`Wings.dryden`: ``c`` (2), ``Phi`` (2 x 2), ``L`` (2 x 2), row by row.
DRYDEN_COEFFICIENTS = 10


def config_record(cfg: EnvConfig, layout: Layout, low: FloatArray, high: FloatArray) -> np.record:
    """What the compiled step reads of a configuration, as one numpy record (fields read by name)."""
    L, n, m = layout, cfg.n_act, cfg.obs_dim
    n_sensor_noise = m * int(cfg.noisy)
    dryden = isinstance(cfg.gust, DrydenGust)
    fault = cfg.faults[0] if cfg.faults else None
    sq = math.sqrt(cfg.dt)
    Lq = sq * factor(cfg.Q)
    Lr = sq * factor(cfg.R) * cfg.max_torque
    std = np.zeros(m)
    std[: cfg.n_channels] = cfg.obs_noise
    fields = {
        "n": (np.int64, n), "z_tau": (np.int64, L.z_tau.start if L.lag else -1), "z_a": (np.int64, L.z_a.start),
        "z_v": (np.int64, L.z_v.start if L.pipeline else -1), "z_w": (np.int64, L.z_w),
        "k_used": (np.int64, L.k_used), "n_dyn": (np.int64, L.n_dyn), "y_x": (np.int64, L.y_x.start),
        "y_tau": (np.int64, L.y_tau.start if L.lag else -1), "obs_dim": (np.int64, m),
        "n_channels": (np.int64, cfg.n_channels), "max_torque": ((np.float64, n), cfg.max_torque),
        "delay": (np.int64, cfg.delay), "rate_limited": (np.bool_, cfg.rate_limit is not None),
        "rate_step": ((np.float64, n), np.zeros(n) if cfg.rate_limit is None else cfg.rate_limit * cfg.dt),
        "fault_kind": (np.int64, FAULT_NONE if fault is None else (FAULT_STUCK if fault.kind == "stuck" else FAULT_LOSS)),
        "fault_index": (np.int64, -1 if fault is None else fault.index),
        "effectiveness": (np.float64, 0.0 if fault is None else fault.effectiveness),
        "gust_kind": (np.int64, GUST_DRYDEN if dryden else (GUST_COSINE if isinstance(cfg.gust, OneMinusCosineGust)
                                                           else GUST_NONE)),
        "dt": (np.float64, cfg.dt), "noisy": (np.bool_, cfg.noisy), "n_noise": (np.int64, n_sensor_noise + 2 * dryden),
        "eta": (np.int64, n_sensor_noise), "noise_std": ((np.float64, m), std), "low": ((np.float64, m), low),
        "high": ((np.float64, m), high), "angle_limit": (np.float64, cfg.angle_limit),
        "state_bound2": (np.float64, STATE_BOUND**2), "q_diagonal": (np.bool_, _diagonal(Lq)),
        "Lq": ((np.float64, (N_STATE, N_STATE)), Lq), "r_diagonal": (np.bool_, _diagonal(Lr)),
        "Lr": ((np.float64, (n, n)), Lr),
    }
    rec = np.zeros(1, dtype=np.dtype([(k, t) for k, (t, _) in fields.items()], align=True))
    for k, (_, v) in fields.items():
        rec[k] = v
    return rec


def _diagonal(M: FloatArray) -> bool:
    return bool(np.array_equal(M, np.diag(np.diag(M))))


class Wings(NamedTuple):
    """The state of N wings' episodes, batch-first (row ``j``: wing ``j``)."""

    z: FloatArray  # (N, z_dim) the product's input (flutter_env.plant.layout); x, tau and v the current ones
    ring: FloatArray  # (N, max(delay, 1), n) the delay line: slot k % delay holds the command of step k - delay
    rate_out: FloatArray  # (N, n) the rate limiter's last output
    gust: FloatArray  # (N, 2) the Dryden filter's state
    dryden: FloatArray  # (N, 10) the Dryden filter: c, Phi, L (DRYDEN_COEFFICIENTS)
    cosine: FloatArray  # (N, 3) the 1-cosine gust's amplitude, start and length
    noise: FloatArray  # (N, n_noise) the normals of the current step: sensors', then the turbulence's two
    key: np.ndarray  # (N,) uint64 the episodes' noise keys
    steps: np.ndarray  # (N,) int64 steps taken in the episode
    fault_step: np.ndarray  # (N,) int64 the first faulted step

    @staticmethod
    def zeros(rec: np.record, z_dim: int, N: int) -> Wings:
        c = rec[0]
        n = int(c["n"])
        return Wings(np.zeros((N, z_dim)), np.zeros((N, max(int(c["delay"]), 1), n)), np.zeros((N, n)),
                     np.zeros((N, 2)), np.zeros((N, DRYDEN_COEFFICIENTS)), np.zeros((N, 3)),
                     np.zeros((N, int(c["n_noise"]))), np.zeros(N, dtype=KEY_DTYPE), np.zeros(N, dtype=np.int64),
                     np.zeros(N, dtype=np.int64))


class Outputs(NamedTuple):
    """A step's results per wing (rewritten by every step)."""

    obs: np.ndarray  # (N, obs_dim) float32
    y: FloatArray  # (N, n_dyn) the rows F z: channels, next state, next lag state
    state_cost: FloatArray  # (N,) dt x_k' Q x_k
    control_cost: FloatArray  # (N,) dt tau_cmd' R tau_cmd
    terminated: np.ndarray  # (N,) bool
    torque: FloatArray  # (N, n) the applied torque
    cmd: FloatArray  # (N, n) the commanded torque

    @staticmethod
    def empty(rec: np.record, N: int) -> Outputs:
        c = rec[0]
        n, m = int(c["n"]), int(c["obs_dim"])
        return Outputs(np.zeros((N, m), dtype=np.float32), np.zeros((N, int(c["n_dyn"]))), np.zeros(N), np.zeros(N),
                       np.zeros(N, dtype=bool), np.zeros((N, n)), np.zeros((N, n)))


# --- the parts of a step, for one wing j --------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def quadratic(L: FloatArray, diagonal: bool, v: FloatArray) -> float:  # pragma: no cover (compiled)
    """``|L v|^2`` (infinite beyond :data:`COST_BOUND`); ``diagonal``: ``L`` is, and only its diagonal is read."""
    s = 0.0
    for i in range(L.shape[0]):
        if diagonal:
            t = L[i, i] * v[i]
        else:
            t = 0.0
            for k in range(L.shape[1]):
                t += L[i, k] * v[k]
        s += t * t
    return s if s < COST_BOUND else np.inf


@numba.njit(cache=True, nogil=True)
def costs_in(c: np.record, W: Wings, A: np.ndarray, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    """The clipped action into ``z``, the commanded torque, the state cost of ``x_k`` and the control cost."""
    za = c.z_a
    for i in range(c.n):
        a = min(max(np.float64(A[j, i]), -1.0), 1.0)
        W.z[j, za + i] = a
        O.cmd[j, i] = c.max_torque[i] * a
    O.state_cost[j] = quadratic(c.Lq, c.q_diagonal, W.z[j, :N_STATE])
    O.control_cost[j] = quadratic(c.Lr, c.r_diagonal, W.z[j, za : za + c.n])


@numba.njit(cache=True, nogil=True)
def actuator_path(c: np.record, W: Wings, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    """The actuator input ``v_k`` (``z``'s v rows) from the commanded torque: delay line, rate limit, fault.

    ``v`` is the command of ``delay`` steps before (zero before the first), moved by at most
    ``rate_limit dt`` from the limiter's last output; from the fault's step on, the faulted
    actuator's input stays at its last value (``stuck``) or is scaled by ``effectiveness`` (``loss``).
    """
    if c.z_v < 0:
        return
    k = W.steps[j]
    slot = k % c.delay if c.delay > 0 else 0
    faulted = c.fault_kind != FAULT_NONE and k >= W.fault_step[j]
    for i in range(c.n):
        v = O.cmd[j, i]
        if c.delay > 0:
            oldest = W.ring[j, slot, i]
            W.ring[j, slot, i] = v
            v = oldest
        if c.rate_limited:
            p = W.rate_out[j, i]
            r = c.rate_step[i]
            v = p + min(max(v - p, -r), r)
            W.rate_out[j, i] = v
        if faulted and i == c.fault_index:
            v = W.z[j, c.z_v + i] if c.fault_kind == FAULT_STUCK else c.effectiveness * v
        W.z[j, c.z_v + i] = v


@numba.njit(cache=True, nogil=True)
def gust_value(c: np.record, W: Wings, j: int) -> float:  # pragma: no cover (compiled)
    """The gust held over step ``k``: ``A/2 (1 - cos(2 pi (t - t0) / L))`` on ``t0 <= t = k dt <= t0 + L``
    for a 1-cosine gust, ``c . g_k`` for Dryden turbulence (:mod:`flutter_env.plant.gusts`), else 0."""
    if c.gust_kind == GUST_DRYDEN:
        return W.dryden[j, 0] * W.gust[j, 0] + W.dryden[j, 1] * W.gust[j, 1]
    if c.gust_kind == GUST_COSINE:
        phase = (W.steps[j] * c.dt - W.cosine[j, 1]) / W.cosine[j, 2]
        if phase >= 0.0 and phase <= 1.0:
            return 0.5 * W.cosine[j, 0] * (1.0 - math.cos(2.0 * math.pi * phase))
    return 0.0


@numba.njit(cache=True, nogil=True)
def product(c: np.record, F: FloatArray, W: Wings, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    """``y = F z`` over the columns that can be nonzero; ``F`` (1 or N, n_dyn, >= k_used): every wing's, or each's own."""
    M = F[j] if F.shape[0] > 1 else F[0]
    for m in range(c.n_dyn):
        s = 0.0
        for k in range(c.k_used):
            s += M[m, k] * W.z[j, k]
        O.y[j, m] = s


@numba.njit(cache=True, nogil=True)
def torque_out(c: np.record, W: Wings, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    """The applied torque of the step: the lag's next state, else the actuator input, else the command."""
    for i in range(c.n):
        if c.z_tau >= 0:
            O.torque[j, i] = O.y[j, c.y_tau + i]
        elif c.z_v >= 0:
            O.torque[j, i] = W.z[j, c.z_v + i]
        else:
            O.torque[j, i] = O.cmd[j, i]


@numba.njit(cache=True, nogil=True)
def state_out(c: np.record, W: Wings, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    """The next state (and lag state) into ``z``; terminated: an angle beyond ``angle_limit`` or ``|x|``
    beyond :data:`STATE_BOUND` (NaN compares false)."""
    s = 0.0
    failed = False
    for i in range(N_STATE):
        v = O.y[j, c.y_x + i]
        W.z[j, i] = v
        s += v * v
        if i < N_DOF and (v > c.angle_limit or v < -c.angle_limit):
            failed = True
    O.terminated[j] = failed or not s <= c.state_bound2
    if c.z_tau >= 0:
        for i in range(c.n):
            W.z[j, c.z_tau + i] = O.y[j, c.y_tau + i]


@numba.njit(cache=True, nogil=True)
def dryden_advance(c: np.record, W: Wings, j: int) -> None:  # pragma: no cover (compiled)
    """``g_{k+1} = Phi g_k + L eta_k``, ``eta_k`` the step's two turbulence normals."""
    d = W.dryden[j]
    e0, e1 = W.noise[j, c.eta], W.noise[j, c.eta + 1]
    g0, g1 = W.gust[j, 0], W.gust[j, 1]
    W.gust[j, 0] = (d[2] * g0 + d[3] * g1) + (d[6] * e0 + d[7] * e1)
    W.gust[j, 1] = (d[4] * g0 + d[5] * g1) + (d[8] * e0 + d[9] * e1)


@numba.njit(cache=True, nogil=True)
def draw_noise(W: Wings, j: int) -> None:  # pragma: no cover (compiled)
    """The normals of wing ``j``'s current step (a function of its episode's key and the step)."""
    if W.noise.shape[1] > 0:
        row_into(W.key[j], W.steps[j], W.noise[j])


@numba.njit(cache=True, nogil=True)
def observe(c: np.record, y: FloatArray, noise: FloatArray, obs: np.ndarray) -> None:  # pragma: no cover (compiled)
    """``obs`` (float32) := the channels ``y`` plus ``noise_std`` times the normals, clipped to ``low..high``."""
    for i in range(c.obs_dim):
        v = y[i]
        if c.noisy:
            v = v + c.noise_std[i] * noise[i]
        obs[i] = min(max(v, c.low[i]), c.high[i]) if v == v else v


@numba.njit(cache=True, nogil=True)
def nonlinear_rows(c: np.record, H: FloatArray, X: FloatArray, j: int, O: Outputs) -> None:  # pragma: no cover
    """The next state ``X[:, j]`` of the unlinearized dynamics and its channels ``H [x; torque]`` into ``y``.
    A next state that is not finite (the structure failed long ago) keeps the linear plant's rows."""
    for i in range(N_STATE):
        if not math.isfinite(X[i, j]):
            return
    for i in range(N_STATE):
        O.y[j, c.y_x + i] = X[i, j]
    for i in range(c.n_channels):
        s = 0.0
        for k in range(N_STATE):
            s += H[i, k] * X[k, j]
        for t in range(c.n):
            s += H[i, N_STATE + t] * O.torque[j, t]
        O.y[j, i] = s


@numba.njit(cache=True, nogil=True)
def before_product(c: np.record, W: Wings, F: FloatArray, A: np.ndarray, j: int,
                   O: Outputs) -> None:  # pragma: no cover (compiled)
    costs_in(c, W, A, j, O)
    actuator_path(c, W, j, O)
    W.z[j, c.z_w] = gust_value(c, W, j)
    product(c, F, W, j, O)
    torque_out(c, W, j, O)


@numba.njit(cache=True, nogil=True)
def after_product(c: np.record, W: Wings, j: int, O: Outputs) -> None:  # pragma: no cover (compiled)
    state_out(c, W, j, O)
    if c.gust_kind == GUST_DRYDEN:
        dryden_advance(c, W, j)
    W.steps[j] += 1
    draw_noise(W, j)
    observe(c, O.y[j], W.noise[j], O.obs[j])


# --- the batch ----------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def step_linear(rec: np.ndarray, W: Wings, F: FloatArray, A: np.ndarray, skip: np.ndarray,
                O: Outputs) -> None:  # pragma: no cover (compiled)
    """One step of the linear plant of every wing but those in ``skip`` (a bool per wing), from actions ``A`` (N, n)."""
    c = rec[0]
    for j in range(A.shape[0]):
        if not skip[j]:
            before_product(c, W, F, A, j, O)
            after_product(c, W, j, O)


@numba.njit(cache=True, nogil=True)
def inputs(rec: np.ndarray, W: Wings, F: FloatArray, A: np.ndarray, skip: np.ndarray,
           O: Outputs) -> None:  # pragma: no cover (compiled)
    """Steps 1-4 of the module docstring for the unlinearized dynamics (their RK4 follows, then :func:`outputs_nonlinear`)."""
    c = rec[0]
    for j in range(A.shape[0]):
        if not skip[j]:
            before_product(c, W, F, A, j, O)


@numba.njit(cache=True, nogil=True)
def outputs_nonlinear(rec: np.ndarray, W: Wings, H: FloatArray, X: FloatArray, skip: np.ndarray,
                      O: Outputs) -> None:  # pragma: no cover (compiled)
    """The rest of a step of the unlinearized dynamics from their next states ``X`` (8, N)."""
    c = rec[0]
    for j in range(X.shape[1]):
        if not skip[j]:
            nonlinear_rows(c, H, X, j, O)
            after_product(c, W, j, O)


@numba.njit(cache=True, nogil=True)
def observe_rows(rec: np.ndarray, W: Wings, rows: FloatArray, idx: np.ndarray,
                 obs: np.ndarray) -> None:  # pragma: no cover (compiled)
    """``obs[idx[r]]`` := the observation of the channels ``rows[r]`` with wing ``idx[r]``'s current normals."""
    c = rec[0]
    for r in range(idx.shape[0]):
        j = idx[r]
        observe(c, rows[r], W.noise[j], obs[j])


@numba.njit(cache=True, nogil=True)
def start_noise(W: Wings, idx: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The normals of step 0 of the wings ``idx`` (just started)."""
    for r in range(idx.shape[0]):
        draw_noise(W, idx[r])
