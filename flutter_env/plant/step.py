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
4. :func:`product`: ``y = F z`` (:mod:`flutter_env.plant.layout`) of every wing at once: the next
   state, the lag state and the noise-free observation channels of the linear plant. The unlinearized dynamics
   replace the state and channel rows by those of their own next state (:func:`nonlinear_rows`).
5. :func:`state_out`: the next state into ``z`` and the termination test: an angle beyond
   ``angle_limit``, or ``|x|`` beyond :data:`STATE_BOUND` (not finite).
6. :func:`dryden_advance`: the turbulence filter's next state; :func:`draw_noise`: the normals
   of the next step (:mod:`flutter_env.plant.noise`).
7. :func:`observe`: the observation ``clip(y + noise_std * normals, low, high)`` as float32.

:func:`step_linear` runs :func:`inputs` (1-4) and :func:`outputs` (5-7); the unlinearized dynamics
run :func:`inputs`, their compiled RK4 (:mod:`flutter_env.nonlinear`), then :func:`outputs_nonlinear`
(their own next state and channels, then 5-7).

What a configuration fixes reaches the compiled code by name, as one numpy record
(:func:`config_record`); a batch's state is an array of one record per wing (:func:`wings`) and
the product's :class:`Plant` (``Z``, ``Y``: a wing a column, so that the product vectorizes over
the wings), a step's results another record per wing (:func:`outputs_of`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF, N_STATE
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.plant.layout import Layout, factor
from flutter_env.plant.noise import KEY_DTYPE, row_into

__all__ = ["STATE_BOUND", "Plant", "config_record", "entry_point", "inputs", "observe_rows", "outputs",
           "outputs_nonlinear", "outputs_of", "start_noise", "step_linear", "wings"]

#: A state of a larger norm counts as not finite: its square, the reward, would overflow.
STATE_BOUND = 1e150
#: A cost above this is infinite (its sum of squares overflowed, or was not finite).
COST_BOUND = 1e300
FAULT_NONE, FAULT_STUCK, FAULT_LOSS = 0, 1, 2
GUST_NONE, GUST_COSINE, GUST_DRYDEN = 0, 1, 2
#: Dryden filter entries of a wing's ``dryden`` field: ``c`` (2), ``Phi`` (2 x 2), ``L`` (2 x 2), row by row.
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


def entry_point(f: Any, *args: Any) -> Any:
    """The machine code of the compiled function ``f`` for the types of ``args`` (called with them before), to be
    called without numba's type dispatch, which costs more than a step of one wing (typing record arrays); only
    for arguments of exactly these types. ``f`` itself if numba keeps no such entry."""
    sig = tuple(numba.typeof(a) for a in args)
    cres = f.overloads.get(sig)
    return f if cres is None else cres.entry_point


def _diagonal(M: FloatArray) -> bool:
    return bool(np.array_equal(M, np.diag(np.diag(M))))


class Plant(NamedTuple):
    """The linear part of a step of N wings: ``Y = F Z``, a wing a column (:mod:`flutter_env.plant.layout`)."""

    T: FloatArray  # (1 or N, k_used, n_dyn) the step matrix's used columns, transposed: every wing's or each one's
    Z: FloatArray  # (z_dim, N) the product's input: x, tau and v the current ones
    Y: FloatArray  # (n_dyn, N) the last step's rows F z: channels, next state, next lag state


def wings_dtype(rec: np.ndarray) -> np.dtype:
    """The record of one wing's episode state (:func:`wings`)."""
    c = rec[0]
    n = int(c["n"])
    return np.dtype([
        ("ring", np.float64, (max(int(c["delay"]), 1), n)),  # the delay line: slot k % delay, the command of k - delay
        ("rate_out", np.float64, (n,)),  # the rate limiter's last output
        ("gust", np.float64, (2,)),  # the Dryden filter's state
        ("dryden", np.float64, (DRYDEN_COEFFICIENTS,)),  # the Dryden filter: c, Phi, L, row by row
        ("cosine", np.float64, (3,)),  # the 1-cosine gust's amplitude, start and length
        ("noise", np.float64, (max(int(c["n_noise"]), 1),)),  # the current step's normals: sensors', turbulence's
        ("key", KEY_DTYPE),  # the episode's noise key
        ("steps", np.int64),  # steps taken in the episode
        ("fault_step", np.int64),  # the first faulted step
    ], align=True)  # fmt: skip


def wings(rec: np.ndarray, N: int) -> np.ndarray:
    """The state of N wings' episodes but ``z``: a record per wing (fields: :func:`wings_dtype`), zeros."""
    return np.zeros(N, dtype=wings_dtype(rec))


