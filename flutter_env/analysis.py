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
(eq. 19 for the open loop). These first crossings are found by an adaptive
search (:func:`critical_speeds`): eigenvalues and their exact derivatives in
``u`` on a grid, intervals refined wherever a cubic Hermite bound lets a branch
reach the axis, and brackets shrunk to a width relative to ``u``.

The unsteady lift (``aero="unsteady"``) adds four lag states: everything here works on the
augmented 12-state matrices the same way. The lag states' eigenvalues are 0 at ``u = 0`` (a
frozen wake: neutral, not unstable) and negative just above; at the presets they stay real, and
only oscillatory eigenvalues count as flutter, so a real eigenvalue through zero is divergence
whichever branch carries it.

Mode character: for an eigenvector with displacement part ``v`` and rate part
``v'`` (``v' = s v``), the cycle-averaged energy of coordinate ``j`` is
``M_jj |v'_j|^2 + S_jj |v_j|^2`` (``S`` = the springs alone); shares are these
normalized to sum to one. Inertial coupling terms between coordinates are not
assigned to either coordinate.
"""

from __future__ import annotations

import math
import warnings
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
    discretize,
    input_matrix,
    mass_matrix,
    state_matrix_polynomial,
    structural_stiffness,
)
from flutter_env.params import WingParams
from flutter_env.validate import integer, real

__all__ = [
    "CriticalSpeeds",
    "EigenSweep",
    "Gain",
    "SpeedDistribution",
    "StabilityMap",
    "critical_speeds",
    "divergence_speed",
    "eigen_sweep",
    "eigenvalue_derivatives",
    "flutter_speed",
    "flutter_speed_distribution",
    "stability_map",
    "track_branches",
]

#: A state-feedback gain ``tau = -K x``: an (n_act, 8) array (n_act, 12 for ``aero="unsteady"``, on the
#: augmented state), or a function of ``u`` returning one.
Gain = ArrayLike | Callable[[float], ArrayLike]

# Relative size of an imaginary part below which an eigenvalue counts as real
# (a double real eigenvalue perturbed by rounding splits by ~sqrt(eps)).
_IMAG_TOL = 1e-7
# Relative size of a real part below which an eigenvalue counts as neutral, not
# unstable (rounding of eigvals is ~ eps * |A|).
_REAL_TOL = 1e-13
# Crossing search (see :func:`_onsets`). Root brackets shrink to this width relative to u.
_ROOT_RTOL = 1e-12
_ROOT_MAX_ITER = 300  # the bracket at least halves every 3 steps: 300 steps reach float resolution
# Adaptive refinement: intervals are not split below this width relative to max(u, _U_REF);
# _U_REF (nondimensional speeds are of order one) keeps the resolution finite at u = 0.
_REFINE_RTOL = 1e-10
_U_REF = 1.0
#: Most rounds of adaptive refinement before a crossing search gives up with a ``RuntimeWarning``
#: (halvings: from an interval of 1e5 to the resolution takes < 60).
REFINE_MAX_ROUNDS = 100
_REFINE_BATCH = 32  # intervals split per parameter set and round, leftmost first
# Bound on the Hermite cubic's deviation from its chord, |E(t)| <= 4/27 (|alpha| + |beta|),
# counted twice: once for the cubic itself and once more as the safety margin.
_HERMITE_MARGIN = 8.0 / 27.0
# The default grid is uniform in asinh((u - u_min) / _GRID_SCALE): evenly spaced up to
# about u_min + _GRID_SCALE, geometric beyond it (dense at small u for a large u_max).
_GRID_SCALE = 5.0
FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


# ----------------------------------------------------------------------------------------------
# The family of state matrices A_cl(u), open or closed loop, continuous or sampled
# ----------------------------------------------------------------------------------------------


class _Family:
    """State matrices ``u -> A(u) - B K(u)`` (or their sampled-data version) for many ``u`` at once.

    ``A(u) = A0 + u A1 + u^2 A2`` and ``B`` may carry a leading batch axis (one per parameter
    set, for :func:`stability_map` and :func:`flutter_speed_distribution`); gains do not.
    """

    def __init__(
        self,
        params: Any,
        gain: Gain | None = None,
        actuated: str | Iterable[str] = DOF_NAMES,
        dt: float | None = None,
    ) -> None:
        self.poly = state_matrix_polynomial(params)
        self.n = self.poly.A0.shape[-1]  # 8, or 12 with the lag states of aero="unsteady"
        self.dt = None if dt is None else real("dt", dt, low=0.0, low_open=True, what="sampling time")
        self.closed_loop = gain is not None
        self.B: FloatArray | None = None
        self._gain_fn: Callable[[float], ArrayLike] | None = None
        self._gain: FloatArray | None = None
        if gain is not None:
            self.B = input_matrix(params, check_actuated(actuated))
            if callable(gain):
                self._gain_fn = gain
            else:
                self._gain = _check_gain(gain, self.B.shape[-1], None, self.n)

    def gains(self, u: FloatArray) -> FloatArray:
        """Gains at speeds ``u`` (1-D), shape ``(len(u), n_act, n)`` (``n`` states: 8, or 12 if unsteady)."""
        assert self.B is not None
        m = self.B.shape[-1]
        if self._gain is not None:
            return np.broadcast_to(self._gain, (len(u), m, self.n))
        assert self._gain_fn is not None
        return np.stack([_check_gain(self._gain_fn(float(ui)), m, float(ui), self.n) for ui in u])

    @property
    def batched(self) -> bool:
        """Whether the family holds several parameter sets (selected by ``index``)."""
        return self.poly.A0.ndim > 2

    def matrices(self, u: ArrayLike, index: Any = None, K: FloatArray | None = None) -> FloatArray:
        """Continuous ``A_cl(u)`` or sampled ``Phi_cl(u)``, shape ``u.shape + (8, 8)``.

        With batch axes, ``index`` selects parameter sets elementwise with ``u``
        (both 1-D), or ``u`` has shape ``batch + (n,)``. ``K`` are the gains at
        ``u`` if already known (shape ``u.shape + (n_act, 8)``).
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
        B = self._input(index)
        if K is None:
            K = self.gains(np.atleast_1d(u).ravel()).reshape(*u.shape, *self.B.shape[:-3:-1])
        if self.dt is None:
            return A - B @ K
        Ad, Bd = discretize(A, B, self.dt)
        return Ad - Bd @ K

    def _input(self, index: Any) -> FloatArray:
        """``B`` for the parameter sets selected like :meth:`matrices` selects ``A``."""
        assert self.B is not None
        if self.B.ndim == 2:
            return self.B
        return self.B[index] if index is not None else self.B[..., None, :, :]

    def s_eigenvalues(self, z_or_s: ComplexArray) -> ComplexArray:
        """Continuous-equivalent eigenvalues ``s`` of eigenvalues of :meth:`matrices`."""
        if self.dt is None:
            return z_or_s
        # z = 0 gives -inf; an overflowing Phi at huge u (far past any onset) gives nan
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log(z_or_s.astype(complex)) / self.dt

    def eigenvalues(self, u: ArrayLike, index: Any = None) -> tuple[ComplexArray, FloatArray]:
        """``(s, mats)``: continuous-equivalent eigenvalues and the matrices they came from."""
        mats = self.matrices(u, index)
        return self.s_eigenvalues(np.linalg.eigvals(mats)), mats

    def eigen_derivatives(self, u: FloatArray, index: Any = None) -> tuple[ComplexArray, ComplexArray, FloatArray]:
        """``(s, ds/du, mats)`` at speeds ``u`` (1-D): eigenvalues, their rates of change, matrices.

        First-order perturbation of a simple eigenvalue ``z`` of ``M(u)`` with right
        and left eigenvectors ``v``, ``w``: ``dz/du = w^H M'(u) v / (w^H v)``; the left
        eigenvectors are the rows of ``V^-1``. In continuous time
        ``M' = A1 + 2 u A2 - B K'(u)``, exact for a fixed gain; a callable gain is
        differenced forward, ``K' ~ (K(u + h) - K(u)) / h``. A sampled loop's
        ``Phi'(u)`` is differenced forward as a whole, and ``ds/du = dz/du / (z dt)``.
        Where ``V`` is singular (a defective eigenvalue) the derivatives are not
        finite; callers treat that as "anything can happen here".
        """
        step = 1e-6 * np.maximum(u, 1.0)
        step = (u + step) - u  # exactly representable increments
        K0 = K1 = None
        if self._gain_fn is not None:
            K0, K1 = self.gains(u), self.gains(u + step)
        elif self.B is not None:
            K0 = K1 = self.gains(u)
        mats = self.matrices(u, index, K0)
        if self.dt is None:
            A1, A2 = self.poly.A1, self.poly.A2
            if index is not None:
                A1, A2 = A1[index], A2[index]
            dmats = A1 + (2.0 * u)[:, None, None] * A2
            if self._gain_fn is not None:
                assert self.B is not None and K0 is not None and K1 is not None
                dmats = dmats - self._input(index) @ ((K1 - K0) / step[:, None, None])
        else:
            dmats = (self.matrices(u + step, index, K1) - mats) / step[:, None, None]
        z, V = np.linalg.eig(mats)
        with np.errstate(all="ignore"):
            try:
                W = np.linalg.inv(V)
            except np.linalg.LinAlgError:  # an exactly defective eigenvalue somewhere in the batch
                W = np.stack([_inv_or_nan(Vi) for Vi in V])
            dz = np.sum((W @ dmats) * np.swapaxes(V, -1, -2), axis=-1)
            s = self.s_eigenvalues(z)
            ds = dz if self.dt is None else dz / (z * self.dt)
        return s, ds, mats


