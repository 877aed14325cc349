r"""The step of N wings, each part of it defined once (compiled with numba).

Both environments run these functions: the single environment is the batch of one. Each part is
one function over all the wings of a batch (a wing a column of ``Z`` and of the outputs):

1. :func:`actions_in`: the clipped action ``a_k = clip(action, -1, 1)`` and the commanded torque
   ``tau_cmd = max_torque a_k``; :func:`costs`: ``dt x_k' Q x_k`` and ``dt tau_cmd' R tau_cmd``.
2. :func:`actuator_path`: the actuator input ``v_k`` from ``tau_cmd``: the delay line, the
   rate limit and the fault (:mod:`flutter_env.plant.actuators`, :mod:`flutter_env.uncertainty`).
3. :func:`gust_in`: the gust ``w_k`` held over the step (a 1-cosine gust's value, or Dryden's
   ``c . g_k``).
4. :func:`product`: ``y = F z`` (:mod:`flutter_env.plant.layout`): the next state, the lag state
   and the noise-free observation channels of the linear plant; :func:`torque_out` the applied
   torque. The unlinearized dynamics replace the state and channel rows by those of their own
   next state (:func:`nonlinear_rows`).
5. :func:`state_out`: the next state into ``z`` and the termination test: an angle beyond
   ``angle_limit``, or ``|x|`` beyond :data:`STATE_BOUND` (not finite).
6. :func:`advance`: the turbulence filter's next state and the normals of the next step
   (:func:`draw_noise`, :mod:`flutter_env.plant.noise`).
7. :func:`observe`: the observation ``clip(y + noise_std * normals, low, high)`` as float32 (also
   of a reset's channels).

:func:`step_linear` runs :func:`inputs` (1-4) and :func:`outputs` (5-7); the unlinearized dynamics
run :func:`inputs`, their compiled RK4 (:mod:`flutter_env.nonlinear`), then :func:`outputs_nonlinear`
(their own next state and channels, then 5-7).

What a configuration fixes reaches the compiled code by name, as one numpy record
(:func:`config_record`); a batch's state is an array of one record per wing (:func:`wings`) and
the product's :class:`Plant`, a step's results :class:`Outputs`.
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

__all__ = [
    "STATE_BOUND",
    "Outputs",
    "Plant",
    "columns_into",
    "config_record",
    "entry_point",
    "inputs",
    "observe",
    "outputs",
    "outputs_nonlinear",
    "start_noise",
    "step_linear",
    "wings",
]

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
        "n": (np.int64, n),
        "nx": (np.int64, cfg.n_x),
        "z_tau": (np.int64, L.z_tau.start if L.lag else -1),
        "z_a": (np.int64, L.z_a.start),
        "z_v": (np.int64, L.z_v.start if L.pipeline else -1),
        "z_w": (np.int64, L.z_w),
        "k_used": (np.int64, L.k_used),
        "n_dyn": (np.int64, L.n_dyn),
        "y_x": (np.int64, L.y_x.start),
        "y_tau": (np.int64, L.y_tau.start if L.lag else -1),
        "obs_dim": (np.int64, m),
        "n_channels": (np.int64, cfg.n_channels),
        "max_torque": ((np.float64, n), cfg.max_torque),
        "delay": (np.int64, cfg.delay),
        "rate_limited": (np.bool_, cfg.rate_limit is not None),
        "rate_step": ((np.float64, n), np.zeros(n) if cfg.rate_limit is None else cfg.rate_limit * cfg.dt),
        "fault_kind": (
            np.int64,
            FAULT_NONE if fault is None else (FAULT_STUCK if fault.kind == "stuck" else FAULT_LOSS),
        ),
        "fault_index": (np.int64, -1 if fault is None else fault.index),
        "effectiveness": (np.float64, 0.0 if fault is None else fault.effectiveness),
        "gust_kind": (
            np.int64,
            GUST_DRYDEN if dryden else (GUST_COSINE if isinstance(cfg.gust, OneMinusCosineGust) else GUST_NONE),
        ),
        "dt": (np.float64, cfg.dt),
        "noisy": (np.bool_, cfg.noisy),
        "n_noise": (np.int64, n_sensor_noise + 2 * dryden),
        "eta": (np.int64, n_sensor_noise),
        "noise_std": ((np.float64, m), std),
        "low": ((np.float64, m), low),
        "high": ((np.float64, m), high),
        "angle_limit": (np.float64, cfg.angle_limit),
        "state_bound2": (np.float64, STATE_BOUND**2),
        "q_diagonal": (np.bool_, _diagonal(Lq)),
        "Lq": ((np.float64, (N_STATE, N_STATE)), Lq),
        "r_diagonal": (np.bool_, _diagonal(Lr)),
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
    """The linear part of a step of N wings, ``Y = F Z``, a wing a column (:mod:`flutter_env.plant.layout`).

    The step matrix's used columns, transposed, in two parts: ``T`` its first ``n_own`` rows (those
    that depend on the wing: every wing's or each one's) and ``S`` the others (the actuator lag's,
    every wing's), so that a step reads only a wing's own rows once per wing.
    """

    T: FloatArray  # (k_used, n_own, 1 or N) every wing's or each one's
    S: FloatArray  # (k_used, n_dyn - n_own, 1) every wing's
    Z: FloatArray  # (z_dim, N) the product's input: x, tau and v the current ones


def wings_dtype(rec: np.ndarray) -> np.dtype:
    """The record of one wing's episode state (:func:`wings`)."""
    c = rec[0]
    n = int(c["n"])
    return np.dtype(
        [
            (
                "ring",
                np.float64,
                (max(int(c["delay"]), 1), n),
            ),  # the delay line: slot k % delay, the command of k - delay
            ("rate_out", np.float64, (n,)),  # the rate limiter's last output
            ("gust", np.float64, (2,)),  # the Dryden filter's state
            ("dryden", np.float64, (DRYDEN_COEFFICIENTS,)),  # the Dryden filter: c, Phi, L, row by row
            ("cosine", np.float64, (3,)),  # the 1-cosine gust's amplitude, start and length
            ("noise", np.float64, (max(int(c["n_noise"]), 1),)),  # the current step's normals: sensors', turbulence's
            ("key", KEY_DTYPE),  # the episode's noise key
            ("steps", np.int64),  # steps taken in the episode
            ("fault_step", np.int64),  # the first faulted step
        ],
        align=True,
    )


def wings(rec: np.ndarray, N: int) -> np.ndarray:
    """The state of N wings' episodes but ``z``: a record per wing (fields: :func:`wings_dtype`), zeros."""
    return np.zeros(N, dtype=wings_dtype(rec))


#: The bytes of a memory page (of the address bits that 4K aliasing compares).
PAGE = 4096


class Outputs(NamedTuple):
    """A step's results, a wing a column (or row), made anew for every step (so that a step's views stay valid)."""

    obs: np.ndarray  # (N, obs_dim) float32 the observations
    Y: FloatArray  # (n_dyn, N) the rows F z: channels, next state, next lag state
    torque: FloatArray  # (n, N) the applied torques
    cmd: FloatArray  # (n, N) the commanded torques
    cost: FloatArray  # (2, N) dt x_k' Q x_k and dt tau_cmd' R tau_cmd
    terminated: np.ndarray  # (N,) bool

    @staticmethod
    def empty(n: int, obs_dim: int, n_dyn: int, N: int, apart: np.ndarray | None = None) -> Outputs:
        """New outputs of N wings (``n`` actuators): one block for the float64 ones, views of it.

        ``apart``: an array (``Z``) whose rows the step reads while it writes the block's: the block starts
        half a page from it in the address's last 12 bits, so that no load of one waits on a store to the
        other at the same page offset ("4K aliasing"; with ``N`` a multiple of 512 every row of both has
        the same page offset, and a block allocated beside ``Z`` lands 16 bytes from it: the step ran at
        0.6 of its speed). Below a page's worth of wings (``N < 512``) the block is not moved: reading the two
        addresses would take longer than the step it saves."""
        rows = n_dyn + 2 * n + 2
        raw = np.empty(rows * N + PAGE // 8)
        shift = 0
        if apart is not None and N >= PAGE // 8:
            shift = ((PAGE // 2 - (raw.ctypes.data - apart.ctypes.data)) % PAGE) // 8
        block = raw[shift : shift + rows * N].reshape(rows, N)
        e = n_dyn + n
        return Outputs(
            np.empty((N, obs_dim), dtype=np.float32),
            block[:n_dyn],
            block[n_dyn:e],
            block[e : e + n],
            block[e + n :],
            np.empty(N, dtype=bool),
        )


# --- the parts of a step, each over all wings (a wing a column of Z and of the outputs) -------------


@numba.njit(cache=True, nogil=True)
def finite_actions(A: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """Is every action finite?"""
    for j in range(A.shape[0]):
        for i in range(A.shape[1]):
            if not math.isfinite(A[j, i]):
                return False
    return True


@numba.njit(cache=True, nogil=True)
def actions_in(c: np.record, A: np.ndarray, Z: FloatArray, cmd: FloatArray) -> None:  # pragma: no cover (compiled)
    """The clipped actions ``a_k = clip(A, -1, 1)`` (N, n) into ``Z``'s a rows, ``cmd = max_torque a_k``."""
    max_torque = c.max_torque
    for i in range(c.n):
        m, row = max_torque[i], c.z_a + i
        for j in range(A.shape[0]):
            a = min(max(np.float64(A[j, i]), -1.0), 1.0)
            Z[row, j] = a
            cmd[i, j] = m * a


@numba.njit(cache=True, nogil=True)
def quadratic(L: FloatArray, diagonal: bool, V: FloatArray, start: int, out: FloatArray) -> None:  # pragma: no cover
    """``out[j] = |L v|^2`` of ``v = V[start:, j]`` (infinite beyond :data:`COST_BOUND`); ``diagonal``: ``L`` is,
    and only its diagonal is read. Each sum in ascending order."""
    for j in range(V.shape[1]):
        s = 0.0
        for i in range(L.shape[0]):
            if diagonal:
                t = L[i, i] * V[start + i, j]
            else:
                t = 0.0
                for k in range(L.shape[1]):
                    t += L[i, k] * V[start + k, j]
            s += t * t
        out[j] = s if s < COST_BOUND else np.inf


@numba.njit(cache=True, nogil=True)
def costs(c: np.record, Z: FloatArray, cost: FloatArray) -> None:  # pragma: no cover (compiled)
    """``cost[0] = dt x_k' Q x_k``, ``cost[1] = dt tau_cmd' R tau_cmd`` (``|sqrt(dt) Lq x|^2``,
    ``|sqrt(dt) Lr a|^2``)."""
    quadratic(c.Lq, c.q_diagonal, Z, 0, cost[0])
    quadratic(c.Lr, c.r_diagonal, Z, c.z_a, cost[1])


@numba.njit(cache=True, nogil=True)
def actuator_path(c: np.record, W: np.ndarray, Z: FloatArray, cmd: FloatArray) -> None:  # pragma: no cover
    """The actuator inputs ``v_k`` (``Z``'s v rows) from the commanded torques: delay line, rate limit, fault.

    ``v`` is the command of ``delay`` steps before (zero before the first), moved by at most
    ``rate_limit dt`` from the limiter's last output; from the fault's step on, the faulted
    actuator's input stays at its last value (``stuck``) or is scaled by ``effectiveness`` (``loss``).
    """
    if c.z_v < 0:
        return
    rate_step = c.rate_step
    for j in range(W.shape[0]):
        w = W[j]
        slot = w.steps % c.delay if c.delay > 0 else 0
        faulted = c.fault_kind != FAULT_NONE and w.steps >= w.fault_step
        for i in range(c.n):
            v = cmd[i, j]
            if c.delay > 0:
                oldest = w.ring[slot, i]
                w.ring[slot, i] = v
                v = oldest
            if c.rate_limited:
                p = w.rate_out[i]
                r = rate_step[i]
                v = p + min(max(v - p, -r), r)
                w.rate_out[i] = v
            if faulted and i == c.fault_index:
                v = Z[c.z_v + i, j] if c.fault_kind == FAULT_STUCK else c.effectiveness * v
            Z[c.z_v + i, j] = v


@numba.njit(cache=True, nogil=True)
def gust_in(c: np.record, W: np.ndarray, Z: FloatArray) -> None:  # pragma: no cover (compiled)
    """The gusts ``w_k`` held over the step into ``Z``'s w row: ``A/2 (1 - cos(2 pi (t - t0) / L))`` on
    ``t0 <= t = k dt <= t0 + L`` for a 1-cosine gust, ``c . g_k`` for Dryden turbulence
    (:mod:`flutter_env.plant.gusts`)."""
    if c.gust_kind == GUST_NONE:
        return
    for j in range(W.shape[0]):
        w = W[j]
        value = 0.0
        if c.gust_kind == GUST_DRYDEN:
            value = w.dryden[0] * w.gust[0] + w.dryden[1] * w.gust[1]
        else:
            phase = (w.steps * c.dt - w.cosine[1]) / w.cosine[2]
            if phase >= 0.0 and phase <= 1.0:
                value = 0.5 * w.cosine[0] * (1.0 - math.cos(2.0 * math.pi * phase))
        Z[c.z_w, j] = value


@numba.njit(cache=True, nogil=True)
def product(T: FloatArray, Z: FloatArray, k_used: int, Y: FloatArray, m0: int) -> None:  # pragma: no cover
    """Rows ``m0 .. m0 + T.shape[1]`` of ``Y = F Z`` over the columns that can be nonzero; ``T`` (k_used, those
    rows, 1 or N) ``F``'s transpose, every wing's or each one's (a wing's last, as in ``Z`` and ``Y``). Each
    entry's sum in ascending order, whatever N, with the wings the inner loop (which vectorizes; ``Y`` is
    passed whole, as a slice of it would be an array of unknown layout to the compiler)."""
    N = Y.shape[1]
    each = T.shape[2] > 1
    for k in range(k_used):
        for m in range(T.shape[1]):
            if each:
                for j in range(N):
                    t = T[k, m, j] * Z[k, j]
                    Y[m0 + m, j] = t if k == 0 else Y[m0 + m, j] + t
            else:
                f = T[k, m, 0]
                for j in range(N):
                    t = f * Z[k, j]
                    Y[m0 + m, j] = t if k == 0 else Y[m0 + m, j] + t


@numba.njit(cache=True, nogil=True)
def columns_into(dst: FloatArray, idx: np.ndarray, src: FloatArray) -> None:  # pragma: no cover (compiled)
    """``dst[:, :, idx[r]] = src[:, :, r]`` (the step matrices of the wings ``idx``; numpy's indexing of a last
    axis costs several times as much)."""
    for k in range(dst.shape[0]):
        for m in range(dst.shape[1]):
            for r in range(idx.shape[0]):
                dst[k, m, idx[r]] = src[k, m, r]


@numba.njit(cache=True, nogil=True)
def columns_of(src: FloatArray, idx: np.ndarray) -> FloatArray:  # pragma: no cover (compiled)
    """``src[:, :, idx]`` (the step matrices of the wings ``idx``; numpy's ``take`` of a last axis costs several
    times as much)."""
    out = np.empty((src.shape[0], src.shape[1], idx.shape[0]))
    for k in range(src.shape[0]):
        for m in range(src.shape[1]):
            for r in range(idx.shape[0]):
                out[k, m, r] = src[k, m, idx[r]]
    return out


@numba.njit(cache=True, nogil=True)
def fresh_columns(Z: FloatArray, idx: np.ndarray, x0: FloatArray, one: int) -> None:  # pragma: no cover (compiled)
    """The columns ``idx`` of ``Z`` at new episodes: the states ``x0[r]`` (len(idx), nx), then zeros (nothing
    held, no gust) but the constant row ``one``."""
    for r in range(idx.shape[0]):
        j = idx[r]
        for i in range(Z.shape[0]):
            Z[i, j] = x0[r, i] if i < x0.shape[1] else 0.0
        Z[one, j] = 1.0


@numba.njit(cache=True, nogil=True)
def torque_out(
    c: np.record, Z: FloatArray, Y: FloatArray, cmd: FloatArray, torque: FloatArray
) -> None:  # pragma: no cover (compiled)
    """The applied torques of the step: the lag's next state, else the actuator input, else the command."""
    for i in range(c.n):
        if c.z_tau >= 0:
            torque[i] = Y[c.y_tau + i]
        elif c.z_v >= 0:
            torque[i] = Z[c.z_v + i]
        else:
            torque[i] = cmd[i]


@numba.njit(cache=True, nogil=True)
def state_out(c: np.record, Z: FloatArray, Y: FloatArray, terminated: np.ndarray) -> None:  # pragma: no cover
    """The next states (and lag states) into ``Z``; terminated: an angle beyond ``angle_limit`` or ``|x|``
    beyond :data:`STATE_BOUND` (NaN compares false)."""
    limit, bound2, yx = c.angle_limit, c.state_bound2, c.y_x
    for j in range(Z.shape[1]):
        s = 0.0
        failed = False
        for i in range(N_STATE):  # [q, q'] (a fixed count, which the compiler unrolls)
            v = Y[yx + i, j]
            Z[i, j] = v
            s += v * v
            if i < N_DOF and (v > limit or v < -limit):
                failed = True
        for i in range(N_STATE, c.nx):  # the lag states of aero="unsteady"
            v = Y[yx + i, j]
            Z[i, j] = v
            s += v * v
        terminated[j] = failed or not s <= bound2
    if c.z_tau >= 0:
        for i in range(c.n):
            Z[c.z_tau + i] = Y[c.y_tau + i]


@numba.njit(cache=True, nogil=True)
def advance(c: np.record, W: np.ndarray) -> None:  # pragma: no cover (compiled)
    """Every wing to its next step: the Dryden filter ``g_{k+1} = Phi g_k + L eta_k`` (``eta_k`` the step's two
    turbulence normals), the step count, and the normals of the new step (:func:`draw_noise`)."""
    for j in range(W.shape[0]):
        w = W[j]
        if c.gust_kind == GUST_DRYDEN:
            d = w.dryden
            e0, e1 = w.noise[c.eta], w.noise[c.eta + 1]
            g0, g1 = w.gust[0], w.gust[1]
            w.gust[0] = (d[2] * g0 + d[3] * g1) + (d[6] * e0 + d[7] * e1)
            w.gust[1] = (d[4] * g0 + d[5] * g1) + (d[8] * e0 + d[9] * e1)
        w.steps += 1
        draw_noise(c, w)


@numba.njit(cache=True, nogil=True)
def draw_noise(c: np.record, w: np.record) -> None:  # pragma: no cover (compiled)
    """The normals of the wing's current step (a function of its episode's key and the step)."""
    if c.n_noise > 0:
        row_into(w.key, w.steps, w.noise[: c.n_noise])


@numba.njit(cache=True, nogil=True)
def observe(c: np.record, W: np.ndarray, idx: np.ndarray, Y: FloatArray, obs: np.ndarray) -> None:  # pragma: no cover
    """``obs[r]`` (float32) := the channels ``Y[:, r]`` plus ``noise_std`` times the current normals of wing
    ``idx[r]``, clipped to ``low..high`` (NaN stays NaN)."""
    std, low, high = c.noise_std, c.low, c.high
    for r in range(idx.shape[0]):
        noise = W[idx[r]].noise
        for i in range(c.obs_dim):
            v = Y[i, r]
            if c.noisy:
                v = v + std[i] * noise[i]
            obs[r, i] = min(max(v, low[i]), high[i]) if v == v else v


@numba.njit(cache=True, nogil=True)
def nonlinear_rows(
    c: np.record, H: FloatArray, X: FloatArray, torque: FloatArray, Y: FloatArray
) -> None:  # pragma: no cover (compiled)
    """The next states ``X`` (nx, N) of the unlinearized dynamics and their channels ``H [x; torque]`` into ``Y``.
    A next state that is not finite (the structure failed long ago) keeps the linear plant's rows. (The wings
    are the inner loops, which vectorize; each channel's sum in ascending order.)"""
    nx, N, yx = X.shape[0], X.shape[1], c.y_x
    finite = np.ones(N, dtype=np.bool_)
    for i in range(nx):
        for j in range(N):
            finite[j] = finite[j] & (abs(X[i, j]) < np.inf)  # (not NaN, not infinite)
    for i in range(nx):
        for j in range(N):
            Y[yx + i, j] = X[i, j] if finite[j] else Y[yx + i, j]
    s = np.empty(N)
    for i in range(c.n_channels):
        for j in range(N):
            s[j] = 0.0
        for k in range(nx):
            h = H[i, k]
            for j in range(N):
                s[j] += h * X[k, j]
        for t in range(c.n):
            h = H[i, nx + t]
            for j in range(N):
                s[j] += h * torque[t, j]
        for j in range(N):
            Y[i, j] = s[j] if finite[j] else Y[i, j]


# --- a step -------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def inputs(rec: np.ndarray, W: np.ndarray, P: Plant, A: np.ndarray, O: Outputs) -> bool:  # pragma: no cover
    """Steps 1-4 of the module docstring for every wing from the actions ``A`` (N, n); ``False`` (and nothing done)
    if an action is not finite."""
    if not finite_actions(A):
        return False
    c = rec[0]
    Z = P.Z
    actions_in(c, A, Z, O.cmd)
    costs(c, Z, O.cost)
    actuator_path(c, W, Z, O.cmd)
    gust_in(c, W, Z)
    n_own = P.T.shape[1]
    product(P.T, Z, c.k_used, O.Y, 0)
    product(P.S, Z, c.k_used, O.Y, n_own)
    torque_out(c, Z, O.Y, O.cmd, O.torque)
    return True


@numba.njit(cache=True, nogil=True)
def outputs(rec: np.ndarray, W: np.ndarray, P: Plant, every: np.ndarray, O: Outputs) -> None:  # pragma: no cover
    """Steps 5-7 of the module docstring (``every``: the wings' indices ``0..N-1``)."""
    c = rec[0]
    state_out(c, P.Z, O.Y, O.terminated)
    advance(c, W)
    observe(c, W, every, O.Y, O.obs)


@numba.njit(cache=True, nogil=True)
def step_linear(
    rec: np.ndarray, W: np.ndarray, P: Plant, A: np.ndarray, every: np.ndarray, O: Outputs
) -> bool:  # pragma: no cover (compiled)
    """One step of the linear plant (:func:`inputs`, then :func:`outputs`); ``False`` if an action is not finite."""
    if not inputs(rec, W, P, A, O):
        return False
    outputs(rec, W, P, every, O)
    return True


@numba.njit(cache=True, nogil=True)
def outputs_nonlinear(
    rec: np.ndarray, W: np.ndarray, P: Plant, H: FloatArray, X: FloatArray, every: np.ndarray, O: Outputs
) -> None:  # pragma: no cover (compiled)
    """The rest of a step of the unlinearized dynamics from their next states ``X`` (nx, N): their rows, then 5-7."""
    nonlinear_rows(rec[0], H, X, O.torque, O.Y)
    outputs(rec, W, P, every, O)


@numba.njit(cache=True, nogil=True)
def start_noise(rec: np.ndarray, W: np.ndarray, idx: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The normals of step 0 of the wings ``idx`` (just started)."""
    c = rec[0]
    for r in range(idx.shape[0]):
        draw_noise(c, W[idx[r]])