def outputs_of(rec: np.ndarray, N: int) -> np.ndarray:
    """A step's results, a record per wing (rewritten by every step)."""
    c = rec[0]
    n, m = int(c["n"]), int(c["obs_dim"])
    return np.zeros(N, dtype=np.dtype([
        ("obs", np.float32, (m,)),  # the observation
        ("state_cost", np.float64),  # dt x_k' Q x_k
        ("control_cost", np.float64),  # dt tau_cmd' R tau_cmd
        ("terminated", np.bool_),
        ("torque", np.float64, (n,)),  # the applied torque
        ("cmd", np.float64, (n,)),  # the commanded torque
    ], align=True))  # fmt: skip


# --- the parts of a step, for one wing j --------------------------------------------------------


@numba.njit(cache=True, nogil=True, inline="always")
def quadratic(L: FloatArray, diagonal: bool, Z: FloatArray, start: int, j: int) -> float:  # pragma: no cover
    """``|L v|^2`` of ``v = Z[start:, j]`` (infinite beyond :data:`COST_BOUND`); ``diagonal``: ``L`` is, and only its
    diagonal is read."""
    s = 0.0
    for i in range(L.shape[0]):
        if diagonal:
            t = L[i, i] * Z[start + i, j]
        else:
            t = 0.0
            for k in range(L.shape[1]):
                t += L[i, k] * Z[start + k, j]
        s += t * t
    return s if s < COST_BOUND else np.inf


@numba.njit(cache=True, nogil=True, inline="always")
def costs_in(c: np.record, Z: FloatArray, A: np.ndarray, j: int, o: np.record) -> None:  # pragma: no cover (compiled)
    """The clipped action ``A[j]`` into ``z``, the commanded torque, the state cost of ``x_k`` and the control cost."""
    for i in range(c.n):
        a = min(max(np.float64(A[j, i]), -1.0), 1.0)
        Z[c.z_a + i, j] = a
        o.cmd[i] = c.max_torque[i] * a
    o.state_cost = quadratic(c.Lq, c.q_diagonal, Z, 0, j)
    o.control_cost = quadratic(c.Lr, c.r_diagonal, Z, c.z_a, j)


@numba.njit(cache=True, nogil=True, inline="always")
def actuator_path(c: np.record, w: np.record, Z: FloatArray, j: int, o: np.record) -> None:  # pragma: no cover
    """The actuator input ``v_k`` (``z``'s v rows) from the commanded torque: delay line, rate limit, fault.

    ``v`` is the command of ``delay`` steps before (zero before the first), moved by at most
    ``rate_limit dt`` from the limiter's last output; from the fault's step on, the faulted
    actuator's input stays at its last value (``stuck``) or is scaled by ``effectiveness`` (``loss``).
    """
    if c.z_v < 0:
        return
    slot = w.steps % c.delay if c.delay > 0 else 0
    faulted = c.fault_kind != FAULT_NONE and w.steps >= w.fault_step
    for i in range(c.n):
        v = o.cmd[i]
        if c.delay > 0:
            oldest = w.ring[slot, i]
            w.ring[slot, i] = v
            v = oldest
        if c.rate_limited:
            p = w.rate_out[i]
            r = c.rate_step[i]
            v = p + min(max(v - p, -r), r)
            w.rate_out[i] = v
        if faulted and i == c.fault_index:
            v = Z[c.z_v + i, j] if c.fault_kind == FAULT_STUCK else c.effectiveness * v
        Z[c.z_v + i, j] = v


@numba.njit(cache=True, nogil=True, inline="always")
def gust_value(c: np.record, w: np.record) -> float:  # pragma: no cover (compiled)
    """The gust held over step ``k``: ``A/2 (1 - cos(2 pi (t - t0) / L))`` on ``t0 <= t = k dt <= t0 + L``
    for a 1-cosine gust, ``c . g_k`` for Dryden turbulence (:mod:`flutter_env.plant.gusts`), else 0."""
    if c.gust_kind == GUST_DRYDEN:
        return w.dryden[0] * w.gust[0] + w.dryden[1] * w.gust[1]
    if c.gust_kind == GUST_COSINE:
        phase = (w.steps * c.dt - w.cosine[1]) / w.cosine[2]
        if phase >= 0.0 and phase <= 1.0:
            return 0.5 * w.cosine[0] * (1.0 - math.cos(2.0 * math.pi * phase))
    return 0.0