def _expm_batched(X: FloatArray) -> FloatArray:
    return np.asarray(scipy.linalg.expm(X))


def _inv_or_nan(V: ComplexArray) -> ComplexArray:
    try:
        return np.asarray(np.linalg.inv(V), dtype=complex)
    except np.linalg.LinAlgError:
        return np.full_like(V, np.nan)


def _check_gain(gain: ArrayLike, n_act: int, u: float | None, n: int = N_STATE) -> FloatArray:
    K = np.asarray(gain, dtype=float)
    where = "" if u is None else f" at u = {u:g}"
    if K.shape != (n_act, n):
        raise InvalidParameterError(f"gain K must be ({n_act}, {n}), got {K.shape}{where}")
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


def _n_positive_real(s: ComplexArray) -> NDArray[np.int_]:
    tol = _unstable_tol(s)[..., None]
    return np.sum(~_oscillatory(s) & (s.real > tol), axis=-1)


def _static_sign(mats: FloatArray, dt: float | None) -> FloatArray:
    """Sign of ``det A`` (or ``det(Phi - I)``): flips where a real eigenvalue crosses 0 (z = 1)."""
    if dt is not None:
        mats = mats - np.eye(mats.shape[-1])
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


def _energy_shares(vectors: ComplexArray, m_diag: FloatArray, s_diag: FloatArray) -> FloatArray:
    """Shares of coordinate energy for state eigenvectors in the columns of ``vectors`` (..., n, k).

    Only the structural part counts (coordinates and rates; lag states of the unsteady lift carry
    no structural energy). Returns (..., k, 4).
    """
    disp = np.abs(vectors[..., :N_DOF, :]) ** 2
    rate = np.abs(vectors[..., N_DOF:N_STATE, :]) ** 2
    E = np.swapaxes(m_diag[:, None] * rate + s_diag[:, None] * disp, -1, -2)
    total = E.sum(axis=-1, keepdims=True)
    return np.divide(E, total, out=np.full_like(E, np.nan), where=total > 0)


