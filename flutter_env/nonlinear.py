r"""Unlinearized equations of motion of the two-plate wing, with optional structural and aerodynamic nonlinearities.

The model of :mod:`flutter_env.model` without its linearization: Lagrange's equations (8)
of the paper's energies and forces (1)-(10), nondimensional by eq. (15) exactly like the
linear model, whose matrices ``A(u), B, G`` of eq. (21) are the linearization of these
equations at rest (``tests/test_nonlinear.py``)::

    M(q) q'' = f(q, q', tau, w, u),      x = [phi1, phi2, theta1, theta2, q'],   x' = [q', M(q)^-1 f]

Everything is nondimensional (eq. 15): time ``tau = omega0 t``, flow speed ``u = U/(l1 omega0)``,
gust ``w = W/(l1 omega0)`` (vertical, positive upwards), torques and energies divided by ``k0``.
``scripts/derive_nonlinear.py`` derives the equations with sympy and generates
:mod:`flutter_env._nonlinear_generated`; its docstring is the full derivation. In short:

Kinematics
    The positions (10) extended to every point ``(x, y)`` of a plate,
    ``r_in = (x cos theta1, y cos phi1, x sin theta1 + y sin phi1)`` and
    ``r_out = (x cos theta2, l1 cos phi1 + y cos phi2, x sin theta2 + l1 sin phi1 + y sin phi2)``,
    exactly, without small-angle approximations. Valid for ``|phi_i|, |theta_i| < pi/2``.
Kinetic energy (4)
    ``T = m integral |v|^2 dA = 1/2 q'^T M(q) q'``: the couplings of ``M`` carry
    ``cos theta_i cos phi_j`` and ``cos(phi1 - phi2)``; at rest ``M(0)`` is the mass matrix of (16).
Lift forces (1)-(3)
    Along the unit normal of each plate,
    ``n_i = (-sin theta_i cos phi_i, -cos theta_i sin phi_i, cos theta_i cos phi_i) / nu_i``,
    ``nu_i = sqrt(1 - sin^2 theta_i sin^2 phi_i)``
    (eq. (1) with its y-component read as ``-sin phi_i``, see docs/paper_errata.md, agrees with
    it to second order), of magnitude ``F_i = -chi (a + b) l_i u^2 f(alpha_i)`` (nondimensional),
    with the angle of attack
    ``alpha_i = theta_i - sign (z_i' - w)/u``, ``sign = +1`` for ``aero="paper"`` and ``-1`` for
    ``aero="quasi-steady"``, ``z_1' = gamma1 cos phi1 phi1'``, ``z_2' = cos phi1 phi1' + gamma2 cos phi2 phi2'``
    (the bending velocity of the lift point, from (10)), acting at the lift points (10) through (9).
Torques
    Generalized forces on the four coordinates (``B_tau`` = identity columns), held over a step.
Unsteady lift (``aero="unsteady"``)
    Twelve states ``x = [q, q', zeta]``, those of the unsteady law of :mod:`flutter_env.model` in
    its order. Each plate's quasi-steady lift ``lq_i = u^2 f(alpha_i)`` (``sign = -1``; ``z_i'``
    the vertical velocity of the downwash point ``x_w = UnsteadyLift.downwash_x``, its pitch part
    ``x_w cos theta_i theta_i'`` included) drives two lags,
    ``zeta_ij' = 2 b_j / (a + b) (lq_i - u zeta_ij)``, and Wagner's lift
    ``(1 - A1 - A2) lq_i + u (A1 zeta_i1 + A2 zeta_i2)`` (Jones' form) loads the structure in its
    place. The lag rows are linear in ``lq`` and ``zeta``, so the linearization at rest is the
    linear unsteady model's; with a settled wake (``zeta_ij = lq_i / u``) the lift is the
    quasi-steady one at any amplitude. No apparent mass (``UnsteadyLift(apparent_mass=True)`` is
    refused).

Nonlinearities, each optional:

``cubic_stiffness={"g1": kappa, ...}``
    The spring on a coordinate exerts ``k (e + kappa e^3)`` instead of ``k e``: hardening for
    ``kappa > 0``, softening for ``kappa < 0`` (then the spring moment vanishes at
    ``|e| = 1/sqrt(-kappa)`` and the structure diverges beyond). Potential ``k (e^2/2 + kappa e^4/4)``.
``freeplay={"theta1": delta, ...}``
    A dead band of half-width ``delta >= 0`` (rad) in that spring: the deflection is
    ``e = q - clip(q, -delta, delta)``, i.e. no moment for ``|q| <= delta`` and ``k (q - delta sign q)``
    beyond (continuous, with a kink: the integrator's order drops at the kinks).
``lift="stall"``
    A saturating lift curve ``f(alpha) = alpha_s tanh(alpha / alpha_s)`` (``alpha_s`` =
    ``stall_angle``, rad) instead of ``f(alpha) = alpha``: the lift slope at ``alpha = 0`` is the
    paper's, and ``|F_i| <= chi (a + b) l_i u^2 alpha_s`` for every motion, so the power the flow
    can feed into the structure is bounded while the dashpots' dissipation grows with the
    square of the rates: oscillations above the flutter speed end on a limit cycle.

Springs are keyed by their constant (``k1, k2, g1, g2``) or equally by their coordinate
(``phi1, phi2, theta1, theta2``).

The state derivative comes in entry points printed from the same sympy expressions: over
numpy arrays with a leading batch axis (:meth:`NonlinearModel.rhs`; each environment may have
its own drawn wing parameters), over Python floats with ``math`` functions (the ``*_scalar``
methods, a reference), and the time step as a loop over wings compiled by numba
(:meth:`NonlinearModel.step`, :meth:`~NonlinearModel.simulate`, the environments' step: one
wing or many through the same machine code). The compiled loop evaluates sine and cosine by
fdlibm's polynomials (within a few ``1e-16`` of libm's) so that it vectorizes over wings; it is
compiled on first use for each combination of the nonlinearities (some seconds) and cached on
disk by numba for later processes. The time step is the classical fourth-order Runge-Kutta
method (local error ``O(h^5)``, global ``O(h^4)``, ``h = dt / substeps``) with torque and gust
held over the step.

Accuracy of the step
    RK4 advances a mode ``e^(lambda t)`` by ``R(lambda h)`` instead of ``e^(lambda h)``, a relative
    error of about ``|lambda h|^5 / 120`` per substep, so along a time ``t`` the trajectory's error
    relative to the motion's amplitude grows like ``t |lambda| |lambda h|^4 / 120``.
    :func:`accurate_substeps` picks the fewest substeps that keep this rate at or below
    :data:`ERROR_RATE` (``5e-6`` per unit of nondimensional time: ``1e-4`` of the amplitude after
    200 steps of ``dt = 0.1``) for the fastest mode ``|lambda|max`` of the wing's linearization at
    the flow speed (hardening springs at their tangent stiffness at :data:`HARDENING_AMPLITUDE`).
    It is the default (``substeps=None``) of :meth:`NonlinearModel.simulate` and of
    :func:`flutter_env.lco.lco_diagram`. One RK4 step per step at ``dt = 0.1`` is 3 % off after 200
    steps.
The environments' step
    :meth:`NonlinearModel.step_exponential`, an exponential RK4 (Lawson): the linearization at
    rest is advanced exactly by its zero-order hold and RK4 integrates only the nonlinear
    remainder, so the step is exact for the linear equations. Its error has no bound as simple
    as RK4's: :func:`exponential_substeps` measures it on probe motions and picks the fewest
    substeps that meet :data:`ERROR_RATE` (one on the benchmark's nonlinear track);
    ``tests/test_nonlinear.py`` holds the environments' default to a converged integration
    (DOP853, ``rtol`` 1e-12) without flow and above the flutter speed.

Example
-------
>>> from flutter_env.params import get_preset
>>> from flutter_env.nonlinear import NonlinearModel
>>> model = NonlinearModel(get_preset("fig2"), lift="stall", stall_angle=0.1)
>>> x = model.step_scalar((0.05, 0, 0, 0, 0, 0, 0, 0), (0, 0, 0, 0), 0.0, 0.3, dt=0.1)
>>> len(x)
8
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flutter_env import _nonlinear_generated as _gen
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.model import DOF_NAMES, N_DOF, N_LAG, N_STATE, StateSpace, is_unsteady, plunge_sign
from flutter_env.params import WingParams, stacked_fields
from flutter_env.validate import choice, integer, real

__all__ = [
    "ERROR_RATE",
    "HARDENING_AMPLITUDE",
    "LIFT_LAWS",
    "MAX_SUBSTEPS",
    "PROBE_AMPLITUDE",
    "PROBE_TIME",
    "SPRING_NAMES",
    "ExponentialMatrices",
    "NonlinearModel",
    "ScalarStepper",
    "Trajectory",
    "accurate_substeps",
    "exponential_matrices",
    "exponential_substeps",
    "fastest_rate",
]

FloatArray = NDArray[np.float64]

#: The lift curves ``f(alpha)``: the paper's linear one and the saturating ``alpha_s tanh(alpha/alpha_s)``.
LIFT_LAWS = ("linear", "stall")
#: The spring constant acting on each coordinate of :data:`~flutter_env.model.DOF_NAMES` (eq. 6).
SPRING_NAMES: tuple[str, ...] = ("k1", "k2", "g1", "g2")
_SPRING_INDEX = {**{n: i for i, n in enumerate(SPRING_NAMES)}, **{n: i for i, n in enumerate(DOF_NAMES)}}
#: Error growth that :func:`accurate_substeps` allows: relative to the motion's amplitude, per unit of
#: nondimensional time (``1e-4`` after 200 steps of ``dt = 0.1``).
ERROR_RATE = 5e-6
#: Amplitude (rad) at whose tangent stiffness ``k (1 + 3 kappa a^2)`` a hardening spring enters
#: :func:`fastest_rate` (a hardened motion beyond it is faster: pass ``substeps`` explicitly).
HARDENING_AMPLITUDE = 0.5
#: Most substeps :func:`accurate_substeps` chooses (the environments' explicit range ends there too).
MAX_SUBSTEPS = 100


def fastest_rate(
    params: WingParams | Sequence[WingParams], speeds: ArrayLike, *, cubic_stiffness: Mapping[str, float] | None = None
) -> float:
    """The fastest mode ``max |lambda|`` of the wings' linearizations at rest over the flow speeds.

    The eigenvalues of ``A(u)`` of eq. (21) (:func:`flutter_env.model.state_matrix_polynomial`, the
    Jacobian of the unlinearized equations at rest) of every wing at every speed. Free play and
    softening springs only lower a spring's stiffness and stall only the lift slope, so they enter
    at their linear values; hardening springs (``kappa > 0``) at their tangent stiffness
    ``k (1 + 3 kappa a^2)`` at ``a =`` :data:`HARDENING_AMPLITUDE`.
    """
    from flutter_env.model import state_matrix_polynomial

    wings = [params] if isinstance(params, WingParams) else list(params)
    if not wings or not all(isinstance(p, WingParams) for p in wings):
        raise ParameterTypeError(f"params must be a WingParams or a sequence of them, got {params!r}")
    u = np.atleast_1d(np.asarray(speeds, dtype=float))
    if u.ndim != 1 or not np.all(np.isfinite(u)) or np.any(u < 0):
        raise InvalidParameterError(f"speeds must be finite flow speeds >= 0, got {speeds!r}")
    kappa = _spring_values("cubic_stiffness", cubic_stiffness, low=None, what="cubic coefficient kappa")
    table = {n: np.array([getattr(p, n) for p in wings], dtype=float) for n in WingParams.names()}
    for name, k in zip(SPRING_NAMES, kappa, strict=True):
        if k > 0:
            table[name] = table[name] * (1.0 + 3.0 * k * HARDENING_AMPLITUDE**2)
    rate = 0.0
    for aero in sorted({p.aero for p in wings}):
        rows = np.array([p.aero == aero for p in wings])
        poly = state_matrix_polynomial({**{n: v[rows] for n, v in table.items()}, "aero": aero})
        A = poly(u[:, None])  # (n_u, k, nx, nx)
        rate = max(rate, float(np.abs(np.linalg.eigvals(A.reshape(-1, *A.shape[-2:]))).max()))
    return rate


def accurate_substeps(dt: float, rate: float, *, error_rate: float = ERROR_RATE) -> int:
    """The fewest RK4 substeps per step ``dt`` whose error grows by at most ``error_rate`` per unit time.

    With the fastest mode ``rate = |lambda|max`` (:func:`fastest_rate`), RK4's error relative to the
    amplitude grows like ``|lambda| |lambda h|^4 / 120`` per unit time (module docstring): the
    substep must be ``h <= (120 error_rate / |lambda|^5)^(1/4)``. Returns ``ceil(dt / h)``, at least 1
    (not capped: compare with :data:`MAX_SUBSTEPS`).
    """
    dt = real("dt", dt, low=0.0, low_open=True, what="step, nondimensional time")
    rate = real("rate", rate, low=0.0, what="fastest mode |lambda|")
    error_rate = real("error_rate", error_rate, low=0.0, low_open=True, what="per unit time")
    if rate == 0.0:
        return 1
    h = (120.0 * error_rate / rate**5) ** 0.25
    return max(1, math.ceil(dt / h * (1.0 - 1e-12)))


#: Angle amplitude (rad) of the probe motions of :func:`exponential_substeps` (the benchmark's
#: large disturbances; the stall limit cycles above the flutter speed reach about 1.3 rad).
PROBE_AMPLITUDE = 0.5
#: Length of a probe motion of :func:`exponential_substeps`, nondimensional time.
PROBE_TIME = 20.0


def exponential_substeps(
    models: Sequence[NonlinearModel], speeds: ArrayLike, dt: float, *, error_rate: float = ERROR_RATE
) -> int:
    """The fewest exponential RK4 substeps per step ``dt`` (:meth:`NonlinearModel.step_exponential`) whose
    measured error grows by at most ``error_rate`` per unit time, relative to the motion's amplitude.

    The exponential step is exact for the linearization at rest, so its error is that of the
    nonlinear remainder alone and has no a-priori bound as simple as RK4's (:func:`accurate_substeps`):
    it is measured. Each model (one wing each) runs probe motions for :data:`PROBE_TIME` at each
    speed: released from rest at :data:`PROBE_AMPLITUDE` in each angle alone and in all four
    together (both signs), torque and gust zero, with ``n`` and ``2 n`` substeps; the error of
    ``n`` is ``16/15`` of their largest difference (Richardson, fourth order) until a probe fails
    (``|angle| > 1.4`` rad), over the largest amplitude of the motion, per unit time. Returns the
    fewest ``n`` that meets ``error_rate`` (doubling, then bisecting), or ``MAX_SUBSTEPS + 1`` if
    :data:`MAX_SUBSTEPS` does not.
    """
    dt = real("dt", dt, low=0.0, low_open=True, what="step, nondimensional time")
    error_rate = real("error_rate", error_rate, low=0.0, low_open=True, what="per unit time")
    u = np.unique(np.atleast_1d(np.asarray(speeds, dtype=float)))
    n_steps = max(1, math.ceil(PROBE_TIME / dt))
    nx = {m.n_state for m in models}
    if len(nx) != 1:
        raise InvalidParameterError("models must all have the same state (all aero='unsteady' or none)")
    starts = np.zeros((N_DOF + 1, nx.pop()))  # the lag states start at zero
    starts[np.arange(N_DOF), np.arange(N_DOF)] = PROBE_AMPLITUDE
    starts[N_DOF, :N_DOF] = PROBE_AMPLITUDE
    x0 = np.concatenate([starts, -starts])
    cases = [(m, float(v)) for m in models for v in u]

    def rate(n: int) -> float:
        worst = 0.0
        for model, v in cases:
            coarse, fine = (_probe(model, x0, v, dt, k, n_steps) for k in (n, 2 * n))
            ok = np.isfinite(coarse) & np.isfinite(fine)
            ok = np.minimum.accumulate(ok.all(axis=2), axis=1)  # until a probe fails
            diff = np.where(ok[:, :, None], np.abs(coarse - fine), 0.0).max(axis=(1, 2))
            amp = np.where(ok[:, :, None], np.abs(fine), 0.0).max(axis=(1, 2))
            t = np.maximum(ok.sum(axis=1), 1) * dt
            worst = max(worst, float(np.max(16.0 / 15.0 * diff / np.maximum(amp, 1e-300) / t)))
        return worst

    lo, hi = 0, 1  # rate(lo) > error_rate (0: none tried)
    while rate(hi) > error_rate:
        if hi >= MAX_SUBSTEPS:
            return MAX_SUBSTEPS + 1
        lo, hi = hi, min(2 * hi, MAX_SUBSTEPS)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if rate(mid) <= error_rate else (mid, hi)
    return hi


def _probe(model: NonlinearModel, x0: FloatArray, u: float, dt: float, n: int, n_steps: int) -> FloatArray:
    """``(probes, n_steps, nx)`` states of the exponential step from ``x0``, NaN once beyond 1.4 rad."""
    N, nx = x0.shape
    X, T = np.ascontiguousarray(x0.T), np.zeros((N_DOF, N))
    W, U, RU = np.zeros(N), np.full(N, u), np.full(N, 1.0 / u if u > 0 else 0.0)
    mats = model.exponential_matrices(u, dt / n)
    nxt = np.empty_like(X)
    out = np.full((N, n_steps, nx), np.nan)
    alive = np.ones(N, dtype=bool)
    with np.errstate(all="ignore"):
        for k in range(n_steps):
            model.step_exponential_columns(X, T, W, U, RU, mats, dt / n, n, nxt)
            X, nxt = nxt, X
            alive &= np.all(np.abs(X[:N_DOF]) <= 1.4, axis=0) & np.all(np.isfinite(X), axis=0)
            X[:, ~alive] = 0.0
            out[alive, k] = X[:, alive].T
    return out


def _spring_values(name: str, value: Any, *, low: float | None, what: str) -> tuple[float, float, float, float]:
    """A mapping spring -> number as four floats in the order of ``DOF_NAMES`` (missing: 0)."""
    out = [0.0] * N_DOF
    if value is None:
        return tuple(out)  # type: ignore[return-value]
    if not isinstance(value, Mapping):
        raise ParameterTypeError(
            f"{name} must be None or a mapping from spring names {list(SPRING_NAMES)} (or coordinates "
            f"{list(DOF_NAMES)}) to numbers, got {value!r}"
        )
    seen: dict[int, str] = {}
    for key, v in value.items():
        if key not in _SPRING_INDEX:
            raise InvalidParameterError(
                f"{name} keys must be among {list(SPRING_NAMES)} or {list(DOF_NAMES)}, got {key!r}"
            )
        i = _SPRING_INDEX[key]
        if i in seen:
            raise InvalidParameterError(f"{name} names the spring of {DOF_NAMES[i]} twice ({seen[i]!r}, {key!r})")
        seen[i] = key
        out[i] = real(f"{name}[{key!r}]", v, low=low, what=what)
    return tuple(out)  # type: ignore[return-value]


def _lift_sign(p: WingParams) -> float:
    """The plunge-rate sign of the wing's lift law: ``aero="unsteady"`` lags the quasi-steady law's lift."""
    return -1.0 if is_unsteady(p) else plunge_sign(p)


def _lag_values(p: WingParams) -> tuple[float, ...]:
    """The wing's unsteady-lift constants in the order of :data:`_LAG_FIELDS` (checked for this model)."""
    lag = p.unsteady
    if is_unsteady(p) and lag.apparent_mass:
        raise InvalidParameterError(
            "unsteady.apparent_mass=True is not supported by the unlinearized dynamics (their mass matrix is "
            "the structure's); use apparent_mass=False with them"
        )
    return tuple(float(getattr(lag, f)) for f in _LAG_FIELDS)