@numba.njit(cache=True, nogil=True)
def product(T: FloatArray, Z: FloatArray, k_used: int, Y: FloatArray) -> None:  # pragma: no cover (compiled)
    """``Y = F Z`` over the columns that can be nonzero (wing ``j`` the column ``j`` of ``Z`` (z_dim, N) and ``Y``
    (n_dyn, N)); ``T`` (1 or N, k_used, n_dyn) ``F``'s transpose, every wing's or each one's. Each entry's sum
    in ascending order, whatever N: with one matrix over the wings inside (which vectorizes)."""
    n_dyn, N = Y.shape
    if T.shape[0] == 1:
        for m in range(n_dyn):
            t = T[0, 0, m]
            for j in range(N):
                Y[m, j] = t * Z[0, j]
        for k in range(1, k_used):
            for m in range(n_dyn):
                t = T[0, k, m]
                for j in range(N):
                    Y[m, j] += t * Z[k, j]
        return
    for j in range(N):
        for m in range(n_dyn):
            s = T[j, 0, m] * Z[0, j]
            for k in range(1, k_used):
                s += T[j, k, m] * Z[k, j]
            Y[m, j] = s


@numba.njit(cache=True, nogil=True, inline="always")
def torque_out(c: np.record, Z: FloatArray, Y: FloatArray, j: int, o: np.record) -> None:  # pragma: no cover
    """The applied torque of the step: the lag's next state, else the actuator input, else the command."""
    for i in range(c.n):
        if c.z_tau >= 0:
            o.torque[i] = Y[c.y_tau + i, j]
        elif c.z_v >= 0:
            o.torque[i] = Z[c.z_v + i, j]
        else:
            o.torque[i] = o.cmd[i]


@numba.njit(cache=True, nogil=True, inline="always")
def state_out(c: np.record, Z: FloatArray, Y: FloatArray, j: int, o: np.record) -> None:  # pragma: no cover
    """The next state (and lag state) into ``z``; terminated: an angle beyond ``angle_limit`` or ``|x|``
    beyond :data:`STATE_BOUND` (NaN compares false)."""
    s = 0.0
    failed = False
    for i in range(N_STATE):
        v = Y[c.y_x + i, j]
        Z[i, j] = v
        s += v * v
        if i < N_DOF and (v > c.angle_limit or v < -c.angle_limit):
            failed = True
    o.terminated = failed or not s <= c.state_bound2
    if c.z_tau >= 0:
        for i in range(c.n):
            Z[c.z_tau + i, j] = Y[c.y_tau + i, j]


@numba.njit(cache=True, nogil=True, inline="always")
def dryden_advance(c: np.record, w: np.record) -> None:  # pragma: no cover (compiled)
    """``g_{k+1} = Phi g_k + L eta_k``, ``eta_k`` the step's two turbulence normals."""
    d = w.dryden
    e0, e1 = w.noise[c.eta], w.noise[c.eta + 1]
    g0, g1 = w.gust[0], w.gust[1]
    w.gust[0] = (d[2] * g0 + d[3] * g1) + (d[6] * e0 + d[7] * e1)
    w.gust[1] = (d[4] * g0 + d[5] * g1) + (d[8] * e0 + d[9] * e1)


@numba.njit(cache=True, nogil=True, inline="always")
def draw_noise(c: np.record, w: np.record) -> None:  # pragma: no cover (compiled)
    """The normals of the wing's current step (a function of its episode's key and the step)."""
    if c.n_noise > 0:
        row_into(w.key, w.steps, w.noise[: c.n_noise])


@numba.njit(cache=True, nogil=True, inline="always")
def observe(c: np.record, Y: FloatArray, j: int, noise: FloatArray, obs: np.ndarray) -> None:  # pragma: no cover
    """``obs`` (float32) := the channels ``Y[:, j]`` plus ``noise_std`` times the normals, clipped to ``low..high``."""
    for i in range(c.obs_dim):
        v = Y[i, j]
        if c.noisy:
            v = v + c.noise_std[i] * noise[i]
        obs[i] = min(max(v, c.low[i]), c.high[i]) if v == v else v


@numba.njit(cache=True, nogil=True, inline="always")
def nonlinear_rows(c: np.record, H: FloatArray, X: FloatArray, Y: FloatArray, j: int,
                   o: np.record) -> None:  # pragma: no cover (compiled)
    """The next state ``X[:, j]`` of the unlinearized dynamics and its channels ``H [x; torque]`` into ``Y[:, j]``.
    A next state that is not finite (the structure failed long ago) keeps the linear plant's rows."""
    for i in range(N_STATE):
        if not math.isfinite(X[i, j]):
            return
    for i in range(N_STATE):
        Y[c.y_x + i, j] = X[i, j]
    for i in range(c.n_channels):
        s = 0.0
        for k in range(N_STATE):
            s += H[i, k] * X[k, j]
        for t in range(c.n):
            s += H[i, N_STATE + t] * o.torque[t]
        Y[i, j] = s