def _continuous_mode_shares(s: ComplexArray, A: FloatArray, m_diag: FloatArray, s_diag: FloatArray) -> FloatArray:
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
    mats: FloatArray,
    s: ComplexArray,
    m_diag: FloatArray,
    s_diag: FloatArray,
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
        column ``b`` is branch ``b``, continuous in ``u``. (n, 12) for ``aero="unsteady"``: the
        four more are the lag states' (0 at ``u = 0``), which the other (n, 8) arrays below
        also have; their energy shares count the structural part of the eigenvector only.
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

    Notes
    -----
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
        if fam.dt is None and fam.n == N_STATE:
            shares = _continuous_mode_shares(s, mats, m_diag, s_diag)
        else:
            shares = _eig_mode_shares(mats, s, m_diag, s_diag, fam.s_eigenvalues)
        return np.take_along_axis(shares, perm[:, :, None], axis=1)

    wn = np.abs(tracked)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > 0, -tracked.real / wn, np.nan)
    zd = None if dt is None else np.take_along_axis(z, perm, axis=1)
    return EigenSweep(u, tracked, wn, zeta, zd, fam.dt, fam.closed_loop, modes)


def eigenvalue_derivatives(
    params: WingParams,
    flow_speeds: ArrayLike,
    *,
    gain: Gain | None = None,
    actuated: str | Iterable[str] = DOF_NAMES,
    dt: float | None = None,
) -> tuple[ComplexArray, ComplexArray]:
    """Eigenvalues ``s`` and their rates ``ds/du`` at each flow speed, as the critical-speed search uses them.

    First-order perturbation of each simple eigenvalue (``dz/du = w^H M'(u) v / w^H v``, ``v``, ``w``
    its right and left eigenvectors), exact for the open loop and a fixed gain; a callable gain and
    a sampled loop are differenced forward (see :func:`critical_speeds`). Arguments as in
    :func:`eigen_sweep`. Returns two ``(n, 8)`` arrays, the eigenvalues of each speed in the order of
    ``numpy.linalg.eigvals`` (not tracked into branches); not finite at a defective eigenvalue.
    """
    u = _as_grid(flow_speeds)
    s, ds, _ = _Family(params, gain, actuated, dt).eigen_derivatives(u)
    return s, ds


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


# The crossing search: the speeds where an instability first appears are found in three
# steps (:func:`_onsets`). (1) Eigenvalues and their exact u-derivatives at the grid
# speeds. (2) Adaptive refinement: on each interval every eigenvalue branch's real part
# is bounded by its cubic Hermite interpolant plus a safety margin (:func:`_suspicious`);
# intervals where a bound reaches the imaginary axis (or, for real branches, zero) are
# halved, leftmost first, until every interval left of the first unstable speed is
# cleared or too small to split. (3) A safeguarded secant iteration (:func:`_root`)
# shrinks the bracket around that first unstable speed to a width relative to u.

#: The instabilities searched for: oscillatory growth and a real eigenvalue crossing zero.
_KINDS = ("flutter", "static")


@dataclass(frozen=True)
class _Points:
    """Eigen-data at speeds ``u`` (n,): the state of the search at sampled speeds.

    ``flag[:, k]`` says whether instability kind ``k`` is present, ``value[:, k]`` is
    a continuous indicator of it (> 0 where present) used to propose root estimates.
    """

    u: FloatArray
    s: ComplexArray  # (n, 8) eigenvalues
    ds: ComplexArray  # (n, 8) d s / d u
    osc: NDArray[np.bool_]  # (n, 8) oscillatory
    tol: FloatArray  # (n,) real part below which an eigenvalue counts as neutral
    flag: NDArray[np.bool_]  # (n, K)
    value: FloatArray  # (n, K)

    def take(self, idx: Any) -> _Points:
        return _Points(*(getattr(self, f.name)[idx] for f in _POINT_FIELDS))

    @staticmethod
    def concat(parts: Sequence[_Points]) -> _Points:
        return _Points(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in _POINT_FIELDS))


_POINT_FIELDS = tuple(_Points.__dataclass_fields__.values())


def _classify(
    fam: _Family, s: ComplexArray, mats: FloatArray, kinds: Sequence[str]
) -> tuple[NDArray[np.bool_], FloatArray]:
    """``(flag, value)``, each (n, len(kinds)), for eigenvalues ``s`` (n, 8) of ``mats``.

    Flutter: an oscillatory eigenvalue with ``Re s`` above the rounding level; the
    value is that margin (``-inf`` without oscillatory eigenvalues). Static: ``det A``
    (``det(Phi - I)``) negative, i.e. an odd number of real eigenvalues crossed zero
    (``z = 1``), and a positive real eigenvalue; the value is the distance of the
    real eigenvalue nearest zero, signed like the flag.
    """
    flags, values = [], []
    for kind in kinds:
        if kind == "flutter":
            margin = _flutter_growth(s) - _unstable_tol(s)
            flags.append(margin > 0)
            values.append(margin)
        else:
            flag = (_static_sign(mats, fam.dt) < 0) & (_n_positive_real(s) > 0)
            nearest = np.where(_oscillatory(s), np.inf, np.abs(s.real)).min(axis=-1)
            flags.append(flag)
            values.append(np.where(flag, nearest, -nearest))
    return np.stack(flags, axis=-1), np.stack(values, axis=-1)


