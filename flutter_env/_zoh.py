r"""The batched zero-order hold's Taylor series, compiled (numba), one matrix per column.

:func:`flutter_env.model.discretize` of a stack evaluates the top block rows ``[Ad, Bd]`` of
``expm([[A, B], [0, 0]] dt)`` (see :func:`flutter_env.model._zoh_stack`). With numpy, each of
its products is a loop over tiny matrices (8 x 8 times 8 x 13); here the stack's members are
the innermost axis (``(n, n + m, k)``), so every product is a vectorized loop over the members.
Each member's arithmetic is its own (the same sums in the same order, its own squarings), so a
member's result does not depend on the others in the stack.
"""

from __future__ import annotations

import numba
import numpy as np

from flutter_env.arrays import FloatArray

__all__ = ["zoh_columns"]


@numba.njit(cache=True, nogil=True)
def _top_product(A: FloatArray, B: FloatArray, n: int, out: FloatArray) -> None:  # pragma: no cover (compiled)
    """``out[:, :, w] = A[:, :n, w] @ B[:, :, w]`` for every member ``w`` (all ``(n, n + m, k)``)."""
    rows, cols, k = B.shape
    for r in range(rows):
        for c in range(cols):
            for w in range(k):
                out[r, c, w] = A[r, 0, w] * B[0, c, w]
            for q in range(1, n):
                for w in range(k):
                    out[r, c, w] += A[r, q, w] * B[q, c, w]


@numba.njit(cache=True, nogil=True)
def zoh_columns(T1: FloatArray, s: np.ndarray, coef: FloatArray, E: FloatArray) -> None:  # pragma: no cover
    """Top rows ``E`` (n, n + m, k) of ``expm([[A, B], [0, 0]] dt)`` from ``T1 = [A, B] dt 2^-s`` (n, n + m, k),
    scaled per member by its ``s`` (k,) halvings; ``coef`` (4, 4) the Taylor coefficients ``1/j!`` by fours.

    The degree-15 Taylor polynomial in Paterson-Stockmeyer form (``X, X^2, X^3, X^4``, Horner in
    ``X^4``), then ``s[w]`` squarings of member ``w`` (top rows of ``[[P, Q], [0, I]]^2``: ``P [P, Q] + [0, Q]``).
    """
    n, cols, k = T1.shape
    T2 = np.empty_like(T1)
    T3 = np.empty_like(T1)
    T4 = np.empty_like(T1)
    P = np.empty_like(T1)
    _top_product(T1, T1, n, T2)
    _top_product(T2, T1, n, T3)
    _top_product(T2, T2, n, T4)
    for r in range(n):
        for c in range(cols):
            for w in range(k):
                E[r, c, w] = coef[3, 1] * T1[r, c, w] + coef[3, 2] * T2[r, c, w] + coef[3, 3] * T3[r, c, w]
        for w in range(k):
            E[r, r, w] += coef[3, 0]
    for j in (2, 1, 0):
        _top_product(E, T4, n, P)
        for r in range(n):
            for c in range(cols):
                d = coef[j, 0] if r == c else 0.0
                for w in range(k):
                    E[r, c, w] = P[r, c, w] + ((coef[j, 1] * T1[r, c, w] + coef[j, 2] * T2[r, c, w]
                                                + coef[j, 3] * T3[r, c, w]) + d)  # fmt: skip
    smax = 0
    for w in range(k):
        smax = max(smax, s[w])
    for q in range(smax):
        _top_product(E, E, n, P)
        for r in range(n):
            for c in range(cols):
                for w in range(k):
                    if s[w] > q:
                        E[r, c, w] = P[r, c, w] + E[r, c, w] if c >= n else P[r, c, w]
