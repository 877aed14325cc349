r"""One wing's step of the linear plant in one compiled call (numba).

:meth:`Kernel.step_one <flutter_env.plant.kernel.Kernel.step_one>` steps one wing of the
*linear* plant through :func:`step_linear`: the actuator path (delay line, rate limit, fault),
the Dryden filter, the product ``y = F z`` of the module docstring of
:mod:`~flutter_env.plant.kernel`, the rewards' sums of squares, the termination test and the
noisy, clipped float32 observation, where Python floats and numpy calls on 4- to 30-vectors
cost more than the arithmetic. It is the arithmetic of the vector env's
:meth:`~flutter_env.plant.kernel.ManyStepper.step`, one column at a time (the two agree to
rounding, ``tests/test_vector_env.py``). The unlinearized dynamics keep the Python-float step.

Everything :func:`step_linear` needs that a configuration fixes is in two small tables built once
per kernel (:func:`tables`); a wing's episode state is a few arrays (:class:`LinearWing`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF, N_STATE

if TYPE_CHECKING:
    from flutter_env.plant.kernel import Layout

__all__ = ["LinearWing", "step_linear", "tables"]

# slots of the integer table
_N, _Z_TAU, _Z_A, _Z_V, _Z_W, _OBS, _Y_X, _Y_TAU, _Q0, _Q1, _R0, _R1, _DELAY, _RATE, _FAULT, _FIDX, _DRYDEN, \
    _NOISY, _ETA = range(19)  # fmt: skip
#: fault kinds in the integer table
FAULT_NONE, FAULT_STUCK, FAULT_LOSS = 0, 1, 2


def tables(L: Layout, *, delay: int, rate: bool, fault_kind: int, fault_index: int, dryden: bool,
           noisy: bool, n_sensor_noise: int, angle_limit: float, obs_bound: float, state_bound: float,
           effectiveness: float) -> tuple[np.ndarray, FloatArray]:  # fmt: skip
    """The integer and the float table of one configuration (``L``: the kernel's layout of the step)."""
    ints = np.zeros(19, dtype=np.int64)
    ints[_N] = L.n
    ints[_Z_TAU] = L.z_tau.start if L.lag else -1
    ints[_Z_A] = L.z_a.start
    ints[_Z_V] = L.z_v.start if L.pipeline else -1
    ints[_Z_W] = L.z_w
    ints[_OBS] = L.obs_dim
    ints[_Y_X] = L.y_x.start
    ints[_Y_TAU] = L.y_tau.start if L.lag else -1
    ints[_Q0], ints[_Q1] = L.y_cost_q.start, L.y_cost_q.stop
    ints[_R0], ints[_R1] = L.y_cost_r.start, L.y_cost_r.stop
    ints[_DELAY], ints[_RATE], ints[_FAULT], ints[_FIDX] = delay, int(rate), fault_kind, fault_index
    ints[_DRYDEN], ints[_NOISY], ints[_ETA] = int(dryden), int(noisy), n_sensor_noise
    floats = np.array([angle_limit, obs_bound, state_bound**2, effectiveness])
    return ints, floats


@dataclass
class LinearWing:
    """A wing's episode state for :func:`step_linear` (arrays it updates in place).

    ``z``: the product's input ``[x, a, w, 1]``, with an actuator model or faults ``[x, tau (a lag), v, w, 1, a]``
    (the kernel's ``Layout``; its ``x``, ``tau`` and ``v`` the current
    ones); ``delay`` the ring of commands not yet applied (its ``head`` the oldest); ``rate`` the
    rate limiter's last output; ``gust`` the Dryden filter's state and ``coef`` its ``c, Phi, L``.
    """

    z: FloatArray
    delay: FloatArray
    rate: FloatArray
    gust: FloatArray
    coef: FloatArray
    noise: FloatArray  # the normals of the current NOISE_CHUNK steps (NOISE_CHUNK, n_noise), a row per step
    head: int = 0


@numba.njit(cache=True, nogil=True)
def step_linear(F: FloatArray, z: FloatArray, a: FloatArray, w_held: float, fault_on: bool, k: int,
                delay: FloatArray, head: int, rate_out: FloatArray, gust: FloatArray, coef: FloatArray,
                noise: FloatArray, noise_next: FloatArray, mt: FloatArray, rate: FloatArray, std: FloatArray,
                low: FloatArray, high: FloatArray, ints: np.ndarray, floats: FloatArray, y: FloatArray,
                cmd: FloatArray, obs: np.ndarray) -> tuple[float, float, bool, int]:  # pragma: no cover (compiled)
    """One step of one wing from its clipped action ``a``; returns ``(state cost, control cost,
    terminated, the delay ring's new head)`` and fills ``y = F z``, ``cmd`` (the commanded torque)
    and ``obs``; ``z`` becomes the next step's (its ``a``, ``v`` and ``w`` those of this step until then).

    ``w_held``: the gust of the step when it is not Dryden's (a 1-cosine's value, or 0);
    ``noise`` this chunk of normals (row ``k``), ``noise_next`` the one of step ``k + 1`` (the same
    array but at a chunk's end).
    """
    n, za, zv, zw = ints[_N], ints[_Z_A], ints[_Z_V], ints[_Z_W]
    chunk = noise.shape[0]
    for i in range(n):
        z[za + i] = a[i]
        cmd[i] = mt[i] * a[i]
    if zv >= 0:  # the actuator path: delay line, rate limit, fault
        d = ints[_DELAY]
        for i in range(n):
            c = cmd[i]
            if d > 0:
                oldest = delay[head, i]
                delay[head, i] = c
                c = oldest
            if ints[_RATE]:
                p = rate_out[i]
                r = rate[i]
                step = c - p
                c = p + (r if step > r else (-r if step < -r else step))
                rate_out[i] = c
            if fault_on and i == ints[_FIDX]:
                if ints[_FAULT] == FAULT_STUCK:
                    c = z[zv + i]  # the last applied input
                elif ints[_FAULT] == FAULT_LOSS:
                    c = floats[3] * c
            z[zv + i] = c
        if d > 0:
            head = (head + 1) % d
    if ints[_DRYDEN]:
        z[zw] = coef[0] * gust[0] + coef[1] * gust[1]
    else:
        z[zw] = w_held
    rows, cols = F.shape
    for r_ in range(rows):
        s = 0.0
        for j in range(cols):
            s += F[r_, j] * z[j]
        y[r_] = s
    state_cost = 0.0
    for r_ in range(ints[_Q0], ints[_Q1]):
        state_cost += y[r_] * y[r_]
    control_cost = 0.0
    for r_ in range(ints[_R0], ints[_R1]):
        control_cost += y[r_] * y[r_]
    if not state_cost < 1e300:  # (overflowed, or not finite: an infinite cost)
        state_cost = np.inf
    if not control_cost < 1e300:
        control_cost = np.inf
    # the next state (and lag state) into z; termination: an angle beyond the limit, or not finite
    yx = ints[_Y_X]
    norm2 = 0.0
    terminated = False
    for i in range(N_STATE):
        v = y[yx + i]
        z[i] = v
        norm2 += v * v
        if i < N_DOF and (v > floats[0] or v < -floats[0]):
            terminated = True
    if not norm2 <= floats[2]:  # (NaN compares false)
        terminated = True
    if ints[_Z_TAU] >= 0:
        for i in range(n):
            z[ints[_Z_TAU] + i] = y[ints[_Y_TAU] + i]
    if ints[_DRYDEN]:  # the turbulence state of the next step (row k's two normals after the sensors')
        e0, e1 = noise[k % chunk, ints[_ETA]], noise[k % chunk, ints[_ETA] + 1]
        g0, g1 = gust[0], gust[1]
        gust[0] = (coef[2] * g0 + coef[3] * g1) + (coef[6] * e0 + coef[7] * e1)
        gust[1] = (coef[4] * g0 + coef[5] * g1) + (coef[8] * e0 + coef[9] * e1)
    # the observation: noise of row k + 1; cast, clipped only if a channel is outside +-OBS_BOUND
    m = ints[_OBS]
    bound = floats[1]
    inside = True
    row = (k + 1) % chunk
    for i in range(m):
        v = y[i]
        if ints[_NOISY]:
            v = v + std[i] * noise_next[row, i]
        if not (v <= bound and v >= -bound):
            inside = False
        obs[i] = v
    if not inside:
        for i in range(m):
            v = y[i] + std[i] * noise_next[row, i] if ints[_NOISY] else y[i]
            obs[i] = min(max(v, low[i]), high[i]) if v == v else v
    return state_cost, control_cost, terminated, head
