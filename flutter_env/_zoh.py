r"""Per-episode plants of a batch, compiled (numba), one wing per column.

:func:`first_order_columns` assembles the first-order matrices ``[A, B, G]`` of ``k`` wings
from their second-order coefficients, :func:`zoh_columns` the top block rows ``[Ad, Bd]`` of
``expm([[A, B], [0, 0]] dt)`` (see :func:`flutter_env.model.discretize`). With numpy, each
product is a loop over tiny matrices (8 x 8 times 8 x 13); here the members are the innermost
axis (``(n, n + m, k)``), so every product is a vectorized loop over the members. Each
member's arithmetic is its own (the same sums in the same order, its own squarings), so a
member's result does not depend on the others in the batch.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from flutter_env.arrays import FloatArray

__all__ = ["first_order_columns", "zoh_columns"]


@numba.njit(cache=True, nogil=True)
def first_order_columns(
    Minv: FloatArray,
    C0: FloatArray,
    C1: FloatArray,
    K0: FloatArray,
    K2: FloatArray,
    b1: FloatArray,
    u: FloatArray,
    act: np.ndarray,
    T: FloatArray,
) -> None:  # pragma: no cover
    """``T[:, :, w] = [A, B, G]`` (8, 8 + m + 1) of wing ``w`` at speed ``u[w]``: ``A = [[0, I], [-M^-1 K,
    -M^-1 C]]``, ``K = K0 + u^2 K2``, ``C = C0 + u C1``, ``B`` the columns ``act`` of ``[0; M^-1]``,
    ``G = [0; u M^-1 b1]``. The coefficient arrays (4, 4) or (4,) have a leading axis of 1 (every wing's) or k."""
    k = u.shape[0]
    m = act.shape[0]
    T[:] = 0.0
    for w in range(k):
        iM = w if Minv.shape[0] > 1 else 0
        iC0 = w if C0.shape[0] > 1 else 0
        iC1 = w if C1.shape[0] > 1 else 0
        iK0 = w if K0.shape[0] > 1 else 0
        iK2 = w if K2.shape[0] > 1 else 0
        ib = w if b1.shape[0] > 1 else 0
        uw = u[w]
        uu = uw * uw
        for i in range(4):
            T[i, 4 + i, w] = 1.0
        for r in range(4):
            for c in range(4):  # -M^-1 K and -M^-1 C, summed in ascending order
                sk = -Minv[iM, r, 0] * (K0[iK0, 0, c] + uu * K2[iK2, 0, c])
                sc = -Minv[iM, r, 0] * (C0[iC0, 0, c] + uw * C1[iC1, 0, c])
                for q in range(1, 4):
                    sk += -Minv[iM, r, q] * (K0[iK0, q, c] + uu * K2[iK2, q, c])
                    sc += -Minv[iM, r, q] * (C0[iC0, q, c] + uw * C1[iC1, q, c])
                T[4 + r, c, w] = sk
                T[4 + r, 4 + c, w] = sc
            for j in range(m):
                T[4 + r, 8 + j, w] = Minv[iM, r, act[j]]
            g = Minv[iM, r, 0] * b1[ib, 0]
            for q in range(1, 4):
                g += Minv[iM, r, q] * b1[ib, q]
            T[4 + r, 8 + m, w] = uw * g


@numba.njit(cache=True, nogil=True)
def _top_product(A: FloatArray, B: FloatArray, n: int, out: FloatArray) -> None:  # pragma: no cover (compiled)
    """``out[:, :, w] = A[:, :n, w] @ B[:, :, w]`` for every member ``w`` (all ``(n, n + m, k)``)."""
    rows, cols, k = B.shape
    if n == 8:  # (the structural plant: a fixed inner length, unrolled, so the loop over members vectorizes)
        for r in range(rows):
            for c in range(cols):
                for w in range(k):
                    acc = A[r, 0, w] * B[0, c, w]
                    for q in range(1, 8):
                        acc += A[r, q, w] * B[q, c, w]
                    out[r, c, w] = acc
        return
    for r in range(rows):
        for c in range(cols):
            for w in range(k):
                out[r, c, w] = A[r, 0, w] * B[0, c, w]
            for q in range(1, n):
                for w in range(k):
                    out[r, c, w] += A[r, q, w] * B[q, c, w]


@numba.njit(cache=True, nogil=True)
def _taylor(T1: FloatArray, s: np.ndarray, coef: FloatArray, E: FloatArray) -> None:  # pragma: no cover
    """``E`` from scaled ``T1 = [A, B] dt 2^-s`` (both (n, n + m, k)): the degree-15 Taylor polynomial in
    Paterson-Stockmeyer form (``X, X^2, X^3, X^4``, Horner in ``X^4``; ``coef`` (4, 4) the coefficients
    ``1/j!`` by fours), then ``s[w]`` squarings of member ``w`` (top rows of ``[[P, Q], [0, I]]^2``:
    ``P [P, Q] + [0, Q]``)."""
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
                    E[r, c, w] = P[r, c, w] + (
                        (coef[j, 1] * T1[r, c, w] + coef[j, 2] * T2[r, c, w] + coef[j, 3] * T3[r, c, w]) + d
                    )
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


@numba.njit(cache=True, nogil=True)
def zoh_columns(
    T: FloatArray, dt: float, coef: FloatArray, bound: float, chunk: int, E: FloatArray
) -> None:  # pragma: no cover (compiled)
    """Top rows ``E`` (n, n + m, k) of ``expm([[A, B], [0, 0]] dt)`` of the members ``T = [A, B]`` (n, n + m, k).

    In passes of ``chunk`` members (the work arrays stay in the cache): ``[A, B] dt``, scaled per
    member by the fewest halvings ``s`` that bring its 1-norm (the largest column sum, that of the
    whole ``[[A, B], [0, 0]] dt``) to ``bound`` (exact: powers of two), then :func:`_taylor`.
    """
    n, cols, k = T.shape
    for j0 in range(0, k, chunk):
        kc = min(chunk, k - j0)
        X = np.empty((n, cols, kc))
        for r in range(n):
            for c in range(cols):
                for w in range(kc):
                    X[r, c, w] = T[r, c, j0 + w] * dt
        s = np.zeros(kc, dtype=np.int64)
        for w in range(kc):
            norm = 0.0
            for c in range(cols):
                col = abs(X[0, c, w])
                for r in range(1, n):
                    col += abs(X[r, c, w])
                norm = max(norm, col)
            if norm > bound:  # s = ceil(log2(norm / bound)), exactly
                f, e = math.frexp(norm / bound)
                s[w] = e - 1 if f == 0.5 else e
                h = math.ldexp(1.0, -s[w])
                for r in range(n):
                    for c in range(cols):
                        X[r, c, w] *= h
        Ec = np.empty_like(X)
        _taylor(X, s, coef, Ec)
        for r in range(n):
            for c in range(cols):
                for w in range(kc):
                    E[r, c, j0 + w] = Ec[r, c, w]