def _evaluate(fam: _Family, u: FloatArray, index: Any, kinds: Sequence[str]) -> _Points:
    """Eigenvalues, derivatives and instability flags at speeds ``u`` (1-D)."""
    s, ds, mats = fam.eigen_derivatives(u, index)
    flag, value = _classify(fam, s, mats, kinds)
    return _Points(u, s, ds, _oscillatory(s), _unstable_tol(s), flag, value)


def _suspicious(left: _Points, right: _Points, kinds: Sequence[str]) -> NDArray[np.bool_]:
    """Whether each interval ``[left.u, right.u]`` may hide the onset of each kind, (n, K).

    Branches are matched between the ends (nearest neighbours, :func:`_match`). For a
    branch with real parts ``f0, f1``, slopes ``d0, d1`` (``ds/du``) and width ``h``,
    the cubic Hermite interpolant is the chord plus
    ``E(t) = t (1 - t) [alpha (1 - t) - beta t]`` with ``alpha = h d0 - (f1 - f0)``
    and ``beta = h d1 - (f1 - f0)``, so ``|E| <= 4/27 (|alpha| + |beta|)``. The real
    part is taken to lie within ``[min(f0, f1) - m, max(f0, f1) + m]`` with
    ``m = 8/27 (|alpha| + |beta|)``: the cubic's own excursion plus as much again as a
    safety margin. This bound is exact for straight lines, twice the true excursion
    for parabolas, and grows when the data at the two ends do not fit one smooth
    curve (a coarse interval, a mismatched branch, an exceptional point) - which is
    where the interval should be split anyway.

    Flutter may set in if an oscillatory branch's bound exceeds the rounding level
    ``tol`` (branches real at both ends do not count: a complex "bubble" between two
    real ends inside one interval is not looked for). A static crossing may hide
    where a real branch's bounds reach beyond ``-tol`` and ``+tol``: an eigenvalue
    resting at zero to rounding is neutral, not crossing, and is not refined forever.
    """
    _, f0, f1, m0, m1, osc1 = _matched_branches(left, right)
    with np.errstate(invalid="ignore", over="ignore"):
        chord = f1 - f0
        dev = _HERMITE_MARGIN * (np.abs(m0 - chord) + np.abs(m1 - chord))
    dev = np.where(np.isnan(dev), np.inf, dev)
    upper = np.maximum(f0, f1) + dev
    lower = np.minimum(f0, f1) - dev
    tol = np.maximum(left.tol, right.tol)[:, None]
    out = []
    for kind in kinds:
        if kind == "flutter":
            out.append(((left.osc | osc1) & (upper > tol)).any(axis=1))
        else:
            out.append(((~left.osc | ~osc1) & (lower < -tol) & (upper > tol)).any(axis=1))
    return np.stack(out, axis=-1)