@numba.njit(cache=True, nogil=True, inline="always")
def before_product(c: np.record, w: np.record, Z: FloatArray, A: np.ndarray, j: int,
                   o: np.record) -> None:  # pragma: no cover (compiled)
    """Steps 1-3 of the module docstring for wing ``j``."""
    costs_in(c, Z, A, j, o)
    actuator_path(c, w, Z, j, o)
    Z[c.z_w, j] = gust_value(c, w)


@numba.njit(cache=True, nogil=True, inline="always")
def after_product(c: np.record, w: np.record, Z: FloatArray, Y: FloatArray, j: int,
                  o: np.record) -> None:  # pragma: no cover (compiled)
    """Steps 5-7 of the module docstring for wing ``j``."""
    torque_out(c, Z, Y, j, o)
    state_out(c, Z, Y, j, o)
    if c.gust_kind == GUST_DRYDEN:
        dryden_advance(c, w)
    w.steps += 1
    draw_noise(c, w)
    observe(c, Y, j, w.noise, o.obs)


# --- the batch ----------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def finite_actions(A: np.ndarray, skip: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """Is every action of a wing not in ``skip`` finite?"""
    for j in range(A.shape[0]):
        if not skip[j]:
            for i in range(A.shape[1]):
                if not math.isfinite(A[j, i]):
                    return False
    return True


@numba.njit(cache=True, nogil=True)
def inputs(rec: np.ndarray, W: np.ndarray, P: Plant, A: np.ndarray, skip: np.ndarray,
           O: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """Steps 1-4 of the module docstring for every wing but those in ``skip`` (a bool per wing), from the actions
    ``A`` (N, n); ``False`` (and nothing done) if an action is not finite."""
    if not finite_actions(A, skip):
        return False
    c = rec[0]
    Z = P.Z  # (a field of a tuple read in a loop costs a reference count each time)
    for j in range(A.shape[0]):
        if not skip[j]:
            before_product(c, W[j], Z, A, j, O[j])
    product(P.T, Z, c.k_used, P.Y)
    return True


@numba.njit(cache=True, nogil=True)
def outputs(rec: np.ndarray, W: np.ndarray, P: Plant, skip: np.ndarray, O: np.ndarray) -> None:  # pragma: no cover
    """Steps 5-7 of the module docstring for every wing but those in ``skip``."""
    c = rec[0]
    Z, Y = P.Z, P.Y
    for j in range(O.shape[0]):
        if not skip[j]:
            after_product(c, W[j], Z, Y, j, O[j])


@numba.njit(cache=True, nogil=True)
def step_linear(rec: np.ndarray, W: np.ndarray, P: Plant, A: np.ndarray, skip: np.ndarray,
                O: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """One step of the linear plant (:func:`inputs`, then :func:`outputs`); ``False`` if an action is not finite."""
    if not inputs(rec, W, P, A, skip, O):
        return False
    outputs(rec, W, P, skip, O)
    return True


@numba.njit(cache=True, nogil=True)
def outputs_nonlinear(rec: np.ndarray, W: np.ndarray, P: Plant, H: FloatArray, X: FloatArray, skip: np.ndarray,
                      O: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The rest of a step of the unlinearized dynamics from their next states ``X`` (8, N) (4b-7)."""
    c = rec[0]
    Z, Y = P.Z, P.Y
    for j in range(X.shape[1]):
        if not skip[j]:
            nonlinear_rows(c, H, X, Y, j, O[j])
            after_product(c, W[j], Z, Y, j, O[j])


@numba.njit(cache=True, nogil=True)
def observe_rows(rec: np.ndarray, W: np.ndarray, rows: FloatArray, idx: np.ndarray,
                 O: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The observations of wings ``idx`` of the channels ``rows[:, r]`` (obs_dim, k) with their current normals."""
    c = rec[0]
    for r in range(idx.shape[0]):
        j = idx[r]
        observe(c, rows, r, W[j].noise, O[j].obs)


@numba.njit(cache=True, nogil=True)
def start_noise(rec: np.ndarray, W: np.ndarray, idx: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The normals of step 0 of the wings ``idx`` (just started)."""
    c = rec[0]
    for r in range(idx.shape[0]):
        draw_noise(c, W[idx[r]])
