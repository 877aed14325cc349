"""Eigen-analysis of the two-plate wing: eigenvalue loci, flutter and divergence speeds.

Everything here works for the open loop (eq. 21) and for a closed loop with
state feedback ``tau = -K x`` (a fixed gain, a gain per speed, or a function
of ``u`` returning one). A closed loop is analysed either in continuous time,
``A(u) - B K``, or, with ``dt``, as the sampled-data loop that the environment
runs: zero-order hold of the torques, ``Ad(u) - Bd(u) K``, whose eigenvalues
``z`` are mapped to ``s = log(z) / dt`` as python-control's ``damp`` does.

Definitions (as in python-control's ``damp``): natural frequency ``|s|`` and
damping ratio ``-Re(s) / |s|``. Stability follows Section 4.2 of the paper:
flutter sets in at the first ``u`` beyond which an eigenvalue with ``Re > 0``
and ``Im != 0`` exists; divergence where a real eigenvalue crosses zero
(eq. 19 for the open loop).

Mode character: for an eigenvector with displacement part ``v`` and rate part
``v'`` (``v' = s v``), the cycle-averaged energy of coordinate ``j`` is
``M_jj |v'_j|^2 + S_jj |v_j|^2`` (``S`` = the springs alone); shares are these
normalized to sum to one. Inertial coupling terms between coordinates are not
assigned to either coordinate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flutter_env.errors import InvalidParameterError
from flutter_env.model import (
    DOF_NAMES,
    N_DOF,
    N_STATE,
    check_actuated,
    check_flow_speed,
    input_matrix,
    mass_matrix,
    state_matrix_polynomial,
    structural_stiffness,
)
from flutter_env.params import WingParams

__all__ = [
    "CriticalSpeeds",
    "EigenSweep",
    "Gain",
    "StabilityMap",
    "critical_speeds",
    "divergence_speed",
    "eigen_sweep",
    "flutter_speed",
    "stability_map",
    "track_branches",
]

#: A state-feedback gain ``tau = -K x``: an (n_act, 8) array, or a function of ``u`` returning one.
Gain = ArrayLike | Callable[[float], ArrayLike]

# Relative size of an imaginary part below which an eigenvalue counts as real
# (a double real eigenvalue perturbed by rounding splits by ~sqrt(eps)).
_IMAG_TOL = 1e-7
# Relative size of a real part below which an eigenvalue counts as neutral, not
# unstable (rounding of eigvals is ~ eps * |A|).
_REAL_TOL = 1e-13
_BISECT_TOL = 1e-12
FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


# ----------------------------------------------------------------------------------------------
# The family of state matrices A_cl(u), open or closed loop, continuous or sampled
# ----------------------------------------------------------------------------------------------


class _Family:
    """State matrices ``u -> A(u) - B K(u)`` (or their sampled-data version) for many ``u`` at once.

    ``A(u) = A0 + u A1 + u^2 A2`` may carry leading batch axes (one per parameter
    set, for :func:`stability_map`); gains do not.
    """

    def __init__(
        self,
        params: Any,
        gain: Gain | None = None,
        actuated: str | Iterable[str] = DOF_NAMES,
        dt: float | None = None,
    ) -> None:
        self.poly = state_matrix_polynomial(params)
        self.dt = None if dt is None else _check_positive("dt", dt)
        self.closed_loop = gain is not None
        self.B: FloatArray | None = None
        self._gain_fn: Callable[[float], ArrayLike] | None = None
        self._gain: FloatArray | None = None
        if gain is not None:
            if self.poly.A0.ndim != 2:
                raise InvalidParameterError("a gain needs a single parameter set")
            self.B = input_matrix(params, check_actuated(actuated))
            if callable(gain):
                self._gain_fn = gain
            else:
                self._gain = _check_gain(gain, self.B.shape[1], None)

    def gains(self, u: FloatArray) -> FloatArray:
        """Gains at speeds ``u`` (1-D), shape ``(len(u), n_act, 8)``."""
        assert self.B is not None
        m = self.B.shape[1]
        if self._gain is not None:
            return np.broadcast_to(self._gain, (len(u), m, N_STATE))
        assert self._gain_fn is not None
        return np.stack([_check_gain(self._gain_fn(float(ui)), m, float(ui)) for ui in u])

    def matrices(self, u: ArrayLike, index: Any = None) -> FloatArray:
        """Continuous ``A_cl(u)`` or sampled ``Phi_cl(u)``, shape ``u.shape + (8, 8)``.

        With batch axes, ``index`` selects parameter sets elementwise with ``u``
        (both 1-D), or ``u`` has shape ``batch + (n,)``.
        """
        u = check_flow_speed(u)
        poly = self.poly
        if index is not None:  # parameter set index[i] at speed u[i]
            A0, A1, A2 = poly.A0[index], poly.A1[index], poly.A2[index]
        elif poly.A0.ndim > 2:  # u has shape batch + (n,)
            A0, A1, A2 = (X[..., None, :, :] for X in (poly.A0, poly.A1, poly.A2))
        else:
            A0, A1, A2 = poly.A0, poly.A1, poly.A2
        uu = u[..., None, None]
        A = A0 + uu * A1 + uu**2 * A2
        if self.B is None:
            return A if self.dt is None else _expm_batched(A * self.dt)
        flat = np.atleast_1d(u).ravel()
        K = self.gains(flat).reshape(*u.shape, *self.B.shape[::-1])
        if self.dt is None:
            return A - self.B @ K
        Ad, Bd = _zoh_batched(A, self.B, self.dt)
        return Ad - Bd @ K

    def s_eigenvalues(self, z_or_s: ComplexArray) -> ComplexArray:
        """Continuous-equivalent eigenvalues ``s`` of eigenvalues of :meth:`matrices`."""
        if self.dt is None:
            return z_or_s
        with np.errstate(divide="ignore"):
            return np.log(z_or_s.astype(complex)) / self.dt

    def eigenvalues(self, u: ArrayLike, index: Any = None) -> tuple[ComplexArray, FloatArray]:
        """``(s, mats)``: continuous-equivalent eigenvalues and the matrices they came from."""
        mats = self.matrices(u, index)
        return self.s_eigenvalues(np.linalg.eigvals(mats)), mats


def _expm_batched(X: FloatArray) -> FloatArray:
    return np.asarray(scipy.linalg.expm(X))


def _zoh_batched(A: FloatArray, B: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    n, m = B.shape
    aug = np.zeros((*A.shape[:-2], n + m, n + m))
    aug[..., :n, :n] = A * dt
    aug[..., :n, n:] = B * dt
    E = _expm_batched(aug)
    return E[..., :n, :n], E[..., :n, n:]


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InvalidParameterError(f"{name} must be finite and > 0, got {value}")
    return value


def _check_gain(gain: ArrayLike, n_act: int, u: float | None) -> FloatArray:
    K = np.asarray(gain, dtype=float)
    where = "" if u is None else f" at u = {u:g}"
    if K.shape != (n_act, N_STATE):
        raise InvalidParameterError(f"gain K must be ({n_act}, {N_STATE}), got {K.shape}{where}")
    if not np.all(np.isfinite(K)):
        raise InvalidParameterError(f"gain K must be finite{where}")
    return K


# ----------------------------------------------------------------------------------------------
# Classification of eigenvalues
# ----------------------------------------------------------------------------------------------


def _oscillatory(s: ComplexArray) -> NDArray[np.bool_]:
    return np.abs(s.imag) > _IMAG_TOL * np.maximum(1.0, np.abs(s))


def _flutter_growth(s: ComplexArray) -> FloatArray:
    """Largest real part among oscillatory eigenvalues (``-inf`` where there is none)."""
    return np.where(_oscillatory(s), s.real, -np.inf).max(axis=-1)


def _unstable_tol(s: ComplexArray) -> FloatArray:
    return _REAL_TOL * np.maximum(1.0, np.abs(s).max(axis=-1))


def _flutter_unstable(s: ComplexArray) -> NDArray[np.bool_]:
    return _flutter_growth(s) > _unstable_tol(s)


def _n_positive_real(s: ComplexArray) -> NDArray[np.int_]:
    tol = _unstable_tol(s)[..., None]
    return np.sum(~_oscillatory(s) & (s.real > tol), axis=-1)


def _static_sign(mats: FloatArray, dt: float | None) -> FloatArray:
    """Sign of ``det A`` (or ``det(Phi - I)``): flips where a real eigenvalue crosses 0 (z = 1)."""
    if dt is not None:
        mats = mats - np.eye(N_STATE)
    return np.linalg.slogdet(mats)[0]


# ----------------------------------------------------------------------------------------------
# Branch tracking
# ----------------------------------------------------------------------------------------------


def _match(prev: ComplexArray, nxt: ComplexArray) -> NDArray[np.intp]:
    """For each step, assign every value of ``prev[t]`` to one of ``nxt[t]`` (shapes (T, k)).

    Nearest neighbours where they form a one-to-one assignment (the common case on
    a fine grid); elsewhere a greedy assignment, closest pair first.
    """
    diff = prev[:, :, None] - nxt[:, None, :]
    D = diff.real**2 + diff.imag**2
    match = D.argmin(axis=2)
    k = prev.shape[1]
    ok = (np.sort(match, axis=1) == np.arange(k)).all(axis=1)
    bad = np.flatnonzero(~ok)
    if bad.size:
        Db = D[bad].reshape(bad.size, k * k)
        rows = np.arange(bad.size)
        out = np.empty((bad.size, k), dtype=np.intp)
        for _ in range(k):
            i, j = np.divmod(Db.argmin(axis=1), k)
            out[rows, i] = j
            Db3 = Db.reshape(bad.size, k, k)
            Db3[rows, i, :] = np.inf
            Db3[rows, :, j] = np.inf
        match[bad] = out
    return match


def _compose(start: NDArray[np.intp], match: NDArray[np.intp]) -> NDArray[np.intp]:
    """``perm[t] = match[t-1][perm[t-1]]`` with ``perm[0] = start``.

    LAPACK keeps its order between close grid points almost everywhere, so
    ``perm`` is piecewise constant: compose only at the steps that reorder.
    """
    T, k = match.shape
    moves = np.flatnonzero((match != np.arange(k)).any(axis=1))
    perm = np.empty((T + 1, k), dtype=np.intp)
    current = start
    last = 0
    for t in moves:
        perm[last : t + 1] = current
        current = match[t][current]
        last = t + 1
    perm[last:] = current
    return perm


def track_branches(eigenvalues: ComplexArray, refine: int = 2) -> NDArray[np.intp]:
    """Order eigenvalues along a parameter grid so that each column is one continuous branch.

    Parameters
    ----------
    eigenvalues:
        (n, k) eigenvalues at ``n`` consecutive grid points, in any order per row.
    refine:
        Number of passes that match against a linear extrapolation of each
        branch (so branches pass through crossings instead of bouncing off).

    Returns
    -------
    perm
        (n, k) indices with ``eigenvalues[t, perm[t, b]]`` the value of branch ``b``
        at point ``t``. Branches are labelled at the first point by decreasing
        imaginary part, then increasing real part.
    """
    ev = np.asarray(eigenvalues)
    n, _ = ev.shape
    start = np.lexsort((ev[0].real, -ev[0].imag)).astype(np.intp)
    if n == 1:
        return start[None, :]
    match = _match(ev[:-1], ev[1:])
    perm = _compose(start, match)
    for _ in range(refine if n >= 3 else 0):
        tracked = np.take_along_axis(ev, perm, axis=1)
        predicted = 2.0 * tracked[1:-1] - tracked[:-2]  # branch values predicted at t = 2..n-1
        m2 = _match(predicted, ev[2:])  # branch label at t -> raw index at t + 1
        new = match.copy()
        steps = np.arange(n - 2)[:, None]
        new[1:][steps, perm[1:-1]] = m2
        if np.array_equal(new, match):
            break
        match = new
        perm = _compose(start, match)
    return perm


# ----------------------------------------------------------------------------------------------
# Mode character
# ----------------------------------------------------------------------------------------------


def _energy_shares(
    vectors: ComplexArray, m_diag: FloatArray, s_diag: FloatArray
) -> FloatArray:
    """Shares of coordinate energy for state eigenvectors in the columns of ``vectors`` (..., 8, k).

    Returns (..., k, 4).
    """
    disp = np.abs(vectors[..., :N_DOF, :]) ** 2
    rate = np.abs(vectors[..., N_DOF:, :]) ** 2
    E = np.swapaxes(m_diag[:, None] * rate + s_diag[:, None] * disp, -1, -2)
    total = E.sum(axis=-1, keepdims=True)
    return np.divide(E, total, out=np.full_like(E, np.nan), where=total > 0)


def _continuous_mode_shares(
    s: ComplexArray, A: FloatArray, m_diag: FloatArray, s_diag: FloatArray
) -> FloatArray:
    """Energy shares (n, k, 4) of the eigenvalues ``s`` (n, k) of continuous matrices ``A`` (n, 8, 8).

    ``A = [[0, I], [-Kt, -Ct]]`` (open loop or state feedback), so the displacement
    part ``v`` of an eigenvector is the null vector of ``s^2 I + s Ct + Kt``; one
    step of inverse iteration with a slightly shifted ``s`` (a batched 4x4 solve)
    finds it at a fraction of the cost of a full eigendecomposition. Conjugate
    eigenvalues have conjugate vectors and equal shares, so only one of each
    pair is solved for.
    """
    n, k = s.shape
    # LAPACK returns a conjugate pair consecutively, positive imaginary part first.
    partner = np.zeros((n, k), dtype=bool)
    partner[:, 1:] = (s[:, 1:].imag < 0) & (s[:, 1:] == np.conj(s[:, :-1]))
    rows, cols = np.nonzero(~partner)
    lam = s[rows, cols] * (1.0 + 1e-9) + 1e-12  # never exactly singular
    Q = -A[rows, N_DOF:, N_DOF:] * lam[:, None, None]
    Q -= A[rows, N_DOF:, :N_DOF]
    diag = np.arange(N_DOF)
    Q[:, diag, diag] += (lam**2)[:, None]
    rhs = np.broadcast_to(np.array([1.0, 0.8 - 0.1j, 0.6 + 0.2j, 0.4 - 0.3j]), (len(lam), N_DOF))
    try:
        v = np.linalg.solve(Q, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:  # an exactly singular shifted matrix: use the eigenvectors
        return _eig_mode_shares(A, s, m_diag, s_diag, lambda w: w)
    v2 = v.real**2 + v.imag**2
    E = v2 * ((lam.real**2 + lam.imag**2)[:, None] * m_diag + s_diag)
    out = np.empty((n, k, N_DOF))
    out[rows, cols] = E / E.sum(axis=1, keepdims=True)
    prow, pcol = np.nonzero(partner)
    out[prow, pcol] = out[prow, pcol - 1]
    return out


def _eig_mode_shares(
    mats: FloatArray, s: ComplexArray, m_diag: FloatArray, s_diag: FloatArray,
    to_s: Callable[[ComplexArray], ComplexArray],
) -> FloatArray:
    """Energy shares (n, k, 4) from a full eigendecomposition of ``mats``, ordered like ``s``.

    ``np.linalg.eig`` need not order its eigenvalues like ``np.linalg.eigvals``,
    so its eigenvalues (mapped by ``to_s``) are matched to ``s`` first.
    """
    w, vecs = np.linalg.eig(mats)
    shares = _energy_shares(vecs, m_diag, s_diag)
    order = _match(s, to_s(w))
    return np.take_along_axis(shares, order[:, :, None], axis=1)


# ----------------------------------------------------------------------------------------------
# Eigenvalue sweep
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EigenSweep:
    """Eigenvalues versus flow speed, one tracked branch per column.

    Attributes
    ----------
    flow_speed:
        (n,) nondimensional flow speeds.
    eigenvalues:
        (n, 8) continuous-time eigenvalues ``s`` (for a sampled loop ``log(z) / dt``);
        column ``b`` is branch ``b``, continuous in ``u``.
    natural_frequency:
        (n, 8) ``|s|`` (python-control's ``wn``).
    damping_ratio:
        (n, 8) ``-Re(s) / |s|`` (python-control's ``zeta``; ``nan`` where ``s = 0``).
    discrete_eigenvalues:
        (n, 8) eigenvalues ``z`` of the sampled loop, or ``None`` in continuous time.
    dt:
        Sampling time of the analysed loop, or ``None``.
    closed_loop:
        Whether a feedback gain was applied.

    The mode character, :attr:`dof_energy`, is computed on first access and
    kept: a sweep that only plots eigenvalues does not pay for eigenvectors.
    """

    flow_speed: FloatArray
    eigenvalues: ComplexArray
    natural_frequency: FloatArray
    damping_ratio: FloatArray
    discrete_eigenvalues: ComplexArray | None = None
    dt: float | None = None
    closed_loop: bool = False
    _modes: Callable[[], FloatArray] | None = field(default=None, repr=False, compare=False)
    _cache: dict[str, FloatArray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def dof_energy(self) -> FloatArray:
        """(n, 8, 4) share of each mode's energy in ``phi1, phi2, theta1, theta2``.

        See the module docstring for the definition; each row sums to one.
        """
        if "dof_energy" not in self._cache:
            if self._modes is None:
                raise InvalidParameterError("this sweep carries no mode information")
            self._cache["dof_energy"] = self._modes()
        return self._cache["dof_energy"]

    @property
    def growth_rate(self) -> FloatArray:
        """Real parts ``alpha`` of the eigenvalues (the paper's Figs. 2a, 3a)."""
        return self.eigenvalues.real

    @property
    def frequency(self) -> FloatArray:
        """Imaginary parts ``omega`` of the eigenvalues (the paper's Figs. 2b, 3b)."""
        return self.eigenvalues.imag

    @property
    def bending_share(self) -> FloatArray:
        """(n, 8) share of each mode's energy in the bending coordinates ``phi1, phi2``."""
        return self.dof_energy[..., :2].sum(axis=-1)

    @property
    def torsion_share(self) -> FloatArray:
        """(n, 8) share of each mode's energy in the torsion coordinates ``theta1, theta2``."""
        return self.dof_energy[..., 2:].sum(axis=-1)

    @property
    def max_growth_rate(self) -> FloatArray:
        """(n,) largest real part at each speed (> 0: unstable)."""
        return self.eigenvalues.real.max(axis=1)


def _as_grid(flow_speeds: ArrayLike) -> FloatArray:
    u = check_flow_speed(flow_speeds, "flow_speeds")
    if u.ndim != 1 or u.size == 0:
        raise InvalidParameterError(f"flow_speeds must be a non-empty 1-D array, got shape {u.shape}")
    return u


def eigen_sweep(
    params: WingParams,
    flow_speeds: ArrayLike,
    *,
    gain: Gain | None = None,
    actuated: str | Iterable[str] = DOF_NAMES,
    dt: float | None = None,
) -> EigenSweep:
    """Eigenvalues of the (open- or closed-loop) state matrix over a grid of flow speeds.

    One batched eigenvalue call for the whole grid; branches are then tracked so
    that each column is one mode (see :func:`track_branches`).

    Parameters
    ----------
    params:
        The wing.
    flow_speeds:
        1-D grid of nondimensional flow speeds (>= 0), in order.
    gain:
        Optional state feedback ``tau = -K x``: an (n_act, 8) array, or a callable
        ``K(u)`` (gain scheduling). ``None`` analyses the open loop.
    actuated:
        Actuated coordinates (the columns of the gain's input matrix).
    dt:
        If given, analyse the sampled-data loop with zero-order hold at this step.
    """
    u = _as_grid(flow_speeds)
    fam = _Family(params, gain, actuated, dt)
    mats = fam.matrices(u)
    z = np.linalg.eigvals(mats)
    s = fam.s_eigenvalues(z)
    perm = track_branches(s)
    tracked = np.take_along_axis(s, perm, axis=1)
    m_diag = np.diag(mass_matrix(params))
    s_diag = np.diag(structural_stiffness(params))

    def modes() -> FloatArray:
        if fam.dt is None:
            shares = _continuous_mode_shares(s, mats, m_diag, s_diag)
        else:
            shares = _eig_mode_shares(mats, s, m_diag, s_diag, fam.s_eigenvalues)
        return np.take_along_axis(shares, perm[:, :, None], axis=1)

    wn = np.abs(tracked)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > 0, -tracked.real / wn, np.nan)
    zd = None if dt is None else np.take_along_axis(z, perm, axis=1)
    return EigenSweep(u, tracked, wn, zeta, zd, fam.dt, fam.closed_loop, modes)


# ----------------------------------------------------------------------------------------------
# Critical speeds
# ----------------------------------------------------------------------------------------------


def divergence_speed(params: WingParams) -> float | None:
    """Open-loop torsional divergence speed, eq. (19); ``None`` if there is none.

    ``u_div = min(sqrt(g1 / (chi xi (a + b))), sqrt(g2 / (chi xi l (a + b))))``, which
    exists only for a lift point ahead of the torsion axis (``xi > 0``) and ``chi > 0``.
    """
    denom = params.chi * params.xi * (params.a + params.b)
    if denom <= 0:
        return None
    return math.sqrt(min(params.g1, params.g2 / params.l) / denom)


def _bisect(
    unstable: Callable[[FloatArray, NDArray[np.intp]], NDArray[np.bool_]],
    lo: FloatArray,
    hi: FloatArray,
    tol: float = _BISECT_TOL,
) -> FloatArray:
    """Batched bisection for the boundary between ``unstable(lo) = False`` and ``unstable(hi) = True``.

    ``unstable(u, idx)`` evaluates problem ``idx[i]`` at ``u[i]``. Returns the
    midpoints of brackets no wider than ``tol``.
    """
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    idx = np.arange(lo.size)
    while True:
        active = np.flatnonzero(hi - lo > tol)
        if active.size == 0:
            return 0.5 * (lo + hi)
        mid = 0.5 * (lo[active] + hi[active])
        up = unstable(mid, idx[active])
        hi[active[up]] = mid[up]
        lo[active[~up]] = mid[~up]


def _first_true(mask: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Index of the first ``True`` along the last axis, or ``-1``."""
    first = mask.argmax(axis=-1)
    return np.where(mask.any(axis=-1), first, -1)


def _first_crossing(
    u: FloatArray,
    on_grid: NDArray[np.bool_],
    unstable: Callable[[FloatArray, NDArray[np.intp]], NDArray[np.bool_]],
) -> float | None:
    """The first speed of grid ``u`` where ``on_grid`` turns true, refined by bisection.

    ``u[0]`` if it is already true there, ``None`` if it never is.
    """
    i = int(_first_true(on_grid))
    if i < 0:
        return None
    if i == 0:
        return float(u[0])
    return float(_bisect(unstable, u[i - 1 : i], u[i : i + 1])[0])


def _grid(u_max: float, n_grid: int, u_min: float = 0.0) -> FloatArray:
    _check_positive("u_max", u_max)
    if not isinstance(n_grid, (int, np.integer)) or n_grid < 2:
        raise InvalidParameterError(f"n_grid must be an integer >= 2, got {n_grid!r}")
    u_min = float(check_flow_speed(u_min, "u_min"))
    if not u_min < u_max:
        raise InvalidParameterError(f"u_min must be < u_max = {u_max:g}, got {u_min:g}")
    return np.linspace(u_min, u_max, int(n_grid))


@dataclass(frozen=True)
class CriticalSpeeds:
    """Stability boundaries of an open or closed loop up to ``u_max``.

    Speeds that do not exist at or below ``u_max`` are ``None`` (never invented).

    Attributes
    ----------
    flutter_speed:
        First ``u`` beyond which an oscillatory eigenvalue has ``Re > 0``.
    flutter_frequency:
        ``|Im s|`` of that eigenvalue at onset (nondimensional rad per unit time).
    divergence_speed:
        Open loop: eq. (19); closed loop: the numerical crossing. ``None`` above ``u_max``.
    divergence_speed_numeric:
        Where a real eigenvalue crosses zero (sign change of ``det A``), found numerically.
    critical_speed, instability:
        The lower of the two and its kind, ``"flutter"`` or ``"divergence"``.
    critical_eigenvalue:
        The eigenvalue that crosses, at the critical speed.
    dof_energy_share:
        Energy share of each coordinate in the critical mode.
    dominant_dofs:
        Coordinates holding at least 10 % of the critical mode's energy, largest first.
    """

    u_max: float
    flutter_speed: float | None
    flutter_frequency: float | None
    divergence_speed: float | None
    divergence_speed_numeric: float | None
    critical_speed: float | None
    instability: str | None
    critical_eigenvalue: complex | None
    dof_energy_share: dict[str, float]
    dominant_dofs: tuple[str, ...]
    closed_loop: bool = False
    dt: float | None = None

    @property
    def bending_share(self) -> float | None:
        """Share of the critical mode's energy in bending (``phi1, phi2``)."""
        if not self.dof_energy_share:
            return None
        return self.dof_energy_share["phi1"] + self.dof_energy_share["phi2"]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable dict (``None`` for speeds that do not exist below ``u_max``)."""
        ev = self.critical_eigenvalue
        return {
            "u_max": self.u_max,
            "flutter_speed": self.flutter_speed,
            "flutter_frequency": self.flutter_frequency,
            "divergence_speed": self.divergence_speed,
            "divergence_speed_numeric": self.divergence_speed_numeric,
            "critical_speed": self.critical_speed,
            "instability": self.instability,
            "critical_eigenvalue": None if ev is None else [ev.real, ev.imag],
            "dominant_dofs": list(self.dominant_dofs),
            "dof_energy_share": dict(self.dof_energy_share),
            "bending_share": self.bending_share,
            "closed_loop": self.closed_loop,
            "dt": self.dt,
        }

    def summary(self) -> str:
        """A few human-readable lines."""
        def speed(v: float | None) -> str:
            return f"{v:.10f}" if v is not None else f"none up to u_max = {self.u_max:g}"

        lines = [
            f"flutter speed      u_f   = {speed(self.flutter_speed)}",
            f"divergence speed   u_div = {speed(self.divergence_speed)}",
        ]
        if self.flutter_frequency is not None:
            lines.append(f"flutter frequency  omega = {self.flutter_frequency:.6f}")
        if self.instability is None:
            lines.append(f"no instability up to u_max = {self.u_max:g}")
        else:
            shares = ", ".join(f"{k} {v:.1%}" for k, v in self.dof_energy_share.items())
            lines += [
                f"first instability: {self.instability} at u = {self.critical_speed:.10f}",
                f"critical mode: dominated by {', '.join(self.dominant_dofs)} ({shares})",
            ]
        return "\n".join(lines)


def _onset_mode(
    fam: _Family, params: WingParams, u: float, kind: str
) -> tuple[complex, dict[str, float]]:
    """The crossing eigenvalue at ``u`` and its energy shares."""
    mats = fam.matrices(np.array([u]))[0]
    z, vecs = np.linalg.eig(mats)
    s = fam.s_eigenvalues(z)
    if kind == "flutter":
        cand = np.where(_oscillatory(s), s.real, -np.inf)
        i = int(np.argmax(np.where(s.imag >= 0, cand, -np.inf)))
    else:
        i = int(np.argmin(np.where(_oscillatory(s), np.inf, np.abs(s))))
    shares = _energy_shares(vecs[:, i : i + 1], np.diag(mass_matrix(params)),
                            np.diag(structural_stiffness(params)))[0]  # fmt: skip
    return complex(s[i]), {name: float(v) for name, v in zip(DOF_NAMES, shares, strict=True)}


def critical_speeds(
    params: WingParams,
    *,
    u_max: float = 5.0,
    gain: Gain | None = None,
    actuated: str | Iterable[str] = DOF_NAMES,
    dt: float | None = None,
    n_grid: int = 201,
    u_min: float = 0.0,
) -> CriticalSpeeds:
    """Flutter and divergence speeds of the open loop, or of a closed loop with ``gain``.

    The grid ``linspace(u_min, u_max, n_grid)`` brackets the first crossing, which a
    bisection then refines to a bracket of 1e-12. An instability narrower than
    the grid spacing can be missed; raise ``n_grid`` to look closer. A loop that is
    already unstable at ``u_min`` reports ``u_min``.

    Parameters
    ----------
    params:
        The wing.
    u_max:
        Largest flow speed examined.
    gain, actuated, dt:
        As in :func:`eigen_sweep`: without ``gain`` the open loop.
    n_grid:
        Number of grid speeds used for bracketing.
    u_min:
        Smallest flow speed examined (e.g. the design speed of a controller, to find
        where it loses stability above it).
    """
    fam = _Family(params, gain, actuated, dt)
    u = _grid(u_max, n_grid, u_min)
    s, mats = fam.eigenvalues(u)

    def flutter_unstable(uu: FloatArray, _: Any) -> NDArray[np.bool_]:
        return _flutter_unstable(fam.eigenvalues(uu)[0])

    def static_unstable(uu: FloatArray, _: Any) -> NDArray[np.bool_]:
        return _static_sign(fam.matrices(uu), fam.dt) < 0

    u_f = _first_crossing(u, _flutter_unstable(s), flutter_unstable)
    # a real eigenvalue crossing zero flips the sign of det A (and adds a positive real eigenvalue)
    u_d_num = _first_crossing(u, (_static_sign(mats, fam.dt) < 0) & (_n_positive_real(s) > 0), static_unstable)

    if fam.closed_loop:
        u_d = u_d_num
    else:
        closed = divergence_speed(params)
        u_d = None if closed is None or closed > u_max else max(closed, float(u[0]))

    candidates = [(v, k) for v, k in ((u_f, "flutter"), (u_d, "divergence")) if v is not None]
    if not candidates:
        return CriticalSpeeds(float(u_max), u_f, None, u_d, u_d_num, None, None, None, {}, (),
                              fam.closed_loop, fam.dt)  # fmt: skip
    u_c, kind = min(candidates)
    freq = None
    if u_f is not None:
        lam_f, _ = _onset_mode(fam, params, u_f, "flutter")
        freq = abs(lam_f.imag)
    lam, shares = _onset_mode(fam, params, u_c, kind)
    dominant = tuple(sorted((k for k, v in shares.items() if v >= 0.1), key=lambda k: -shares[k]))
    return CriticalSpeeds(float(u_max), u_f, freq, u_d, u_d_num, u_c, kind, lam, shares, dominant,
                          fam.closed_loop, fam.dt)  # fmt: skip


def flutter_speed(
    params: WingParams, *, u_max: float = 5.0, n_grid: int = 101
) -> float | None:
    """Open-loop flutter speed only (to 1e-12), or ``None`` if none up to ``u_max``.

    The lean path used where only the number matters (no mode analysis).
    """
    fam = _Family(params)
    u = _grid(u_max, n_grid)
    return _first_crossing(u, _flutter_unstable(fam.eigenvalues(u)[0]),
                           lambda uu, _: _flutter_unstable(fam.eigenvalues(uu)[0]))  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Stability map
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StabilityMap:
    """Open-loop critical speeds over a grid of two parameters.

    Arrays have shape ``(len(y_values), len(x_values))``; ``nan`` where there is
    no instability up to ``u_max``.
    """

    x_name: str
    x_values: FloatArray
    y_name: str
    y_values: FloatArray
    u_max: float
    flutter_speed: FloatArray
    divergence_speed: FloatArray
    critical_speed: FloatArray
    instability: NDArray[np.str_]


def stability_map(
    params: WingParams,
    x: tuple[str, Sequence[float]],
    y: tuple[str, Sequence[float]],
    *,
    u_max: float = 5.0,
    n_grid: int = 101,
) -> StabilityMap:
    """Flutter, divergence and critical speed over a 2-parameter grid, vectorized.

    All parameter sets are built and validated, then their state matrices are
    evaluated in one stack (parameter sets x speed grid), and the brackets are
    refined by one batched bisection.

    Example: ``stability_map(get_preset("fig2"), ("k1", np.linspace(.05, .5, 40)),
    ("g1", np.linspace(.2, 2, 40)))``.
    """
    (xn, xv), (yn, yv) = x, y
    names = WingParams.names()
    for name in (xn, yn):
        if name not in names:
            raise TypeError(f"unknown parameter {name!r}; known: {', '.join(names)}")
    if xn == yn:
        raise InvalidParameterError(f"x and y must be different parameters, got {xn!r} twice")
    xv = np.asarray(xv, dtype=float)
    yv = np.asarray(yv, dtype=float)
    for name, values in ((xn, xv), (yn, yv)):
        if values.ndim != 1 or values.size == 0:
            raise InvalidParameterError(f"values of {name} must be a non-empty 1-D sequence")
    sets = [params.replace(**{xn: float(a), yn: float(b)}) for b in yv for a in xv]
    stacked = {n: np.array([getattr(p, n) for p in sets]) for n in names}
    fam = _Family(stacked)
    u = _grid(u_max, n_grid)
    s, _ = fam.eigenvalues(np.broadcast_to(u, (len(sets), u.size)))
    first = _first_true(_flutter_unstable(s))
    u_f = np.full(len(sets), np.nan)
    u_f[first == 0] = 0.0
    todo = np.flatnonzero(first > 0)
    if todo.size:
        def unstable(uu: FloatArray, idx: NDArray[np.intp]) -> NDArray[np.bool_]:
            return _flutter_unstable(fam.eigenvalues(uu, index=todo[idx])[0])

        u_f[todo] = _bisect(unstable, u[first[todo] - 1], u[first[todo]])
    u_d = np.array([np.nan if (d := divergence_speed(p)) is None or d > u_max else d
                    for p in sets])  # fmt: skip
    crit = np.fmin(u_f, u_d)
    kind = np.where(np.isnan(crit), "", np.where(u_f == crit, "flutter", "divergence"))
    shape = (yv.size, xv.size)
    return StabilityMap(xn, xv, yn, yv, float(u_max), u_f.reshape(shape), u_d.reshape(shape),
                        crit.reshape(shape), kind.reshape(shape))  # fmt: skip