#: The :class:`~flutter_env.params.UnsteadyLift` fields behind the generated module's ``lag_*`` and ``x_w``.
_LAG_FIELDS = ("A1", "A2", "b1", "b2", "downwash_x")
_LAG_PARAMS = ("lag_A1", "lag_A2", "lag_b1", "lag_b2", "x_w")


def _wing_arrays(params: Any) -> tuple[dict[str, Any], int | None]:
    """WingParams -> floats; a sequence of WingParams -> arrays of shape (N,); with ``sigma`` and the lag constants."""
    if isinstance(params, WingParams):
        values: dict[str, Any] = dict(params.numeric())
        values["sigma"] = _lift_sign(params)
        values.update(zip(_LAG_PARAMS, _lag_values(params), strict=True))
        return values, None
    if isinstance(params, (str, bytes)) or not isinstance(params, Sequence):
        raise ParameterTypeError(f"params must be a WingParams or a sequence of WingParams, got {params!r}")
    if len(params) == 0:
        raise InvalidParameterError("params must not be an empty sequence")
    for i, p in enumerate(params):
        if not isinstance(p, WingParams):
            raise ParameterTypeError(f"params[{i}] must be a WingParams, got {p!r}")
    values = {n: np.array([getattr(p, n) for p in params], dtype=float) for n in WingParams.names()}
    if len({is_unsteady(p) for p in params}) > 1:
        raise InvalidParameterError("params must all have aero='unsteady' or none of them (the state's length)")
    values["sigma"] = np.array([_lift_sign(p) for p in params])
    lag = np.array([_lag_values(p) for p in params]).T
    values.update(zip(_LAG_PARAMS, lag, strict=True))
    return values, len(params)


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of :meth:`NonlinearModel.simulate`.

    Attributes
    ----------
    t:
        ``(n,)`` times of the samples (nondimensional), the end of each recorded step.
    x:
        ``(N, n, nx)`` states (``nx`` 8, or 12 with the lag states of ``aero="unsteady"``); NaN after a run failed.
    failed:
        ``(N,)`` whether a run left ``|angle| <= angle_limit`` (or overflowed).
    """

    t: FloatArray
    x: FloatArray
    failed: NDArray[np.bool_]


class ScalarStepper:
    """A validated, bound single-environment step: ``stepper(x, tau, w) -> x_next`` (8 floats, 12 unsteady).

    Made by :meth:`NonlinearModel.scalar_stepper` for the hot loop of an environment: the flow
    speed, step and substeps are checked once, the call itself checks nothing (``x`` 8 or 12 floats,
    ``tau`` 4 floats, ``w`` a float, as the environment guarantees). It runs the compiled RK4 of
    :meth:`NonlinearModel.step` on one column, so one environment and a vector of them step
    through the same machine code (the same floats). Picklable.

    Attributes
    ----------
    flow_speed, dt, substeps:
        The bound flow speed ``u``, step and RK4 substeps per step.
    """

    __slots__ = (
        "_K",
        "_RU",
        "_T",
        "_U",
        "_W",
        "_X",
        "_f",
        "_flags",
        "_h",
        "_out",
        "_unsteady",
        "dt",
        "flow_speed",
        "substeps",
    )

    def __init__(
        self,
        flow_speed: float,
        dt: float,
        substeps: int,
        K: tuple[float, ...],
        flags: tuple[bool, bool, bool],
        unsteady: bool = False,
    ) -> None:
        self.flow_speed, self.dt, self.substeps = flow_speed, dt, substeps
        self._K, self._flags, self._h, self._unsteady = K, flags, dt / substeps, unsteady
        self._f = _rk4_columns(*flags, False, unsteady)
        nx = N_STATE + N_LAG if unsteady else N_STATE
        self._X, self._T, self._out = np.zeros((nx, 1)), np.zeros((N_DOF, 1)), np.zeros((nx, 1))
        self._W = np.zeros(1)
        self._U = np.array([flow_speed])
        self._RU = np.array([1.0 / flow_speed if flow_speed > 0 else 0.0])

    def __call__(self, x: Sequence[float], tau: Sequence[float], w: float = 0.0) -> list[float]:
        X = self._X
        X[:, 0] = x
        self._T[:, 0] = tau
        self._W[0] = w
        self._f(X, self._T, self._W, self._U, self._RU, self._K, self._h, self.substeps, self._out)
        return self._out[:, 0].tolist()

    def __repr__(self) -> str:
        return f"ScalarStepper(flow_speed={self.flow_speed!r}, dt={self.dt!r}, substeps={self.substeps!r})"

    def __reduce__(self) -> tuple[Any, ...]:
        return ScalarStepper, (self.flow_speed, self.dt, self.substeps, self._K, self._flags, self._unsteady)


class ExponentialMatrices(NamedTuple):
    """What the exponential step (:meth:`NonlinearModel.step_exponential`) knows of the linearization at
    rest ``x' = A x + B tau + G w`` (:func:`flutter_env.model.state_space`, all four torques), for a
    substep ``h``; the last axis is every wing's (1) or each wing's (N)."""

    E: FloatArray  # (nx, nx, M) e^(A h/2), the half-substep's flow (nx 8, or 12 with the lag states)
    P: FloatArray  # (nx, 5, M) its zero-order hold of [B, G]: the flow of the inputs held
    A: FloatArray  # (nx - 4, nx, M) A's bottom rows (its top rows are [0, I])
    BG: FloatArray  # (nx - 4, 5, M) [B, G]'s bottom rows (their top rows are zero)


def exponential_matrices(params: WingParams | Sequence[WingParams], u: ArrayLike, h: float) -> ExponentialMatrices:
    """:class:`ExponentialMatrices` of one wing at a speed ``u`` (``M = 1``), or of ``N`` wings (a sequence)
    at speeds ``u`` (a number or ``(N,)``; ``M = N``), for the substep ``h``."""
    from flutter_env.model import discretize, first_order_columns, state_space

    if isinstance(params, WingParams) and np.ndim(u) == 0:
        ss = state_space(params, float(u), DOF_NAMES)
        F = np.concatenate([ss.A, ss.B, ss.G], axis=1)[None]  # (1, nx, nx + 5)
    else:
        wings = [params] if isinstance(params, WingParams) else list(params)
        uu = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=float), (len(wings),)))
        F = first_order_columns(stacked_fields(wings), uu, DOF_NAMES).transpose(2, 0, 1)  # (N, nx, nx + 5)
    nx = F.shape[1]
    E, P = discretize(F[:, :, :nx], F[:, :, nx:], 0.5 * h)
    cols = lambda X: np.ascontiguousarray(X.transpose(1, 2, 0))  # noqa: E731  (the wings last)
    return ExponentialMatrices(cols(E), cols(P), cols(F[:, N_DOF:, :nx]), cols(F[:, N_DOF:, nx:]))


class NonlinearModel:
    """The unlinearized two-plate wing (see the module docstring for the equations).

    Parameters
    ----------
    params:
        A :class:`~flutter_env.params.WingParams` (one wing: the scalar and the batch entry
        points), or a sequence of ``N`` of them (one per environment: the batch entry points
        only, with batches of exactly ``N``). ``aero`` of each picks the sign of the plunge-rate
        term of its lift law; ``aero="unsteady"`` (every wing or none) lags the quasi-steady law's
        lift by Wagner's function (``UnsteadyLift``, ``apparent_mass=False``): the state has 12
        entries, ``[q, q']`` then the lag states :data:`~flutter_env.model.LAG_NAMES`, in the order
        of the linear model (module docstring).
    cubic_stiffness:
        ``{spring: kappa}``: spring moment ``k (e + kappa e^3)``; ``kappa`` any finite number
        (``> 0`` hardening, ``< 0`` softening). Springs: ``k1, k2, g1, g2`` or ``phi1, ..., theta2``.
    freeplay:
        ``{spring: delta}``: dead band ``|q| <= delta`` (rad, ``delta >= 0``) without moment.
    lift:
        ``"linear"`` (the paper's ``f(alpha) = alpha``) or ``"stall"`` (``alpha_s tanh(alpha/alpha_s)``).
    stall_angle:
        ``alpha_s`` of the stall curve, rad, ``> 0`` (used with ``lift="stall"``).

    Raises
    ------
    InvalidParameterError, ParameterTypeError
        Naming the argument and its allowed values.
    """

    def __init__(
        self,
        params: WingParams | Sequence[WingParams],
        *,
        cubic_stiffness: Mapping[str, float] | None = None,
        freeplay: Mapping[str, float] | None = None,
        lift: str = "linear",
        stall_angle: float = 0.2,
    ) -> None:
        wing, n = _wing_arrays(params)
        self.params = params
        self.n_wings: int | None = n
        self.cubic_stiffness = _spring_values(
            "cubic_stiffness", cubic_stiffness, low=None, what="cubic coefficient kappa"
        )
        self.freeplay = _spring_values("freeplay", freeplay, low=0.0, what="free-play half-width, rad")
        self.lift = choice("lift", lift, LIFT_LAWS)
        self.stall_angle = real("stall_angle", stall_angle, low=0.0, low_open=True, what="alpha_s, rad")
        self._stall = self.lift == "stall"
        self._freeplay = any(d > 0 for d in self.freeplay)
        self._cubic = any(k != 0 for k in self.cubic_stiffness)
        extra = {
            **{f"kappa{i + 1}": k for i, k in enumerate(self.cubic_stiffness)},
            **{f"delta{i + 1}": d for i, d in enumerate(self.freeplay)},
            "alpha_s": self.stall_angle,
        }
        args = {**wing, **extra}
        self._K, self._KE = _gen.constants(*(args[name] for name in _gen.PARAMS))
        self._flags = (self._stall, self._freeplay, self._cubic)
        #: Whether the wings have the unsteady lift (its lag states after ``[q, q']``).
        self.unsteady = is_unsteady(params if n is None else params[0])  # (all wings or none: checked)
        #: The length of the state: 8, or 12 with the lag states.
        self.n_state = N_STATE + N_LAG if self.unsteady else N_STATE
        # K for the compiled RK4: a tuple of floats for one wing, an array (len K, N) for N
        per_wing = any(isinstance(k, np.ndarray) and k.ndim > 0 for k in self._K)
        self._Kc: Any = (
            np.ascontiguousarray(np.stack(np.broadcast_arrays(*(np.asarray(k, dtype=float) for k in self._K))))
            if per_wing
            else tuple(float(k) for k in self._K)
        )
        self._rk4c = _rk4_columns(*self._flags, per_wing, self.unsteady)

    def __repr__(self) -> str:
        parts = [f"lift={self.lift!r}"]
        if self._stall:
            parts.append(f"stall_angle={self.stall_angle:g}")
        if self._cubic:
            parts.append(f"cubic_stiffness={self._named(self.cubic_stiffness)}")
        if self._freeplay:
            parts.append(f"freeplay={self._named(self.freeplay)}")
        wings = repr(self.params) if self.n_wings is None else f"<{self.n_wings} wings>"
        return f"NonlinearModel({wings}, {', '.join(parts)})"

    @staticmethod
    def _named(values: Sequence[float]) -> dict[str, float]:
        return {SPRING_NAMES[i]: v for i, v in enumerate(values) if v != 0}

    @property
    def loop_arguments(self) -> tuple[tuple[bool, bool, bool], Any]:
        """What this model passes to the generated loop: the flags ``(stall, freeplay, cubic)`` of
        :func:`flutter_env._nonlinear_generated.make_rk4_columns` and its constants ``K`` (a tuple of
        floats, or an array ``(len(K), N)`` of each wing's); for checking the compiled loop against its
        source run as Python."""
        return self._flags, self._Kc

    @property
    def nonlinearity(self) -> dict[str, Any]:
        """The nonlinearity settings as a JSON-able dict (springs by their constant's name)."""
        return {
            "lift": self.lift,
            "stall_angle": self.stall_angle if self._stall else None,
            "cubic_stiffness": self._named(self.cubic_stiffness),
            "freeplay": self._named(self.freeplay),
        }

    # ------------------------------------------------------------------------------------------
    # validation
    # ------------------------------------------------------------------------------------------

    def _batch_state(self, x: ArrayLike) -> FloatArray:
        arr = np.asarray(x)
        nx = self.n_state
        if arr.dtype.kind not in "fiuc":
            raise ParameterTypeError(f"x must be a numeric array of shape (N, {nx}), got dtype {arr.dtype}")
        if arr.ndim != 2 or arr.shape[1] != nx:
            raise InvalidParameterError(f"x must have shape (N, {nx}), got {arr.shape}")
        if self.n_wings is not None and arr.shape[0] != self.n_wings:
            raise InvalidParameterError(f"x must have one row per wing, shape ({self.n_wings}, {nx}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidParameterError("x must be finite")
        return arr if arr.dtype.kind == "c" else arr.astype(float, copy=False)

    @staticmethod
    def _batch_vector(name: str, value: ArrayLike, n: int, *, low: float | None = None, what: str = "") -> Any:
        """A float, or an array of shape (n,), finite (and >= low)."""
        if isinstance(value, (bool, np.bool_)):
            raise ParameterTypeError(f"{name} must be a number or an array of shape ({n},), got {value!r}")
        arr = np.asarray(value)
        if arr.dtype.kind not in "fiuc":
            raise ParameterTypeError(f"{name} must be a number or an array of shape ({n},), got {value!r}")
        if arr.ndim == 0:
            if arr.dtype.kind == "c":
                return complex(arr)
            return real(name, float(arr), low=low, what=what)
        if arr.shape != (n,):
            raise InvalidParameterError(f"{name} must be a number or an array of shape ({n},), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidParameterError(f"{name} must be finite")
        if low is not None and np.any(arr.real < low):
            raise InvalidParameterError(
                f"{name} must be >= {low:g}{f' ({what})' if what else ''}, got {arr.real.min():g}"
            )
        return arr

    def _batch_torque(self, tau: ArrayLike | None, n: int) -> FloatArray:
        if tau is None:
            return np.zeros((n, N_DOF))
        arr = np.asarray(tau)
        if arr.dtype.kind not in "fiuc":
            raise ParameterTypeError(f"tau must be a numeric array of shape ({n}, {N_DOF}) or ({N_DOF},)")
        if arr.shape == (N_DOF,):
            arr = np.broadcast_to(arr, (n, N_DOF))
        if arr.shape != (n, N_DOF):
            raise InvalidParameterError(f"tau must have shape ({n}, {N_DOF}) or ({N_DOF},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidParameterError("tau must be finite")
        return arr

    def _batch_inputs(self, x: ArrayLike, tau: ArrayLike | None, w: ArrayLike, u: ArrayLike) -> tuple[Any, ...]:
        xx = self._batch_state(x)
        n = xx.shape[0]
        tt = self._batch_torque(tau, n)
        ww = self._batch_vector("w", w, n, what="gust velocity")
        uu = self._batch_vector("u", u, n, low=0.0, what="flow speed, nondimensional")
        return xx, tt, ww, uu, _reciprocal(uu)

    @staticmethod
    def _step_args(dt: float, substeps: int) -> tuple[float, int]:
        if type(dt) is float and type(substeps) is int and 0.0 < dt < math.inf and substeps >= 1:
            return dt, substeps  # the common case
        dt = real("dt", dt, low=0.0, low_open=True, what="step, nondimensional time")
        substeps = integer("substeps", substeps, low=1, what="RK4 substeps per step")
        return dt, substeps

    def _scalar_inputs(
        self, x: Sequence[float], tau: Sequence[float] | None, w: float, u: float
    ) -> tuple[tuple[float, ...], tuple[float, ...], float, float, float]:
        if self.n_wings is not None:
            raise InvalidParameterError(
                f"the scalar entry points need one wing; this model has {self.n_wings} (use the batch ones)"
            )
        xs = _floats("x", x, self.n_state)
        ts = (0.0,) * N_DOF if tau is None else _floats("tau", tau, N_DOF)
        ww = _real("w", w, what="gust velocity")
        uu = _real("u", u, low=0.0, what="flow speed, nondimensional")
        return xs, ts, ww, uu, (1.0 / uu if uu > 0 else 0.0)

    # ------------------------------------------------------------------------------------------
    # batch entry points
    # ------------------------------------------------------------------------------------------

    def rhs(self, x: ArrayLike, tau: ArrayLike | None = None, w: ArrayLike = 0.0, u: ArrayLike = 0.0) -> FloatArray:
        """State derivatives ``x' = [q', M(q)^-1 f]`` of a batch.

        Parameters
        ----------
        x:
            ``(N, 8)`` states ``[phi1, phi2, theta1, theta2, rates]``, ``(N, 12)`` with the lag states of
            ``aero="unsteady"`` after them (a complex dtype passes through, for complex-step differentiation).
        tau:
            ``(N, 4)`` or ``(4,)`` torques on the coordinates (``None``: zero), nondimensional.
        w:
            Gust velocity, a number or ``(N,)``, nondimensional, positive upwards.
        u:
            Flow speed, a number or ``(N,)``, ``>= 0``, nondimensional.

        Returns
        -------
        ndarray
            ``(N, 8)`` (``(N, 12)``).
        """
        xx, tt, ww, uu, ru = self._batch_inputs(x, tau, w, u)
        return _gen.rhs_batch(xx, tt, ww, uu, ru, self._K, *self._flags, self.unsteady)

    def step(
        self,
        x: ArrayLike,
        tau: ArrayLike | None = None,
        w: ArrayLike = 0.0,
        u: ArrayLike = 0.0,
        *,
        dt: float,
        substeps: int = 1,
    ) -> FloatArray:
        """``substeps`` classical RK4 steps of length ``dt/substeps`` of a batch, ``tau`` and ``w`` held.

        Arguments as :meth:`rhs`; ``dt > 0`` (nondimensional time), ``substeps >= 1`` (default 1: one
        RK4 step of length ``dt``, as asked; :func:`accurate_substeps` gives the count that meets
        :data:`ERROR_RATE`). The global error is ``O((dt/substeps)^4)``. Returns the ``(N, 8)`` states
        after ``dt``.
        """
        xx, tt, ww, uu, ru = self._batch_inputs(x, tau, w, u)
        dt, substeps = self._step_args(dt, substeps)
        return self._rk4(xx, tt, ww, uu, ru, dt / substeps, substeps)

    def _rk4(self, xx: Any, tt: Any, ww: Any, uu: Any, ru: Any, h: float, n: int) -> Any:
        """``n`` RK4 steps of validated batch inputs ``(N, 8)``: compiled over floats, or over numpy
        arrays for complex inputs (the complex-step derivatives)."""
        if xx.dtype.kind == "c" or tt.dtype.kind == "c" or any(np.iscomplexobj(v) for v in (ww, uu)):
            return _gen.rk4_batch(xx, tt, ww, uu, ru, self._K, *self._flags, h, n, self.unsteady)
        N = xx.shape[0]
        out = np.empty((self.n_state, N))
        self._rk4c(
            np.ascontiguousarray(xx.T, dtype=float),
            np.ascontiguousarray(tt.T, dtype=float),
            _column(ww, N),
            _column(uu, N),
            _column(ru, N),
            self._Kc,
            float(h),
            int(n),
            out,
        )
        return out.T

    def step_columns(
        self,
        X: FloatArray,
        tau: FloatArray,
        w: FloatArray,
        u: FloatArray,
        ru: FloatArray,
        h: float,
        n: int,
        out: FloatArray,
    ) -> None:
        """The unchecked compiled step for an environment's hot loop: ``n`` RK4 steps of length ``h``
        of the columns of ``X`` ``(nx, N)`` into ``out`` ``(nx, N)`` (``nx`` = :attr:`n_state`); ``tau``
        ``(4, N)``, ``w``, ``u``, ``ru = 1/u`` (0 at ``u = 0``) ``(N,)``; all C-contiguous float64, ``N`` this
        model's wings."""
        self._rk4c(X, tau, w, u, ru, self._Kc, h, n, out)

    def exponential_matrices(self, u: ArrayLike, h: float) -> ExponentialMatrices:
        """:func:`exponential_matrices` of this model's wing(s) at the speed(s) ``u`` for the substep ``h``."""
        return exponential_matrices(self.params, u, h)

    def step_exponential(
        self,
        x: ArrayLike,
        tau: ArrayLike | None = None,
        w: ArrayLike = 0.0,
        u: ArrayLike = 0.0,
        *,
        dt: float,
        substeps: int = 1,
    ) -> FloatArray:
        """``substeps`` exponential RK4 steps (Lawson's integrating factor) of length ``h = dt/substeps``.

        The linearization at rest ``x' = A x + B tau + G w`` is advanced exactly (its zero-order
        hold, as the linear environments step) and the classical RK4 integrates the remainder
        ``f(x) - A x - B tau - G w`` in the frame of that flow, so the step is exact for the linear
        equations and its error is that of the nonlinearity alone (global ``O(h^4)``). Arguments
        and result as :meth:`step`; :func:`exponential_substeps` measures the substeps that meet
        :data:`ERROR_RATE`. The environments' step.
        """
        xx, tt, ww, uu, ru = self._batch_inputs(x, tau, w, u)
        dt, substeps = self._step_args(dt, substeps)
        N = xx.shape[0]
        h = dt / substeps
        U = _column(uu, N)
        one = self.n_wings is None and bool(np.all(U == U[0]))
        mats = self.exponential_matrices(float(U[0]) if one else U, h)
        out = np.empty((self.n_state, N))
        self.step_exponential_columns(
            np.ascontiguousarray(xx.T, dtype=float),
            np.ascontiguousarray(tt.T, dtype=float),
            _column(ww, N),
            U,
            _column(ru, N),
            mats,
            h,
            substeps,
            out,
        )
        return out.T

    def step_exponential_columns(
        self,
        X: FloatArray,
        tau: FloatArray,
        w: FloatArray,
        u: FloatArray,
        ru: FloatArray,
        mats: ExponentialMatrices,
        h: float,
        n: int,
        out: FloatArray,
    ) -> None:
        """The unchecked compiled exponential step (:meth:`step_exponential`) for an environment's hot loop:
        arguments as :meth:`step_columns`, ``mats`` of :meth:`exponential_matrices` for the substep ``h``
        (each wing's, or every wing's)."""
        own = mats.E.shape[2] > 1
        f = _lawson_columns(*self._flags, not isinstance(self._Kc, tuple), own, self.unsteady)
        f(X, tau, w, u, ru, self._Kc, mats.E, mats.P, mats.A, mats.BG, h, n, out)

    def energy(self, x: ArrayLike) -> FloatArray:
        """Total energy ``T + V`` (kinetic (4) + potential (6), nondimensional: divided by ``k0``), ``(N,)``."""
        T, V = self.energy_parts(x)
        return T + V

    def energy_parts(self, x: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Kinetic energy (4) ``T = 1/2 q'^T M(q) q'`` and potential (6) ``V``, each ``(N,)``, nondimensional."""
        xx = self._batch_state(x)[:, :N_STATE]  # (the lag states carry no energy)
        T, V = _gen.energy_batch(xx, self._KE, self._freeplay)
        n = xx.shape[0]
        return np.broadcast_to(T, (n,)).copy(), np.broadcast_to(V, (n,)).copy()

    # ------------------------------------------------------------------------------------------
    # scalar entry points (one wing)
    # ------------------------------------------------------------------------------------------

    def rhs_scalar(
        self, x: Sequence[float], tau: Sequence[float] | None = None, w: float = 0.0, u: float = 0.0
    ) -> tuple[float, ...]:
        """:meth:`rhs` of one wing over Python floats: ``x`` 8 numbers (12 unsteady), ``tau`` 4; returns as many."""
        xs, ts, ww, uu, ru = self._scalar_inputs(x, tau, w, u)
        return _gen.rhs_scalar(xs, ts, ww, uu, ru, self._K, *self._flags, self.unsteady)

    def step_scalar(
        self,
        x: Sequence[float],
        tau: Sequence[float] | None = None,
        w: float = 0.0,
        u: float = 0.0,
        *,
        dt: float,
        substeps: int = 1,
    ) -> tuple[float, ...]:
        """:meth:`step` of one wing over Python floats (validated on every call; see :meth:`scalar_stepper`)."""
        xs, ts, ww, uu, ru = self._scalar_inputs(x, tau, w, u)
        dt, substeps = self._step_args(dt, substeps)
        return self._rk4_scalar(xs, ts, ww, uu, ru, self._K, *self._flags, dt / substeps, substeps)

    @property
    def _rk4_scalar(self) -> Any:
        return _gen.rk4_scalar_unsteady if self.unsteady else _gen.rk4_scalar

    def energy_scalar(self, x: Sequence[float]) -> float:
        """``T + V`` of one wing, nondimensional."""
        xs, *_ = self._scalar_inputs(x, None, 0.0, 0.0)
        T, V = _gen.energy_scalar(xs[:N_STATE], self._KE, self._freeplay)
        return T + V

    def scalar_stepper(self, u: float, dt: float, substeps: int = 1) -> ScalarStepper:
        """A single-environment step bound to flow speed ``u``, step ``dt`` and ``substeps``.

        The arguments are validated here, once; ``stepper(x, tau, w)`` then runs the generated RK4
        over floats without further checks (the fast path for an environment's ``step``).
        """
        if self.n_wings is not None:
            raise InvalidParameterError(
                f"the scalar entry points need one wing; this model has {self.n_wings} (use the batch ones)"
            )
        uu = real("u", u, low=0.0, what="flow speed, nondimensional")
        dt, substeps = self._step_args(dt, substeps)
        return ScalarStepper(uu, dt, substeps, self._Kc, self._flags, self.unsteady)

    # ------------------------------------------------------------------------------------------
    # trajectories
    # ------------------------------------------------------------------------------------------

    def simulate(
        self,
        x0: ArrayLike,
        u: ArrayLike,
        *,
        dt: float,
        n_steps: int,
        substeps: int | None = None,
        tau: ArrayLike | None = None,
        w: ArrayLike = 0.0,
        record_from: int = 0,
        angle_limit: float = 1.4,
        method: str = "auto",
    ) -> Trajectory:
        """Trajectories of a batch with torque and gust held constant, recorded after each step.

        Parameters
        ----------
        x0:
            ``(N, 8)`` initial states (``(N, 12)`` with the lag states of ``aero="unsteady"``).
        u, tau, w:
            As in :meth:`rhs` (held for the whole run).
        dt, substeps:
            Step and RK4 substeps per step, as in :meth:`step`; ``substeps=None`` (default) takes the
            fewest that keep the error within :data:`ERROR_RATE` of the amplitude per unit time
            (:func:`accurate_substeps` of the fastest mode over the speeds ``u``).
        n_steps:
            Number of steps, ``>= 1``.
        record_from:
            First step recorded (``0 <= record_from < n_steps``): steps before it are run without
            recording, e.g. a transient.
        angle_limit:
            A run whose angle exceeds this (rad, ``0 < angle_limit < pi/2``: the kinematics end at
            ``pi/2``) is stopped and marked ``failed``; its later samples are NaN.
        method:
            ``"batch"`` (the compiled RK4 of :meth:`step` over all rows at once), ``"scalar"``
            (a loop over the rows with the Python-float reference, :meth:`step_scalar`; slow) or
            ``"auto"`` (``"batch"``). Both give the same numbers to rounding.

        Returns
        -------
        Trajectory
            ``t`` of the recorded samples, ``x`` ``(N, n_recorded, nx)``, ``failed`` ``(N,)``.
        """
        xx = self._batch_state(x0).astype(float)
        n = xx.shape[0]
        tt = self._batch_torque(tau, n).astype(float)
        ww = np.broadcast_to(np.asarray(self._batch_vector("w", w, n, what="gust velocity"), dtype=float), (n,))
        uu = np.broadcast_to(np.asarray(self._batch_vector("u", u, n, low=0.0, what="flow speed"), dtype=float), (n,))
        if substeps is None:
            dt = real("dt", dt, low=0.0, low_open=True, what="step, nondimensional time")
            rate = fastest_rate(self.params, np.unique(uu), cubic_stiffness=self._named(self.cubic_stiffness))
            substeps = accurate_substeps(dt, rate)
        dt, substeps = self._step_args(dt, substeps)
        n_steps = integer("n_steps", n_steps, low=1)
        record_from = integer("record_from", record_from, low=0, high=n_steps - 1, what="< n_steps")
        angle_limit = real(
            "angle_limit", angle_limit, low=0.0, high=math.pi / 2, low_open=True, high_open=True, what="rad"
        )
        method = choice("method", method, ("auto", "scalar", "batch"))
        if method == "auto":
            method = "batch"
        if method == "scalar" and self.n_wings is not None:
            raise InvalidParameterError("method='scalar' needs one wing; this model has several (use 'batch')")
        h = dt / substeps
        n_rec = n_steps - record_from
        out = np.full((n, n_rec, self.n_state), np.nan)
        failed = np.zeros(n, dtype=bool)
        if method == "scalar":
            for i in range(n):
                failed[i] = self._simulate_row(
                    xx[i], tt[i], float(ww[i]), float(uu[i]), h, substeps, n_steps, record_from, angle_limit, out[i]
                )
        else:
            X, T = np.ascontiguousarray(xx.T), np.ascontiguousarray(tt.T)
            W, U, RU = _column(ww, n), _column(uu, n), _column(_reciprocal(np.asarray(uu)), n)
            nxt = np.empty_like(X)
            alive = np.ones(n, dtype=bool)
            with np.errstate(all="ignore"):  # a failing run may overflow before it is stopped
                for k in range(n_steps):
                    self._rk4c(X, T, W, U, RU, self._Kc, h, substeps, nxt)
                    X, nxt = nxt, X
                    ok = np.all(np.abs(X[:N_DOF]) <= angle_limit, axis=0) & np.all(np.isfinite(X), axis=0)
                    bad = alive & ~ok
                    if bad.any():
                        alive &= ~bad
                        X[:, bad] = 0.0  # parked at rest, reported as NaN
                    if k >= record_from:
                        out[alive, k - record_from] = X[:, alive].T
            failed = ~alive
        t = dt * np.arange(record_from + 1, n_steps + 1)
        return Trajectory(t=t, x=out, failed=failed)

    def _simulate_row(
        self,
        x0: FloatArray,
        tau: FloatArray,
        w: float,
        u: float,
        h: float,
        substeps: int,
        n_steps: int,
        record_from: int,
        limit: float,
        out: FloatArray,
    ) -> bool:
        """One row of :meth:`simulate` over floats; writes ``out`` and returns whether it failed."""
        rk4 = self._rk4_scalar
        K, (stall, freeplay, cubic) = self._K, self._flags
        ru = 1.0 / u if u > 0 else 0.0
        x = tuple(float(v) for v in x0)
        ts = tuple(float(v) for v in tau)
        try:
            for k in range(n_steps):
                x = rk4(x, ts, w, u, ru, K, stall, freeplay, cubic, h, substeps)
                if not (max(abs(x[0]), abs(x[1]), abs(x[2]), abs(x[3])) <= limit):
                    return True
                if k >= record_from:
                    out[k - record_from] = x
        except (ValueError, OverflowError, ZeroDivisionError):  # beyond pi/2 the kinematics end
            return True
        return False

    # ------------------------------------------------------------------------------------------
    # linearization
    # ------------------------------------------------------------------------------------------

    def linearize(
        self, u: float, x: ArrayLike | None = None, tau: ArrayLike | None = None, w: float = 0.0
    ) -> StateSpace:
        """The Jacobians ``A = dx'/dx``, ``B = dx'/dtau``, ``G = dx'/dw`` at a point (default: rest).

        Complex-step differentiation of the batch entry point, exact to rounding (``1e-16``
        relative); at a free-play kink (``|q| = delta``) the one-sided derivative is returned.
        One wing only. At rest this is :func:`flutter_env.model.state_space` ``(params, u)`` (of 12
        states for ``aero="unsteady"``).
        """
        if self.n_wings is not None:
            raise InvalidParameterError(f"linearize needs one wing; this model has {self.n_wings}")
        uu = real("u", u, low=0.0, what="flow speed, nondimensional")
        nx = self.n_state
        x0 = np.zeros(nx) if x is None else self._batch_state(np.reshape(x, (1, -1)))[0]
        t0 = np.zeros(N_DOF) if tau is None else self._batch_torque(np.reshape(tau, (1, -1)), 1)[0]
        w0 = real("w", w, what="gust velocity")
        n = nx + N_DOF + 1
        h = 1e-30
        X = np.tile(x0.astype(complex), (n, 1))
        T = np.tile(t0.astype(complex), (n, 1))
        W = np.full(n, w0, dtype=complex)
        X[np.arange(nx), np.arange(nx)] += 1j * h
        T[nx + np.arange(N_DOF), np.arange(N_DOF)] += 1j * h
        W[-1] += 1j * h
        ru = 1.0 / uu if uu > 0 else 0.0
        J = _gen.rhs_batch(X, T, W, uu, ru, self._K, *self._flags, self.unsteady).imag / h  # row k: dx'/d(input k)
        return StateSpace(
            A=J[:nx].T.copy(),
            B=J[nx : nx + N_DOF].T.copy(),
            G=J[-1:].T.copy(),
            flow_speed=uu,
            actuated=DOF_NAMES,
        )


# The compiled RK4: the generated loop over wings (one per column), compiled by numba once per
# combination of the flags (and cached on disk, so a later process loads it), with the polynomial
# sin and cos so that the loop vectorizes. Only plain functions are bound into the loop (numba
# caches a closure by its bound values, and pickles plain functions by name).
for _f in (_gen.poly_sincos, _gen.poly_sin, _gen.poly_cos):
    numba.extending.register_jitable(_f)
_COMPILED: dict[tuple[Any, ...], Any] = {}


def _rk4_columns(stall: bool, freeplay: bool, cubic: bool, per_wing: bool, unsteady: bool = False) -> Any:
    """The compiled ``rk4_columns`` of :func:`flutter_env._nonlinear_generated.make_rk4_columns` (``unsteady``:
    of ``make_rk4_columns_unsteady``, 12 states)."""
    key = (stall, freeplay, cubic, per_wing) + (("unsteady",) if unsteady else ())
    f = _COMPILED.get(key)
    if f is None:
        make = _gen.make_rk4_columns_unsteady if unsteady else _gen.make_rk4_columns
        loop = make(*key[:4], _gen.poly_sin, _gen.poly_cos, math.sqrt, math.tanh, max, min)
        f = _COMPILED[key] = numba.njit(cache=True, nogil=True, error_model="numpy")(loop)
    return f


def _lawson_columns(stall: bool, freeplay: bool, cubic: bool, per_wing: bool, own: bool, unsteady: bool = False) -> Any:
    """The compiled ``lawson_columns`` of :func:`flutter_env._nonlinear_generated.make_lawson_columns` (``unsteady``:
    of ``make_lawson_columns_unsteady``, 12 states)."""
    key = ("lawson", stall, freeplay, cubic, per_wing, own) + (("unsteady",) if unsteady else ())
    f = _COMPILED.get(key)
    if f is None:
        make = _gen.make_lawson_columns_unsteady if unsteady else _gen.make_lawson_columns
        loop = make(*key[1:6], _gen.poly_sin, _gen.poly_cos, math.sqrt, math.tanh, max, min)
        f = _COMPILED[key] = numba.njit(cache=True, nogil=True, error_model="numpy")(loop)
    return f


def _column(v: Any, n: int) -> FloatArray:
    """A float or an (n,) array as a contiguous float64 array of shape (n,)."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), (n,)))


def _reciprocal(u: Any) -> Any:
    """``1/u`` where ``u > 0``, else 0 (the stall lift's ``alpha`` divides by ``u``; its ``u^2`` factor wins)."""
    if isinstance(u, np.ndarray):
        out = np.zeros_like(u, dtype=float)
        np.divide(1.0, u, out=out, where=u > 0)
        return out
    return 1.0 / u if u > 0 else 0.0


_FLOAT_ONLY = {float}


def _real(name: str, value: Any, low: float | None = None, what: str = "") -> float:
    """:func:`flutter_env.validate.real` with a fast path for a plain finite float in range."""
    if type(value) is float and value - value == 0.0 and (low is None or value >= low):
        return value
    return real(name, value, low=low, what=what)


def _floats(name: str, value: Any, n: int) -> tuple[float, ...]:
    """``n`` finite floats from a sequence or a 1-D array (fast for a tuple of floats)."""
    if isinstance(value, np.ndarray):
        if value.shape != (n,) or value.dtype.kind not in "fiu":
            raise InvalidParameterError(
                f"{name} must have {n} real entries, got shape {value.shape}, dtype {value.dtype}"
            )
        value = value.tolist()
    elif isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ParameterTypeError(f"{name} must be a sequence of {n} numbers, got {value!r}")
    if len(value) != n:
        raise InvalidParameterError(f"{name} must have {n} entries, got {len(value)}")
    if set(map(type, value)) == _FLOAT_ONLY:  # the common case, checked at C speed
        out = tuple(value)
    else:
        for v in value:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (float, int, np.floating, np.integer)):
                raise ParameterTypeError(f"{name} entries must be real numbers, got {v!r}")
        out = tuple(float(v) for v in value)
    total = sum(out)
    if total - total != 0.0 and not all(math.isfinite(v) for v in out):  # inf or nan somewhere
        raise InvalidParameterError(f"{name} must be finite, got {value!r}")
    return out