def _matched_branches(
    left: _Points, right: _Points
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """Per interval and branch: ``(h, f0, f1, h d0, h d1, oscillatory at the right end)``.

    ``f`` are real parts, ``d`` their u-derivatives; branches are matched between the
    ends by nearest neighbours (:func:`_match`).
    """
    h = (right.u - left.u)[:, None]
    matched = _match(_finite(left.s), _finite(right.s))
    f1 = np.take_along_axis(right.s.real, matched, axis=1)
    d1 = np.take_along_axis(right.ds.real, matched, axis=1)
    osc1 = np.take_along_axis(right.osc, matched, axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        return h, left.s.real, f1, h * left.ds.real, h * d1, osc1


def _crossing_guess(left: _Points, right: _Points, kind: str) -> FloatArray:
    """Where the first branch crosses in each bracket ``[left.u, right.u]``, by its Hermite cubic.

    Flutter: an oscillatory branch rising through the rounding level ``tol``; static:
    a real branch crossing zero either way (a positive real eigenvalue turning
    negative can also flip the sign of ``det A``). A few clamped Newton steps on the
    cubic from the chord's root. ``nan`` where no branch qualifies. Only a first
    estimate for :func:`_root`, which keeps the bracket.
    """
    h, f0, f1, m0, m1, osc1 = _matched_branches(left, right)
    if kind == "flutter":
        level = right.tol[:, None]
        cand = (f0 <= level) & (f1 > level) & osc1
    else:
        level = np.zeros_like(h)
        cand = (np.sign(f0) != np.sign(f1)) & ~osc1
    with np.errstate(all="ignore"):
        chord = f1 - f0
        c2, c3 = 3.0 * chord - 2.0 * m0 - m1, m0 + m1 - 2.0 * chord
        t = (level - f0) / chord
        for _ in range(6):
            H = f0 - level + t * (m0 + t * (c2 + t * c3))
            dH = m0 + t * (2.0 * c2 + 3.0 * t * c3)
            t = np.clip(t - H / dH, 0.0, 1.0)
    t = np.where(cand & np.isfinite(t), t, np.inf).min(axis=1)
    return np.where(np.isfinite(t), left.u + t * h[:, 0], np.nan)


def _finite(s: ComplexArray) -> ComplexArray:
    """``s`` with non-finite parts clipped (for matching; a sampled ``z = 0`` gives ``-inf``)."""
    if np.isfinite(s).all():
        return s
    big = 1e300
    return np.clip(np.nan_to_num(s.real), -big, big) + 1j * np.clip(np.nan_to_num(s.imag), -big, big)


def _root(
    probe: Callable[[FloatArray, NDArray[np.intp]], tuple[NDArray[np.bool_], FloatArray]],
    lo: FloatArray,
    hi: FloatArray,
    f_lo: FloatArray,
    f_hi: FloatArray,
    guess: FloatArray | None = None,
) -> FloatArray:
    """Batched bracketing root finder between ``probe(lo)`` false and ``probe(hi)`` true.

    ``probe(u, idx)`` evaluates problems ``idx[i]`` at ``u[i]`` and returns the flag
    (which decides the side) and an indicator value (its magnitude is used, signed
    like the flag; ``f_lo``, ``f_hi`` at the ends). Dekker's scheme: a secant step
    through the two latest probes if it lands inside the bracket, else a bisection
    step, and a bisection step as well whenever two steps in a row failed to halve the
    bracket; steps are kept ``rtol u / 4`` inside the bracket, so that a converged
    estimate straddles the root. A ``guess`` inside the bracket is probed first, at
    ``guess -+ 1e-6 (hi - lo)`` (one call for both), so that a good estimate is
    followed by a secant step on a nearly linear piece. Stops when the bracket is no
    wider than ``_ROOT_RTOL * max(|lo|, |hi|)``, when its midpoint is no longer strictly
    inside (adjacent floats), or after ``_ROOT_MAX_ITER`` steps; returns the midpoints.
    """
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    xa, fa = lo.copy(), -np.abs(f_lo)  # the two latest probes, b the newest
    xb, fb = hi.copy(), np.abs(f_hi)

    def update(act: NDArray[np.intp], x: FloatArray, up: NDArray[np.bool_], val: FloatArray) -> None:
        inside = (lo[act] < x) & (x < hi[act])
        hi[act[inside & up]] = x[inside & up]
        lo[act[inside & ~up]] = x[inside & ~up]
        xa[act], fa[act] = xb[act], fb[act]
        xb[act], fb[act] = x, np.where(up, np.abs(val), -np.abs(val))

    if guess is not None:
        act = np.flatnonzero((lo < guess) & (guess < hi))
        if act.size:
            eps = np.maximum(1e-6 * (hi[act] - lo[act]), 0.25 * _ROOT_RTOL * np.abs(guess[act]))
            pair = np.concatenate([np.maximum(guess[act] - eps, lo[act]), np.minimum(guess[act] + eps, hi[act])])
            up, val = probe(pair, np.concatenate([act, act]))
            n = act.size
            update(act, pair[:n], up[:n], val[:n])
            update(act, pair[n:], up[n:], val[n:])
    stalls = np.zeros(lo.size, dtype=np.intp)  # steps since the bracket last halved
    w_ref = hi - lo
    for _ in range(_ROOT_MAX_ITER):
        w = hi - lo
        mid = lo + 0.5 * w
        scale = np.maximum(np.abs(lo), np.abs(hi))
        act = np.flatnonzero((w > _ROOT_RTOL * scale) & (lo < mid) & (mid < hi))
        if act.size == 0:
            break
        a, b = lo[act], hi[act]
        with np.errstate(all="ignore"):
            x = xb[act] - fb[act] * (xb[act] - xa[act]) / (fb[act] - fa[act])
        bisect = ~((a < x) & (x < b)) | (stalls[act] >= 2)
        pad = 0.25 * _ROOT_RTOL * scale[act]
        x = np.where(bisect, mid[act], np.clip(x, a + pad, b - pad))
        update(act, x, *probe(x, act))
        w_new = hi[act] - lo[act]
        reset = bisect | (w_new <= 0.5 * w_ref[act])
        w_ref[act] = np.where(reset, w_new, w_ref[act])
        stalls[act] = np.where(reset, 0, stalls[act] + 1)
    return lo + 0.5 * (hi - lo)


def _first_true(mask: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Index of the first ``True`` along the last axis, or ``-1``."""
    first = mask.argmax(axis=-1)
    return np.where(mask.any(axis=-1), first, -1)


def _onsets(fam: _Family, u: FloatArray, n_sets: int, kinds: Sequence[str]) -> FloatArray:
    """First speed in ``[u[0], u[-1]]`` with each kind of instability, per parameter set.

    Returns (n_sets, len(kinds)): ``u[0]`` if already unstable there, ``nan`` if
    never. The search (see the comment above :data:`_KINDS`):

    1. Eigenvalues at the grid ``u``; exact derivatives ``ds/du`` at the grid points
       up to the first unstable one (intervals beyond it cannot matter).
    2. Refinement: intervals that lie left of the first unstable speed known so far
       and that :func:`_suspicious` cannot clear are halved, at most
       ``_REFINE_BATCH`` per set and round, leftmost first (a new unstable point makes
       everything right of it irrelevant), until none is left, or they are narrower
       than ``_REFINE_RTOL * max(u, _U_REF)``. An unstable band is found if some
       branch's real part approaches the axis smoothly enough for the Hermite bound
       to see it; a band invisible both in values and slopes at the samples (say, a
       spike much narrower than the grid step) is not. If :data:`REFINE_MAX_ROUNDS`
       rounds do not finish the job, a ``RuntimeWarning`` says so.
    3. :func:`_root` shrinks each first bracket to ``_ROOT_RTOL`` relative width.
    """
    n, K = u.size, len(kinds)
    sets_grid = np.repeat(np.arange(n_sets), n)

    def index_of(sets: NDArray[np.intp]) -> Any:
        return sets if fam.batched else None

    u_all = np.tile(u, n_sets)
    s, mats = fam.eigenvalues(u_all, index_of(sets_grid))
    flag, value = _classify(fam, s, mats, kinds)
    first = _first_true(flag.reshape(n_sets, n, K).transpose(0, 2, 1))  # (n_sets, K)
    rows = np.arange(n_sets)[:, None] * n
    hit = first > 0
    f_u = np.where(first >= 0, u[np.maximum(first, 0)], np.inf)  # first unstable speed known
    lo_u = np.where(hit, u[np.maximum(first - 1, 0)], np.where(first == 0, -np.inf, np.inf))
    kk = np.broadcast_to(np.arange(K), (n_sets, K))
    f_val = value[rows + np.maximum(first, 0), kk]
    lo_val = value[rows + np.maximum(first - 1, 0), kk]

    # Derivatives (an eigendecomposition) only where an interval can matter: up to the
    # first unstable grid point of each kind, everywhere for a kind never seen.
    j = np.tile(np.arange(n), n_sets)
    need = j <= np.repeat(np.where(first < 0, n - 1, first).max(axis=1), n)
    idx = np.flatnonzero(need)
    s_d, ds_d, _ = fam.eigen_derivatives(u_all[idx], index_of(sets_grid[idx]))
    grid = _Points(u_all[idx], s_d, ds_d, _oscillatory(s_d), _unstable_tol(s_d), flag[idx], value[idx])
    pos = np.full(n_sets * n, -1)
    pos[idx] = np.arange(idx.size)

    guess = np.full((n_sets, K), np.nan)  # Hermite estimates of the crossings in the brackets
    for k, kind in enumerate(kinds):
        at = np.flatnonzero(hit[:, k])
        if at.size:
            i = rows[at, 0] + first[at, k]
            guess[at, k] = _crossing_guess(grid.take(pos[i - 1]), grid.take(pos[i]), kind)

    left_flat = np.flatnonzero(need[:-1] & need[1:] & (j[:-1] < n - 1))
    left, right = grid.take(pos[left_flat]), grid.take(pos[left_flat + 1])
    sets = sets_grid[left_flat]
    susp = _suspicious(left, right, kinds)
    for _ in range(REFINE_MAX_ROUNDS):
        relevant = (susp & (right.u[:, None] <= lo_u[sets])).any(axis=1)
        wide = right.u - left.u > _REFINE_RTOL * np.maximum(np.maximum(left.u, right.u), _U_REF)
        keep = np.flatnonzero(relevant & wide)
        left, right, sets, susp = left.take(keep), right.take(keep), sets[keep], susp[keep]
        if keep.size == 0:
            break
        order = np.lexsort((left.u, sets))
        rank = np.arange(order.size) - np.searchsorted(sets[order], sets[order])
        chosen, rest = order[rank < _REFINE_BATCH], order[rank >= _REFINE_BATCH]
        a, b, cs = left.take(chosen), right.take(chosen), sets[chosen]
        mid = _evaluate(fam, a.u + 0.5 * (b.u - a.u), index_of(cs), kinds)
        for k in range(K):
            new = np.flatnonzero(mid.flag[:, k] & (mid.u < f_u[cs, k]))
            if new.size:
                new = new[np.lexsort((mid.u[new], cs[new]))]
                new = new[np.unique(cs[new], return_index=True)[1]]  # the leftmost per set
                f_u[cs[new], k], f_val[cs[new], k] = mid.u[new], mid.value[new, k]
                lo_u[cs[new], k], lo_val[cs[new], k] = a.u[new], a.value[new, k]
                guess[cs[new], k] = _crossing_guess(a.take(new), mid.take(new), kinds[k])
        children_l, children_r = _Points.concat([a, mid]), _Points.concat([mid, b])
        left = _Points.concat([left.take(rest), children_l])
        right = _Points.concat([right.take(rest), children_r])
        sets = np.concatenate([sets[rest], cs, cs])
        susp = np.concatenate([susp[rest], _suspicious(children_l, children_r, kinds)])
    else:
        relevant = (susp & (right.u[:, None] <= lo_u[sets])).any(axis=1)
        if relevant.any():
            ends = zip(left.u[relevant][:3], right.u[relevant][:3], strict=True)
            where = ", ".join(f"[{x:.6g}, {y:.6g}]" for x, y in ends)
            warnings.warn(
                f"critical speed search: {int(relevant.sum())} interval(s) near the stability "
                f"boundary still unresolved after {REFINE_MAX_ROUNDS} refinement rounds (e.g. "
                f"{where}); an instability inside them may have been missed",
                RuntimeWarning,
                stacklevel=3,
            )

    out = np.where(np.isfinite(f_u), f_u, np.nan)
    for k, kind in enumerate(kinds):
        todo = np.flatnonzero(np.isfinite(lo_u[:, k]) & np.isfinite(f_u[:, k]))
        if todo.size == 0:
            continue

        def probe(
            x: FloatArray, idx: NDArray[np.intp], kind: str = kind, todo: NDArray[np.intp] = todo
        ) -> tuple[NDArray[np.bool_], FloatArray]:
            s, mats = fam.eigenvalues(x, index_of(todo[idx]))
            flag, value = _classify(fam, s, mats, (kind,))
            return flag[:, 0], value[:, 0]

        out[todo, k] = _root(probe, lo_u[todo, k], f_u[todo, k], lo_val[todo, k], f_val[todo, k], guess[todo, k])
    return out


def _grid(u_max: float, n_grid: int, u_min: float = 0.0) -> FloatArray:
    """``n_grid`` speeds from ``u_min`` to ``u_max``, uniform in ``asinh((u - u_min) / _GRID_SCALE)``.

    Nearly even spacing for a span up to a few ``_GRID_SCALE``; for a large ``u_max``
    the spacing grows in proportion to ``u - u_min``, so that small speeds, where the
    instabilities of the paper's wings lie, stay resolved. The refinement of
    :func:`_onsets`, not the grid, is what finds narrow bands.
    """
    real("u_max", u_max, low=0.0, low_open=True, what="largest flow speed")
    if not isinstance(n_grid, (int, np.integer)) or n_grid < 2:
        raise InvalidParameterError(f"n_grid must be an integer >= 2, got {n_grid!r}")
    u_min = float(check_flow_speed(u_min, "u_min"))
    if not u_min < u_max:
        raise InvalidParameterError(f"u_min must be < u_max = {u_max:g}, got {u_min:g}")
    span = float(u_max) - u_min
    t = np.linspace(0.0, 1.0, int(n_grid))
    u = u_min + _GRID_SCALE * np.sinh(t * np.arcsinh(span / _GRID_SCALE))
    u[0], u[-1] = u_min, float(u_max)
    return u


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


def _onset_mode(fam: _Family, params: WingParams, u: float, kind: str) -> tuple[complex, dict[str, float]]:
    """The crossing eigenvalue at ``u`` and its energy shares."""
    mats = fam.matrices(np.array([u]))[0]
    z, vecs = np.linalg.eig(mats)
    s = fam.s_eigenvalues(z)
    if kind == "flutter":
        cand = np.where(_oscillatory(s), s.real, -np.inf)
        i = int(np.argmax(np.where(s.imag >= 0, cand, -np.inf)))
    else:
        i = int(np.argmin(np.where(_oscillatory(s), np.inf, np.abs(s))))
    shares = _energy_shares(vecs[:, i : i + 1], np.diag(mass_matrix(params)), np.diag(structural_stiffness(params)))[0]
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

    Both crossings are searched on a grid of ``n_grid`` speeds (evenly spaced up to
    about ``u_min + 5``, geometric beyond), refined adaptively wherever an eigenvalue
    branch may reach the imaginary axis between grid points: the branches' real parts
    are bounded on each interval by their cubic Hermite interpolants (values and exact
    derivatives ``ds/du``) plus a safety margin, and intervals whose bound reaches
    the axis are halved until cleared or smaller than ``1e-10 max(u, 1)``. The first
    bracket is then shrunk to a width of ``1e-12 u``. So an unstable band much narrower
    than the grid step is found when a branch approaches the axis smoothly there; a
    feature visible neither in the eigenvalues nor in their slopes at the sampled
    speeds cannot be. A loop that is already unstable at ``u_min`` reports ``u_min``.

    Parameters
    ----------
    params:
        The wing.
    u_max:
        Largest flow speed examined.
    gain, actuated, dt:
        As in :func:`eigen_sweep`: without ``gain`` the open loop. A callable gain is
        also evaluated at ``u + 1e-6 max(u, 1)`` (a forward difference for ``dK/du``).
    n_grid:
        Number of grid speeds the search starts from.
    u_min:
        Smallest flow speed examined (e.g. the design speed of a controller, to find
        where it loses stability above it).
    """
    fam = _Family(params, gain, actuated, dt)
    u = _grid(u_max, n_grid, u_min)
    found = _onsets(fam, u, 1, _KINDS)[0]
    u_f, u_d_num = (None if math.isnan(v) else float(v) for v in found)

    if fam.closed_loop:
        u_d = u_d_num
    else:
        closed = divergence_speed(params)
        u_d = None if closed is None or closed > u_max else max(closed, float(u[0]))

    candidates = [(v, k) for v, k in ((u_f, "flutter"), (u_d, "divergence")) if v is not None]
    if not candidates:
        return CriticalSpeeds(float(u_max), u_f, None, u_d, u_d_num, None, None, None, {}, (), fam.closed_loop, fam.dt)
    u_c, kind = min(candidates)
    freq = None
    if u_f is not None:
        lam_f, _ = _onset_mode(fam, params, u_f, "flutter")
        freq = abs(lam_f.imag)
    lam, shares = _onset_mode(fam, params, u_c, kind)
    dominant = tuple(sorted((k for k, v in shares.items() if v >= 0.1), key=lambda k: -shares[k]))
    return CriticalSpeeds(
        float(u_max), u_f, freq, u_d, u_d_num, u_c, kind, lam, shares, dominant, fam.closed_loop, fam.dt
    )


def flutter_speed(params: WingParams, *, u_max: float = 5.0, n_grid: int = 101) -> float | None:
    """Open-loop flutter speed only (to 1e-12 relative), or ``None`` if none up to ``u_max``.

    The lean path used where only the number matters (no mode analysis); the same
    adaptive search as :func:`critical_speeds`, for the flutter crossing alone.
    """
    fam = _Family(params)
    found = float(_onsets(fam, _grid(u_max, n_grid), 1, ("flutter",))[0, 0])
    return None if math.isnan(found) else found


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
    evaluated in one stack (parameter sets x speed grid); the adaptive refinement
    and the root finding of :func:`critical_speeds` run batched over all sets. The
    divergence speed is eq. (19).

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
    stacked: dict[str, Any] = {n: np.array([getattr(p, n) for p in sets]) for n in names}
    stacked["aero"], stacked["unsteady"] = params.aero, params.unsteady
    fam = _Family(stacked)
    u_f = _onsets(fam, _grid(u_max, n_grid), len(sets), ("flutter",))[:, 0]
    u_d = np.array([np.nan if (d := divergence_speed(p)) is None or d > u_max else d for p in sets])
    crit = np.fmin(u_f, u_d)
    kind = np.where(np.isnan(crit), "", np.where(u_f == crit, "flutter", "divergence"))
    shape = (yv.size, xv.size)
    return StabilityMap(
        xn, xv, yn, yv, float(u_max), u_f.reshape(shape), u_d.reshape(shape), crit.reshape(shape), kind.reshape(shape)
    )


# ----------------------------------------------------------------------------------------------
# Under uncertainty
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpeedDistribution:
    """Critical speeds of many drawn wings and the probability of stability per speed.

    Attributes
    ----------
    params:
        The ``n`` drawn wings (``flutter_env.uncertainty.draw_params``).
    flutter_speed, divergence_speed, critical_speed:
        (n,) first onsets up to ``u_max`` (``nan``: none); for a closed loop, of that loop
        (divergence: the numerical crossing).
    speeds, stable_share:
        The speeds examined and, at each, the share of draws whose loop is stable there
        (every eigenvalue ``Re s < 0``, ``|z| < 1`` for a sampled loop), computed directly,
        so that a loop that regains stability above an onset counts as stable again.
    closed_loop:
        Whether a gain was applied.
    """

    params: list[WingParams]
    flutter_speed: FloatArray
    divergence_speed: FloatArray
    critical_speed: FloatArray
    speeds: FloatArray
    stable_share: FloatArray
    u_max: float
    closed_loop: bool

    def quantiles(self, q: Sequence[float] = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)) -> dict[str, Any]:
        """Quantiles of the critical, flutter and divergence speeds (``nan`` draws count as beyond ``u_max``)."""
        out: dict[str, Any] = {"q": list(q)}
        for name in ("critical_speed", "flutter_speed", "divergence_speed"):
            v = np.where(np.isnan(getattr(self, name)), np.inf, getattr(self, name))
            qs = np.quantile(v, q, method="inverted_cdf")  # an empirical quantile: no inf - inf
            out[name] = [None if not np.isfinite(x) else float(x) for x in qs]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "n": len(self.params),
            "u_max": self.u_max,
            "closed_loop": self.closed_loop,
            "quantiles": self.quantiles(),
            "speeds": self.speeds.tolist(),
            "stable_share": self.stable_share.tolist(),
            "share_without_instability": float(np.mean(np.isnan(self.critical_speed))),
        }


def flutter_speed_distribution(
    params: WingParams,
    uncertainty: Any,
    n: int = 2000,
    *,
    seed: int = 0,
    gain: Gain | None = None,
    actuated: str | Iterable[str] = DOF_NAMES,
    dt: float | None = None,
    speeds: ArrayLike | None = None,
    u_max: float = 5.0,
    n_grid: int = 101,
) -> SpeedDistribution:
    """Flutter and divergence speeds over ``n`` draws of ``uncertainty``, batched; stability per speed.

    Parameters
    ----------
    params:
        The nominal wing.
    uncertainty:
        Spreads as for the environment's ``uncertainty`` keyword: ``{field: s}`` (lognormal,
        truncated at 3 s) or ``{field: [lo, hi]}`` (uniform factors); see :mod:`flutter_env.uncertainty`.
    n, seed:
        Number of draws and the seed of their generator.
    gain, actuated, dt:
        As in :func:`critical_speeds`: a fixed or scheduled state feedback designed on the
        nominal wing, applied to every drawn wing (``None``: the open loop).
    speeds:
        Speeds at which the share of stable draws is reported (default 50 speeds up to ``u_max``).
    u_max, n_grid:
        Search range and grid of the onsets (refined adaptively, as in :func:`critical_speeds`).
    """
    from flutter_env.uncertainty import CANDIDATES, draw_params, parse_uncertainty

    n = integer("n", n, low=1, high=1_000_000)
    spreads = parse_uncertainty(uncertainty)
    if not spreads:
        raise InvalidParameterError("uncertainty must name at least one parameter, e.g. {'k1': 0.2}")
    rng = np.random.default_rng(integer("seed", seed, low=0))
    wings = draw_params(params, spreads, rng.random((n, CANDIDATES * len(spreads))))
    stacked: dict[str, Any] = {name: np.array([getattr(w, name) for w in wings]) for name in WingParams.names()}
    stacked["aero"], stacked["unsteady"] = params.aero, params.unsteady
    fam = _Family(stacked, gain, actuated, dt)
    grid = _grid(u_max, n_grid)
    found = _onsets(fam, grid, n, _KINDS)
    u_f, u_d = found[:, 0], found[:, 1]
    if not fam.closed_loop:  # eq. (19) where it applies, as critical_speeds reports it
        eq19 = np.array([np.nan if (d := divergence_speed(w)) is None or d > u_max else d for w in wings])
        u_d = eq19
    u_eval = np.linspace(0.0, u_max, 51)[1:] if speeds is None else check_flow_speed(np.asarray(speeds, float))
    if u_eval.ndim != 1 or u_eval.size == 0:
        raise InvalidParameterError("speeds must be a non-empty 1-D sequence of flow speeds")
    sets = np.repeat(np.arange(n), u_eval.size)
    s, _ = fam.eigenvalues(np.tile(u_eval, n), sets)
    stable = (s.real < -_unstable_tol(s)[..., None]).all(axis=-1).reshape(n, u_eval.size)
    return SpeedDistribution(
        wings, u_f, u_d, np.fmin(u_f, u_d), u_eval, stable.mean(axis=0), float(u_max), fam.closed_loop
    )
