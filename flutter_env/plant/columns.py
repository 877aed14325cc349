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

__all__ = ["actions_in", "states_out"]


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
