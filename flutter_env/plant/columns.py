"""The elementwise passes of the vector env's step over its wing columns, compiled (numba).

:meth:`~flutter_env.plant.kernel.ManyStepper.step` makes a dozen passes over (n, N) arrays around
its one matrix product (action copy and clip, control cost, torque, state copy, termination test,
state cost); at N = 4096 each numpy pass costs as much as its arithmetic many times over. For the
step without an actuator model and with scalar cost weights, :func:`actions_in` and
:func:`states_out` make them in two passes, with the arithmetic of the numpy ones (the same sums
in the same order).
"""

from __future__ import annotations

import numba
import numpy as np

from flutter_env.arrays import FloatArray

__all__ = ["actions_in", "gather_columns", "product_each", "scatter_columns", "states_out"]


@numba.njit(cache=True, nogil=True)
def actions_in(A: np.ndarray, Z: FloatArray, za: int, mt: FloatArray, r_w: float, control_cost: FloatArray,
               torque: FloatArray) -> None:  # pragma: no cover (compiled)
    """The clipped actions ``A`` (N, n) into rows ``za..za+n`` of ``Z``; ``r_w |a|^2`` into ``control_cost``,
    ``max_torque * a`` into ``torque`` (N, n)."""
    N, n = A.shape
    for j in range(N):
        s = 0.0
        for i in range(n):
            a = np.float64(A[j, i])
            a = 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)
            Z[za + i, j] = a
            s += a * a
            torque[j, i] = a * mt[i]
        control_cost[j] = r_w * s


@numba.njit(cache=True, nogil=True)
def states_out(Y: FloatArray, yx: int, Z: FloatArray, n_dof: int, limit: float, bound2: float, q_w: float,
               terminated: np.ndarray, next_cost: FloatArray) -> None:  # pragma: no cover (compiled)
    """The next states (rows ``yx..yx+8`` of ``Y``) into rows ``0..8`` of ``Z``; ``terminated``: an angle
    beyond ``limit`` or ``|x|^2`` not ``<= bound2``; ``next_cost = q_w |x|^2``."""
    N = Y.shape[1]
    for j in range(N):
        s = 0.0
        bad = False
        for i in range(8):
            v = Y[yx + i, j]
            Z[i, j] = v
            s += v * v
            if i < n_dof and (v > limit or v < -limit):
                bad = True
        terminated[j] = bad or not s <= bound2
        next_cost[j] = q_w * s


@numba.njit(cache=True, nogil=True)
def product_each(D: FloatArray, Z: FloatArray, k_used: int, Y: FloatArray) -> None:  # pragma: no cover (compiled)
    """Each wing's own product: ``Y[:, j] = D[:k_used, :, j]' Z[:k_used, j]`` (``D`` (z_dim, n_dyn, N),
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
def scatter_columns(dst: FloatArray, idx: np.ndarray, src: FloatArray) -> None:  # pragma: no cover (compiled)
    """``dst[:, :, idx] = src`` for ``dst`` (a, b, N) and ``src`` (a, b, len(idx)) (numpy's fancy assignment
    on the last axis is a slow strided loop)."""
    a, b, k = src.shape
    for r in range(k):
        j = idx[r]
        for p in range(a):
            for q in range(b):
                dst[p, q, j] = src[p, q, r]


@numba.njit(cache=True, nogil=True)
def gather_columns(src: FloatArray, idx: np.ndarray) -> FloatArray:  # pragma: no cover (compiled)
    """``src[:, :, idx]`` (a, b, len(idx)) of ``src`` (a, b, N)."""
    a, b, _ = src.shape
    k = idx.shape[0]
    out = np.empty((a, b, k))
    for r in range(k):
        j = idx[r]
        for p in range(a):
            for q in range(b):
                out[p, q, r] = src[p, q, j]
    return out
