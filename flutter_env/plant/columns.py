"""The elementwise passes of the vector env's step over its wing columns, compiled (numba).

:meth:`~flutter_env.plant.kernel.ManyStepper.step` makes a dozen passes over (n, N) arrays around
its one matrix product (action copy and clip, control cost, torque, state copy, termination test,
state cost); at N = 4096 each numpy pass costs as much as its arithmetic many times over. For the
linear plant with scalar cost weights they are compiled: without an actuator model, noise or
turbulence, :func:`actions_in` and :func:`states_out` (the arithmetic of the numpy passes: the
same sums in the same order); otherwise :func:`inputs_in` and :func:`outputs_out`, which add the
actuator path, the Dryden filter, the next step's noise normals and the noisy observation, per
wing the arithmetic of the one-wing step (:func:`~flutter_env.plant.onewing.step_linear`). Also
here: the per-wing product (:func:`product_each`), the copies of a batch's own rows, a reset
(:func:`start_columns`, :func:`reset_rows`) and the actions' finiteness test.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF
from flutter_env.plant.noise import _FI, _KI, _WI, _row, next_rows
from flutter_env.plant.onewing import (
    _DELAY,
    _DRYDEN,
    _ETA,
    _FAULT,
    _FIDX,
    _N,
    _NOISY,
    _OBS,
    _RATE,
    _Y_TAU,
    _Y_X,
    _Z_A,
    _Z_TAU,
    _Z_V,
    _Z_W,
    FAULT_STUCK,
)

__all__ = ["actions_in", "columns_from_rows", "finite", "held_into", "inputs_in", "observe_at", "outputs_out",
           "product_each", "reset_rows", "scatter_rows", "start_columns", "states_out"]


@numba.njit(cache=True, nogil=True)
def actions_in(A: np.ndarray, Z: FloatArray, za: int, mt: FloatArray, r_w: float, control_cost: FloatArray,
               torque: FloatArray) -> None:  # pragma: no cover (compiled)
    """The clipped actions ``A`` (N, n) into rows ``za..za+n`` of ``Z``; ``r_w |a|^2`` into ``control_cost``,
    ``max_torque * a`` into ``torque`` (N, n). (Actuator by actuator over all wings, which vectorizes;
    each wing's sum in ascending order.)"""
    N, n = A.shape
    s = control_cost  # (the sums of squares, scaled at the end)
    for j in range(N):
        s[j] = 0.0
    for i in range(n):
        m = mt[i]
        for j in range(N):
            a = min(max(np.float64(A[j, i]), -1.0), 1.0)  # (finite: checked; min/max without a branch)
            Z[za + i, j] = a
            s[j] += a * a
            torque[j, i] = a * m
    for j in range(N):
        s[j] = r_w * s[j]


@numba.njit(cache=True, nogil=True)
def states_out(Y: FloatArray, yx: int, Z: FloatArray, n_dof: int, limit: float, bound2: float, q_w: float,
               terminated: np.ndarray, next_cost: FloatArray) -> None:  # pragma: no cover (compiled)
    """The next states (rows ``yx..yx+8`` of ``Y``) into rows ``0..8`` of ``Z``; ``terminated``: an angle
    beyond ``limit`` or ``|x|^2`` not ``<= bound2``; ``next_cost = q_w |x|^2``. (Row by row over all wings,
    which vectorizes; each wing's sum in ascending order as before.)"""
    N = Y.shape[1]
    s = next_cost  # (the sums of squares, scaled at the end)
    big = np.zeros(N)
    for j in range(N):
        s[j] = 0.0
    for i in range(8):
        for j in range(N):
            v = Y[yx + i, j]
            Z[i, j] = v
            s[j] += v * v
            if i < n_dof:
                big[j] = max(big[j], abs(v))
    for j in range(N):
        terminated[j] = big[j] > limit or not s[j] <= bound2
        s[j] = q_w * s[j]


@numba.njit(cache=True, nogil=True)
def product_each(D: FloatArray, Z: FloatArray, k_used: int, Y: FloatArray) -> None:  # pragma: no cover (compiled)
    """Each wing's own product: ``Y[:, j] = D[:k_used, :, j]' Z[:k_used, j]`` (``D`` (>= k_used, n_dyn, N),
    ``Z`` (z_dim, N), ``Y`` (n_dyn, N)), summed over ``k`` in ascending order like the one-wing step."""
    M, N = Y.shape
    for m in range(M):
        for j in range(N):
            Y[m, j] = D[0, m, j] * Z[0, j]
    for k in range(1, k_used):
        for m in range(M):
            for j in range(N):
                Y[m, j] += D[k, m, j] * Z[k, j]


@numba.njit(cache=True, nogil=True)
def held_into(dst: FloatArray, idx: np.ndarray, E: FloatArray, src: np.ndarray,
              scale: FloatArray) -> None:  # pragma: no cover (compiled)  # fmt: skip
    """``dst[idx[w], c, r] = E[r, src[c], w] * scale[c]`` for ``dst`` (N, a, b) (a wing's rows together), the
    columns ``c < len(src)`` and the rows ``r < b``: the step matrix's rows of wings whose rows are their
    zero-order holds ``E`` (b, cols, len(idx))."""
    for w in range(idx.shape[0]):
        i = idx[w]
        for c in range(src.shape[0]):
            j, f = src[c], scale[c]
            for r in range(dst.shape[2]):
                dst[i, c, r] = E[r, j, w] * f


@numba.njit(cache=True, nogil=True)
def scatter_rows(dst: FloatArray, idx: np.ndarray, F: FloatArray) -> None:  # pragma: no cover (compiled)
    """``dst[idx[w], c, r] = F[w, r, c]`` for ``dst`` (N, a, b) and ``F`` (len(idx), >= b, >= a): the first ``a``
    columns of the first ``b`` rows of each wing's ``F``, a wing's together."""
    for w in range(idx.shape[0]):
        i = idx[w]
        for c in range(dst.shape[1]):
            for r in range(dst.shape[2]):
                dst[i, c, r] = F[w, r, c]


@numba.njit(cache=True, nogil=True)
def columns_from_rows(dst: FloatArray, src: FloatArray, idx: np.ndarray) -> None:  # pragma: no cover (compiled)
    """``dst[:, :, j] = src[j]`` for the wings ``j`` in ``idx``, ``dst`` (a, b, N) (a wing a column) and ``src``
    (N, a, b) (a wing's values together), plane by plane of ``dst`` (the few wings' rows of ``src`` stay
    in the cache, where a column of ``dst`` lies on a b lines)."""
    a, b, _ = dst.shape
    for p in range(a):
        for q in range(b):
            for r in range(idx.shape[0]):
                j = idx[r]
                dst[p, q, j] = src[j, p, q]


@numba.njit(cache=True, nogil=True)
def inputs_in(A: np.ndarray, Z: FloatArray, mt: FloatArray, r_w: float, ints: np.ndarray, floats: FloatArray,
              delay: FloatArray, head: int, rate_out: FloatArray, rate: FloatArray, steps: np.ndarray,
              fault_steps: np.ndarray, gust: FloatArray, coef: FloatArray, control_cost: FloatArray,
              cmd: FloatArray) -> None:  # pragma: no cover (compiled)
    """Everything of a step before the product, for every wing ``j`` (a column of ``Z``): the clipped
    actions into ``Z``'s ``a`` rows, ``cmd`` (N, n) the commanded torques, ``r_w |a|^2``, the actuator
    path (the delay ring ``delay`` (d, n, N) at slot ``head``, the rate limiter's last outputs
    ``rate_out`` (n, N), the fault from step ``fault_steps``) into the ``v`` rows, and Dryden's gust
    ``c . g`` into the ``w`` row. ``ints``, ``floats``: :func:`flutter_env.plant.onewing.tables`;
    per wing the arithmetic of :func:`~flutter_env.plant.onewing.step_linear` (the actuator path with
    the loop over wings inside, so that it vectorizes)."""
    N, n = A.shape
    zv, zw = ints[_Z_V], ints[_Z_W]
    d, has_rate, fault, fidx, dryden = ints[_DELAY], ints[_RATE], ints[_FAULT], ints[_FIDX], ints[_DRYDEN]
    actions_in(A, Z, ints[_Z_A], mt, r_w, control_cost, cmd)
    if zv >= 0:  # (over the wings inside: rows of Z, of the ring and of the limiter)
        for i in range(n):
            v = Z[zv + i]  # the last input until overwritten below
            ring = delay[head, i] if d > 0 else v  # (no ring without a delay)
            r = rate[i]
            for j in range(N):
                c = cmd[j, i]
                if d > 0:  # the oldest command leaves the delay ring, this one enters it
                    oldest = ring[j]
                    ring[j] = c
                    c = oldest
                if has_rate:
                    p = rate_out[i, j]
                    c = p + min(max(c - p, -r), r)  # (no branch: random commands would mispredict it)
                    rate_out[i, j] = c
                if fault != 0 and i == fidx and steps[j] >= fault_steps[j]:
                    c = v[j] if fault == FAULT_STUCK else floats[3] * c  # stuck: the last input
                v[j] = c
    if dryden:
        for j in range(N):
            Z[zw, j] = coef[j, 0] * gust[j, 0] + coef[j, 1] * gust[j, 1]


@numba.njit(cache=True, nogil=True)
def outputs_out(Y: FloatArray, Z: FloatArray, ints: np.ndarray, floats: FloatArray, q_w: float,
                steps: np.ndarray, gust: FloatArray, coef: FloatArray, noise: FloatArray, keys: np.ndarray,
                resetting: np.ndarray, std: FloatArray, low: FloatArray, high: FloatArray, terminated: np.ndarray,
                next_cost: FloatArray, obs: np.ndarray, torque: FloatArray) -> None:  # pragma: no cover (compiled)
    """Everything of a step after the product ``Y = F Z`` (n_dyn, N), for every wing ``j``: the next state
    (and lag state) into ``Z``, the termination test, ``q_w |x|^2``, Dryden's state to the next step
    (with the wing's normals of step ``steps[j]``, ``noise[j]``), then the normals of the next step into
    ``noise[j]`` (not for wings in ``resetting``, a bool per wing: their next episode's come with it) and
    the noisy, clipped float32 observation ``obs`` (N, obs_dim) with them. ``noise`` (N, n_noise),
    ``keys`` (N,) the episodes' noise keys (:mod:`flutter_env.plant.noise`). With a lag, ``torque`` (N, n)
    gets the next lag state (the applied torque)."""
    N = Y.shape[1]
    n, ztau, ytau, m = ints[_N], ints[_Z_TAU], ints[_Y_TAU], ints[_OBS]
    dryden, noisy, eta = ints[_DRYDEN], ints[_NOISY], ints[_ETA]
    fresh = noise.shape[1] > 0
    states_out(Y, ints[_Y_X], Z, N_DOF, floats[0], floats[2], q_w, terminated, next_cost)
    if ztau >= 0:
        for i in range(n):
            for j in range(N):
                v = Y[ytau + i, j]
                Z[ztau + i, j] = v
                torque[j, i] = v
    if dryden:
        for j in range(N):
            e0, e1 = noise[j, eta], noise[j, eta + 1]
            g0, g1 = gust[j, 0], gust[j, 1]
            gust[j, 0] = (coef[j, 2] * g0 + coef[j, 3] * g1) + (coef[j, 6] * e0 + coef[j, 7] * e1)
            gust[j, 1] = (coef[j, 4] * g0 + coef[j, 5] * g1) + (coef[j, 8] * e0 + coef[j, 9] * e1)
    if fresh:
        next_rows(keys, steps, resetting, noise)
    for i in range(m):  # (row by row over all wings: it vectorizes)
        sd, lo, hi = std[i], low[i], high[i]
        for j in range(N):
            v = Y[i, j]
            if noisy:
                v = v + sd * noise[j, i]
            obs[j, i] = min(max(v, lo), hi) if v == v else v


@numba.njit(cache=True, nogil=True)
def _exponents_below(bits: np.ndarray, mask: Any) -> bool:  # pragma: no cover (compiled)
    """Is no entry's exponent field (``bits & mask``, ``mask`` of the type of ``bits``) all ones, i.e. every
    float finite? (An integer maximum in that type, which vectorizes.)"""
    top = mask ^ mask
    for t in range(bits.shape[0]):
        top = max(top, bits[t] & mask)
    return top != mask


def finite(A: np.ndarray) -> bool:
    """Is every entry of the numeric array ``A`` finite? (Integers always are; float32 and float64 by their
    exponent bits, compiled; other floats, which numba does not take, with numpy.)"""
    if A.dtype.kind in "iub":
        return True
    flat = np.ascontiguousarray(A).reshape(-1)
    if flat.dtype == np.float32:
        return bool(_exponents_below(flat.view(np.uint32), np.uint32(0x7F800000)))
    if flat.dtype == np.float64:
        return bool(_exponents_below(flat.view(np.uint64), np.uint64(0x7FF0000000000000)))
    return bool(np.isfinite(flat).all())


@numba.njit(cache=True, nogil=True)
def observe_at(Y: FloatArray, idx: np.ndarray, noise: FloatArray, std: FloatArray, low: FloatArray,
               high: FloatArray, noisy: bool, obs: np.ndarray) -> None:  # pragma: no cover (compiled)
    """``obs[j]`` (float32) := the rows ``Y[:m, j]`` plus ``std`` times the wing's current normals (if
    ``noisy``), clipped to ``low..high``, for the wings ``j`` in ``idx`` (the one-wing reset's arithmetic)."""
    m = obs.shape[1]
    for r in range(idx.shape[0]):
        j = idx[r]
        for i in range(m):
            v = Y[i, j]
            if noisy:
                v = v + std[i] * noise[j, i]
            obs[j, i] = min(max(v, low[i]), high[i]) if v == v else v


@numba.njit(cache=True, nogil=True)
def start_columns(idx: np.ndarray, x0: FloatArray, u: FloatArray, u_obs: FloatArray, normals: FloatArray,
                  L0: FloatArray, coef: FloatArray, keys: np.ndarray, ints: np.ndarray, Z: FloatArray,
                  W_u: FloatArray, W_u_obs: FloatArray, gust: FloatArray, W_coef: FloatArray, steps: np.ndarray,
                  W_keys: np.ndarray, noise: FloatArray, rate_out: FloatArray, applied: FloatArray,
                  delay: FloatArray) -> None:  # pragma: no cover (compiled)
    """New episodes in the wings ``idx`` (their rows ``r`` of ``x0`` (k, 8), ``u``, ``u_obs``, ``keys``), in
    one pass instead of a numpy assignment per array: the state into ``Z``, a zero lag state, actuator
    input, rate limiter output and delay ring, step 0, the speeds, the noise key and the normals of
    step 0 (if ``noise`` has columns), and with turbulence (``normals`` (k, 2), else no columns) Dryden's
    first state ``L0 n`` and the compiled step's filter ``coef``: rows (m, 4) and (m, 10) of ``L0`` and
    ``coef``, one per start or (m = 1) one for all (the single env's arithmetic: ``Wing.start_one``)."""
    n, ztau, zv = ints[_N], ints[_Z_TAU], ints[_Z_V]
    fresh = noise.shape[1] > 0
    for r in range(idx.shape[0]):
        j = idx[r]
        for i in range(8):
            Z[i, j] = x0[r, i]
        for i in range(n):
            if ztau >= 0:
                Z[ztau + i, j] = 0.0
            if zv >= 0:
                Z[zv + i, j] = 0.0  # (the last applied input, which a stuck actuator holds)
            rate_out[i, j] = 0.0
            applied[i, j] = 0.0
            for h in range(delay.shape[0]):
                delay[h, i, j] = 0.0
        W_u[j], W_u_obs[j] = u[r], u_obs[r]
        steps[j] = 0
        if normals.shape[1] > 0:
            q = r if L0.shape[0] > 1 else 0
            n0, n1 = normals[r, 0], normals[r, 1]
            gust[j, 0] = L0[q, 0] * n0 + L0[q, 1] * n1
            gust[j, 1] = L0[q, 2] * n0 + L0[q, 3] * n1
            for i in range(10):
                W_coef[j, i] = coef[q, i]
        if fresh:
            W_keys[j] = keys[r]
            _row(keys[r], 0, noise[j], _KI, _WI, _FI)


@numba.njit(cache=True, nogil=True)
def reset_rows(idx: np.ndarray, chan: FloatArray, Z: FloatArray, Y: FloatArray, yx: int, q_w: float,
               next_cost: FloatArray, rewards: FloatArray, terminated: np.ndarray, truncated: np.ndarray,
               step_mask: np.ndarray, noise: FloatArray, std: FloatArray, low: FloatArray, high: FloatArray,
               noisy: bool, obs: np.ndarray) -> None:  # pragma: no cover (compiled)
    """A step's outputs for the wings ``idx`` that began new episodes after it (their states ``x0`` in
    ``Z``): ``x0`` into rows ``yx..yx+8`` of ``Y``, the reset observation rows ``chan[r]`` (k, obs_dim) into
    its first rows (``chan`` without columns where the observation is the state itself, ``yx = 0``),
    ``q_w |x0|^2`` into ``next_cost``, a reward of 0, not terminated, not truncated, not in ``step_mask``;
    the float32 observations ``obs`` (:func:`observe_at`) unless it has no rows."""
    m = chan.shape[1]
    for r in range(idx.shape[0]):
        j = idx[r]
        for i in range(m):
            Y[i, j] = chan[r, i]
        s = 0.0
        for i in range(8):  # (after the observation rows: with the state observed, the state rows are x0 itself)
            v = Z[i, j]
            Y[yx + i, j] = v
            s += v * v
        next_cost[j] = q_w * s
        rewards[j] = 0.0
        terminated[j] = False
        truncated[j] = False
        step_mask[j] = False
    if obs.shape[0] > 0:
        observe_at(Y, idx, noise, std, low, high, noisy, obs)
