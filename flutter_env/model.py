r"""Linear equations of motion of the two-plate wing (Langthjem & Sugiyama 2011).

Second-order form, eq. (16), with the actuator torques and the gust added on
the right-hand side::

    M q'' + C(u) q' + K(u) q = B_tau tau + b_w(u) w,      q = [phi1, phi2, theta1, theta2]

where a dash is d/dtau (nondimensional time, eq. 15), ``u`` the nondimensional
flow speed, ``tau`` nondimensional torques (torque / k0) on the generalized
coordinates and ``w`` a nondimensional vertical gust velocity (W / (l1 omega0),
positive upwards). With ``s = a + b``, ``D = a - b``, ``q2 = a^2 - a b + b^2``::

        | 2(1/3 + l)   l^2         -D/2       -l D      |
    M = | l^2          2 l^3 / 3   0          -l^2 D/2  |
        | -D/2         0           2 q2/3     0         |
        | -l D         -l^2 D/2    0          2 l q2/3  |

    C(u) = diag(c1, c2, d1, d2) + chi u s *
        | -(gamma1^2 + l)   -l gamma2       0  0 |
        | -l gamma2         -l gamma2^2     0  0 |
        | gamma1 xi         0               0  0 |
        | l xi              l xi gamma2     0  0 |

    K(u) = diag(k1, k2, g1, g2) + chi u^2 s *
        | 0  0  gamma1   l         |
        | 0  0  0        l gamma2  |
        | 0  0  -xi      0         |
        | 0  0  0        -l xi     |

    b_w(u) = chi u s [-(gamma1 + l), -l gamma2, xi, l xi]^T

Lift laws. The paper's lift (2)-(3) is proportional to ``-(theta - z'/U)``, ``z'`` the
vertical velocity of the lift point: a plate moving up sees its angle of attack
*increased*, so the aerodynamic damping of bending is negative (``aero="paper"``, the
default). Quasi-steady theory gives ``alpha_eff = -(theta + z'/U)`` (a plate moving up
sees the flow from above): ``aero="quasi-steady"`` (a field of
:class:`~flutter_env.params.WingParams`) negates every plunge-rate entry of ``C(u)`` (the
first two columns of the aerodynamic part) and the gust vector ``b_w``, which enters the
lift like ``-z'``. The flutter of both presets is then the coupled bending-torsion mode.

These are the matrices of Lagrange's equations (8) with the paper's energies
(4), (6), (7), lift forces (1)-(3) and positions (9)-(10), linearized and made
nondimensional by eq. (15); ``tests/test_symbolic.py`` re-derives them with
sympy. They differ from eq. (16) as printed in one entry (``C[3, 1]``, see
``docs/paper_errata.md``).

Unsteady lift (``aero="unsteady"``; the settings are :class:`~flutter_env.params.UnsteadyLift`,
``docs/guide/unsteady-lift.md`` gives the derivation). The lift of plate ``i`` is the
physically signed quasi-steady lift passed through Wagner's indicial function in R. T. Jones'
form, ``phi(s) = 1 - A1 exp(-b1 s) - A2 exp(-b2 s)`` (Jones: 0.165, 0.0455, 0.335, 0.3), ``s`` the
reduced time in semi-chords travelled. Dimensionally ``s = U t / ((a + b)/2) = 2 U t / (a + b)``;
with ``U = u l1 omega0``, ``t = tau / omega0`` and the chord ``(a + b) l1``, the scales cancel::

    s = 2 u tau / (a + b),        ds/dtau = 2 u / (a + b)        (a, b nondimensional)

The quasi-steady lift is ``F_qs,i = -chi (a + b) lambda_i u v_i`` (``lambda = (1, l)``) with the
downwash ``v_i = u theta_i + h_i' - w``: ``h_1' = gamma1 phi1' + x_w theta1'``,
``h_2' = phi1' + gamma2 phi2' + x_w theta2'`` (the normal velocity at the downwash point
``x = x_w``, ``UnsteadyLift.downwash_x``, default 0 as in the quasi-steady law), i.e.
``u^2 (theta + (z' - w)/u)`` times ``-chi (a + b) lambda_i``. Duhamel's integral with ``phi``
is the output of two first-order lags per plate (the states ``zeta_ij``, :data:`LAG_NAMES`)::

    zeta_ij' = (2 u b_j / (a + b)) (v_i - zeta_ij),               j = 1, 2
    F_i = -chi (a + b) lambda_i u [(1 - A1 - A2) v_i + A1 zeta_i1 + A2 zeta_i2]

(a step of ``v`` gives ``F = F_qs phi(s)``; harmonic ``v`` gives ``F / F_qs = 1 - sum_j A_j i k /
(i k + b_j)``, Jones' approximation of Theodorsen's ``C(k)``, ``k = omega (a + b) / (2 u)``). The
lag states are lagged downwash velocities, so that every entry stays a polynomial of degree <= 2
in ``u``. The lift enters eq. (16) as the generalized forces ``Q = E F``,
``E = [[gamma1, 1], [0, gamma2], [-xi, 0], [0, -xi]]`` (eqs. 9-10), and the augmented first-order
system, beside eq. (21), with ``x = [q, q', zeta]`` (12 states), is::

    q''   = M^-1 (-K_u(u) q - C_u(u) q' - u Z zeta + B_tau tau + b_u(u) w)
    zeta' = u R (u Theta q + H q' - w 1 - zeta)

with ``C_u = C0 + u (1 - A1 - A2) chi (a + b) E Lambda H``, ``K_u = K0 + u^2 (1 - A1 - A2) chi
(a + b) E Lambda Theta`` (``Lambda = diag(1, l)``, ``Theta`` picks ``theta1, theta2``, ``H`` the
rows of ``h'``), ``b_u = u (1 - A1 - A2) chi (a + b) E Lambda 1``, ``Z = chi (a + b) E Lambda P``
(``P`` the weights ``A_j``), ``R = diag(2 b_j / (a + b))``. :func:`damping_matrix`,
:func:`stiffness_matrix` and :func:`gust_vector` return ``C_u``, ``K_u``, ``b_u`` for this law. At
``u = 0`` the wake is frozen (the lag rows vanish: four zero eigenvalues, decoupled); for
``u > 0`` the lag eigenvalues are real and negative, near ``-2 b_j u / (a + b)``. In a steady
state ``zeta = v``, so the static problem (divergence, eq. 19) is the quasi-steady one. As
``b_j -> infinity`` the model tends to ``aero="quasi-steady"``. The apparent-mass
(non-circulatory) forces are off by default; ``UnsteadyLift(apparent_mass=True)`` adds
:func:`apparent_mass_matrices` to ``M`` and ``C_u``.

First-order form, eq. (21), with state ``x = [q, q']``::

    x' = A(u) x + B tau + G(u) w,
    A(u) = [[0, I], [-M^-1 K(u), -M^-1 C(u)]],  B = [0; M^-1 B_tau],  G = [0; M^-1 b_w]

``A(u) = A0 + u A1 + u^2 A2`` is a quadratic polynomial in ``u``; the analysis
code evaluates it for many speeds at once from those three matrices.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType, SimpleNamespace
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError
from flutter_env.validate import real

__all__ = [
    "DOF_NAMES",
    "LAG_NAMES",
    "N_DOF",
    "N_LAG",
    "N_STATE",
    "STATE_NAMES",
    "UNSTEADY_DEFAULTS",
    "DiscreteStateSpace",
    "LiftLag",
    "StateMatrixPolynomial",
    "StateSpace",
    "actuator_matrix",
    "apparent_mass_matrices",
    "check_actuated",
    "check_flow_speed",
    "damping_matrix",
    "discretize",
    "downwash_matrix",
    "expm_stack",
    "gust_input",
    "gust_vector",
    "input_matrix",
    "is_unsteady",
    "lift_lag",
    "mass_matrix",
    "n_state",
    "plunge_sign",
    "state_matrix",
    "state_matrix_polynomial",
    "state_names",
    "state_space",
    "stiffness_matrix",
    "structural_stiffness",
]

#: Generalized coordinates in the order of eq. (16).
DOF_NAMES: tuple[str, ...] = ("phi1", "phi2", "theta1", "theta2")
#: State vector of eq. (21): the coordinates, then their rates d/dtau.
STATE_NAMES: tuple[str, ...] = DOF_NAMES + tuple(f"{n}_dot" for n in DOF_NAMES)
N_DOF = 4
N_STATE = 8
#: The lag states of ``aero="unsteady"`` after :data:`STATE_NAMES`: ``zeta{i}_{j}``, plate ``i``, lag term ``j``.
LAG_NAMES: tuple[str, ...] = ("zeta1_1", "zeta1_2", "zeta2_1", "zeta2_2")
N_LAG = 4


def check_flow_speed(u: ArrayLike, name: str = "u") -> FloatArray:
    """Return ``u`` as a float array, raising ``ValueError`` unless every value is finite and >= 0."""
    arr = np.asarray(u, dtype=float)
    bad = ~np.isfinite(arr) | (arr < 0)
    if np.any(bad):
        first = arr[bad].flat[0]
        raise InvalidParameterError(f"flow speed {name} must be finite and >= 0 (nondimensional), got {first}")
    return arr


def check_actuated(actuated: str | Iterable[str]) -> tuple[str, ...]:
    """Validate a selection of actuated coordinates; returns it in the order of :data:`DOF_NAMES`."""
    names = (actuated,) if isinstance(actuated, str) else tuple(actuated)
    unknown = [n for n in names if n not in DOF_NAMES]
    if unknown:
        raise InvalidParameterError(f"actuated must be a subset of {DOF_NAMES}, got unknown name(s) {unknown}")
    if len(set(names)) != len(names):
        raise InvalidParameterError(f"actuated must not repeat a name, got {names}")
    return tuple(n for n in DOF_NAMES if n in names)


def _field(params: Any, name: str) -> Any:
    return params[name] if isinstance(params, Mapping) else getattr(params, name)


def _aero(params: Any) -> str:
    return params.get("aero", "paper") if isinstance(params, Mapping) else getattr(params, "aero", "paper")


#: The defaults of :class:`~flutter_env.params.UnsteadyLift`: R. T. Jones' constants of Wagner's function,
#: the downwash at the torsion axis, no apparent mass, the thin-airfoil lift slope.
UNSTEADY_DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {
        "A1": 0.165,
        "b1": 0.0455,
        "A2": 0.335,
        "b2": 0.3,
        "downwash_x": 0.0,
        "apparent_mass": False,
        "lift_slope": 2.0 * math.pi,
    }
)


def _unsteady_settings(params: Any) -> Any:
    """The :class:`~flutter_env.params.UnsteadyLift` of ``params``; for a mapping of fields (no validation
    here, as for the other fields) its ``"unsteady"`` entry, a mapping or an ``UnsteadyLift``, or the defaults."""
    value = params.get("unsteady") if isinstance(params, Mapping) else getattr(params, "unsteady", None)
    if value is None:
        return SimpleNamespace(**UNSTEADY_DEFAULTS)
    return SimpleNamespace(**{**UNSTEADY_DEFAULTS, **value}) if isinstance(value, Mapping) else value


def is_unsteady(params: Any) -> bool:
    """Whether ``params`` use the unsteady lift law (``aero="unsteady"``: 12 states, see the module docstring)."""
    return _aero(params) == "unsteady"


def n_state(params: Any) -> int:
    """Number of first-order states: 8, or 12 with the lag states of ``aero="unsteady"``."""
    return N_STATE + N_LAG if is_unsteady(params) else N_STATE


def state_names(params: Any) -> tuple[str, ...]:
    """Names of the first-order states of ``params``: :data:`STATE_NAMES`, then :data:`LAG_NAMES` if unsteady."""
    return STATE_NAMES + LAG_NAMES if is_unsteady(params) else STATE_NAMES


def plunge_sign(params: Any) -> float:
    """``+1`` for the paper's lift law, ``-1`` for the quasi-steady one (``params.aero``).

    The unsteady law has no such single sign (its lift has lag states): an error, so that code
    written for the two quasi-steady laws alone refuses it (the unlinearized dynamics lag the
    quasi-steady law's lift, :mod:`flutter_env.nonlinear`).
    """
    aero = _aero(params)
    if aero == "paper":
        return 1.0
    if aero == "quasi-steady":
        return -1.0
    if aero == "unsteady":
        raise InvalidParameterError(
            "aero='unsteady' has no single plunge-rate sign: its lift has lag states (it lags the "
            "'quasi-steady' law's lift, sign -1)"
        )
    raise InvalidParameterError(f"aero must be one of ['paper', 'quasi-steady', 'unsteady'], got {aero!r}")


@dataclass(frozen=True)
class _SecondOrderCoefficients:
    """``C(u) = C0 + u C1``, ``K(u) = K0 + u^2 K2``, ``b_w(u) = u b1``; leading batch axes allowed."""

    M: FloatArray
    C0: FloatArray
    C1: FloatArray
    K0: FloatArray
    K2: FloatArray
    b1: FloatArray


def _coefficients(params: Any) -> _SecondOrderCoefficients:
    """Coefficient matrices of eq. (16) (corrected, see module docstring).

    ``params`` is a :class:`~flutter_env.params.WingParams` or a mapping whose
    values may be arrays of one common shape (then the matrices get that shape
    as leading axes, ``aero`` one string for all); no validation happens here.
    """
    g = {
        n: np.asarray(_field(params, n), dtype=float)
        for n in ("l", "a", "b", "gamma1", "gamma2", "xi", "chi", "c1", "c2", "d1", "d2", "k1", "k2", "g1", "g2")
    }
    shape = np.broadcast_shapes(*(v.shape for v in g.values()))
    l, a, b = g["l"], g["a"], g["b"]
    gam1, gam2, xi = g["gamma1"], g["gamma2"], g["xi"]
    s = a + b
    cs = g["chi"] * s  # every aerodynamic term carries chi (a + b)
    zero = np.zeros(shape)

    def mat(rows: Sequence[Sequence[Any]]) -> FloatArray:
        return _matrix(shape, rows)

    M = _mass(l, a, b, shape)
    C0 = mat(
        [
            [g["c1"], zero, zero, zero],
            [zero, g["c2"], zero, zero],
            [zero, zero, g["d1"], zero],
            [zero, zero, zero, g["d2"]],
        ]
    )
    K0 = mat(
        [
            [g["k1"], zero, zero, zero],
            [zero, g["k2"], zero, zero],
            [zero, zero, g["g1"], zero],
            [zero, zero, zero, g["g2"]],
        ]
    )
    if is_unsteady(params):  # the direct part (1 - A1 - A2) of the lagged quasi-steady lift
        lag = _unsteady_settings(params)
        op = _lift_operators(g, lag, shape)
        psi0 = op.psi0
        C1 = cs[..., None, None] * psi0 * (op.EL @ op.H)
        K2 = cs[..., None, None] * psi0 * (op.EL @ op.Theta)
        b1 = cs[..., None] * psi0 * op.EL.sum(axis=-1)
        if lag.apparent_mass:
            Ma, Ca = _apparent(g, lag.lift_slope, shape)
            M, C1 = M + Ma, C1 + Ca
        return _SecondOrderCoefficients(M, C0, C1, K0, K2, b1)
    cv = plunge_sign(params) * cs  # the plunge-rate terms: sign of the lift law
    # Aerodynamic damping from the phi' terms of the lift (2)-(3), eqs. (11)-(14).
    C1 = mat(
        [
            [-cv * (gam1**2 + l), -cv * l * gam2, zero, zero],
            [-cv * l * gam2, -cv * l * gam2**2, zero, zero],
            [cv * gam1 * xi, zero, zero, zero],
            [cv * l * xi, cv * l * xi * gam2, zero, zero],  # printed (16) has an extra l here
        ]
    )
    # Aerodynamic stiffness from the theta terms of the lift (2)-(3).
    K2 = mat(
        [
            [zero, zero, cs * gam1, cs * l],
            [zero, zero, zero, cs * l * gam2],
            [zero, zero, -cs * xi, zero],
            [zero, zero, zero, -cs * l * xi],
        ]
    )
    # Gust: phi1' gamma1 -> phi1' gamma1 - w in (2), likewise in (3), moved to the right.
    b1 = np.stack(np.broadcast_arrays(-cv * (gam1 + l), -cv * l * gam2, cv * xi, cv * l * xi), axis=-1)
    return _SecondOrderCoefficients(M, C0, C1, K0, K2, b1)


@dataclass(frozen=True)
class _LiftOperators:
    """The lift's geometry for the unsteady law, batch axes first (see the module docstring).

    ``EL`` (4, 2): generalized force per unit lift force of each plate, times its span factor
    ``(1, l)``; ``Theta`` (2, 4) picks ``theta1, theta2``; ``H`` (2, 4) gives the normal velocity
    of each plate's downwash point from ``q'``; ``P`` (2, 4) the lag states' weights ``A_j``;
    ``rates`` (4,) the lag rates ``2 b_j / (a + b)`` per unit ``u``; ``psi0 = 1 - A1 - A2``.
    """

    EL: FloatArray
    Theta: FloatArray
    H: FloatArray
    P: FloatArray
    rates: FloatArray
    psi0: float


def _lift_operators(g: Mapping[str, Any], lag: Any, shape: tuple[int, ...]) -> _LiftOperators:
    l, gam1, gam2, xi = g["l"], g["gamma1"], g["gamma2"], g["xi"]
    zero, one = np.zeros(shape), np.ones(shape)
    xw = lag.downwash_x * one
    EL = _matrix(shape, [[gam1, l], [zero, l * gam2], [-xi, zero], [zero, -l * xi]])
    Theta = np.zeros((2, N_DOF))
    Theta[0, 2] = Theta[1, 3] = 1.0
    H = _matrix(shape, [[gam1, zero, xw, zero], [one, gam2, zero, xw]])
    P = np.array([[lag.A1, lag.A2, 0.0, 0.0], [0.0, 0.0, lag.A1, lag.A2]])
    rates = (2.0 / (g["a"] + g["b"]))[..., None] * np.array([lag.b1, lag.b2, lag.b1, lag.b2])
    return _LiftOperators(EL, Theta, H, P, rates, 1.0 - lag.A1 - lag.A2)


def _apparent(g: Mapping[str, Any], lift_slope: float, shape: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
    """``(M_a, C_a)``: apparent mass and (per unit ``u``) apparent damping, see :func:`apparent_mass_matrices`."""
    l, a, b = g["l"], g["a"], g["b"]
    half, xm = (a + b) / 2.0, (b - a) / 2.0  # semi-chord; mid-chord behind the torsion axis
    zero, one = np.zeros(shape), np.ones(shape)
    m_s = _matrix(shape, [[one, xm], [xm, half**2 / 8.0 + xm**2]])
    d_s = _matrix(shape, [[zero, one], [zero, half / 2.0 + xm]])  # b_c/2 + x_m: the 3/4-chord arm
    mu = (2.0 * np.pi * np.asarray(g["chi"], dtype=float) / lift_slope * half**2)[..., None, None]
    Ma = np.zeros((*shape, N_DOF, N_DOF))
    Ca = np.zeros((*shape, N_DOF, N_DOF))
    for lam, T in (
        (one, _matrix(shape, [[g["gamma1"], zero, zero, zero], [zero, zero, one, zero]])),
        (l, _matrix(shape, [[one, g["gamma2"], zero, zero], [zero, zero, zero, one]])),
    ):
        Tt = np.swapaxes(T, -1, -2)
        Ma += mu * lam[..., None, None] * (Tt @ m_s @ T)
        Ca += mu * lam[..., None, None] * (Tt @ d_s @ T)
    return Ma, Ca


def apparent_mass_matrices(params: Any) -> tuple[FloatArray, FloatArray]:
    """The apparent-mass (non-circulatory) terms of ``UnsteadyLift(apparent_mass=True)``: ``(M_a, C_a)``.

    They enter eq. (16) as ``(M + M_a) q'' + (C(u) + u C_a) q' + ...``. Per plate ``i`` (span factor
    ``lambda_i``, semi-chord ``b_c = (a + b)/2``, mid-chord ``x_m = (b - a)/2`` behind the axis), the
    section coordinates ``eta_i = (z_i, theta_i) = T_i q`` (``z_1 = gamma1 phi1``,
    ``z_2 = phi1 + gamma2 phi2`` at the lift's spanwise station) feel thin-airfoil theory's
    non-circulatory lift and nose-down moment (Theodorsen's, in these signs)::

        (L, M) = -mu lambda_i [m_s eta_i'' + u d_s eta_i'],   mu = 2 pi chi b_c^2 / C
        m_s = [[1, x_m], [x_m, b_c^2/8 + x_m^2]],              d_s = [[0, 1], [0, b_c/2 + x_m]]

    ``m_s`` is the kinetic energy of the potential flow about a flat plate (the air of the
    circumscribed cylinder moving with the mid-chord, and its moment of inertia ``b_c^2/8``
    about it), so ``M_a = mu sum_i lambda_i T_i^T m_s T_i`` is symmetric and positive
    semidefinite, as Lagrange's equations (8) with that energy give it. ``d_s`` is the lift
    ``mu u theta'`` of a pitching plate at the three-quarter chord, which no energy gives;
    ``C_a = mu sum_i lambda_i T_i^T d_s T_i``. ``mu`` is ``pi rho b_c^2`` in the units of eq. (15),
    ``chi = C rho (l1 omega0)^2 l1^3 / (2 k0)``; ``C = UnsteadyLift.lift_slope`` (2 pi). These
    forces do not pass through Wagner's function: they follow the motion at once.
    """
    g = {n: np.asarray(_field(params, n), dtype=float) for n in ("l", "a", "b", "gamma1", "gamma2", "chi")}
    shape = np.broadcast_shapes(*(v.shape for v in g.values()))
    return _apparent(g, _unsteady_settings(params).lift_slope, shape)


def mass_matrix(params: Any) -> FloatArray:
    """Mass matrix ``M`` of eq. (16), shape (4, 4) (batch axes first for arrays of parameters), symmetric
    positive definite for a valid wing."""
    g = {n: np.asarray(_field(params, n), dtype=float) for n in ("l", "a", "b")}
    return _mass(g["l"], g["a"], g["b"], np.broadcast_shapes(*(v.shape for v in g.values())))


def _matrix(shape: tuple[int, ...], rows: Sequence[Sequence[Any]]) -> FloatArray:
    """A (*shape, r, c) array from rows of scalars or arrays of ``shape``."""
    out = np.empty((*shape, len(rows), len(rows[0])))
    for i, row in enumerate(rows):
        for j, value in enumerate(row):
            out[..., i, j] = value
    return out


def _mass(l: Any, a: Any, b: Any, shape: tuple[int, ...]) -> FloatArray:
    """Mass matrix: d/dtau dT/dq' of eq. (5), divided by m (a + b) l1^3 omega0^2 = k0."""
    d, q2 = a - b, a * a - a * b + b * b
    zero = np.zeros(shape)
    return _matrix(
        shape,
        [
            [2.0 * (1.0 / 3.0 + l), l**2, -d / 2, -l * d],
            [l**2, 2.0 * l**3 / 3.0, zero, -(l**2) * d / 2],
            [-d / 2, zero, 2.0 * q2 / 3.0, zero],
            [-l * d, -(l**2) * d / 2, zero, 2.0 * l * q2 / 3.0],
        ],
    )


def damping_matrix(params: Any, u: ArrayLike) -> FloatArray:
    """Damping matrix ``C(u)`` of eq. (16); shape ``np.shape(u) + (4, 4)``."""
    c = _coefficients(params)
    uu = check_flow_speed(u)[..., None, None]
    return c.C0 + uu * c.C1


def stiffness_matrix(params: Any, u: ArrayLike) -> FloatArray:
    """Stiffness matrix ``K(u^2)`` of eq. (16); shape ``np.shape(u) + (4, 4)``."""
    c = _coefficients(params)
    uu = check_flow_speed(u)[..., None, None]
    return c.K0 + uu**2 * c.K2


def structural_stiffness(params: Any) -> FloatArray:
    """The springs alone, ``diag(k1, k2, g1, g2)`` (``K`` at ``u = 0``)."""
    return _coefficients(params).K0


def gust_vector(params: Any, u: ArrayLike) -> FloatArray:
    """Generalized force per unit gust velocity, ``b_w(u)``; shape ``np.shape(u) + (4,)``."""
    c = _coefficients(params)
    return check_flow_speed(u)[..., None] * c.b1


def actuator_matrix(actuated: str | Iterable[str] = DOF_NAMES) -> FloatArray:
    """``B_tau`` (4, n): actuator ``j`` applies a torque on coordinate ``actuated[j]``.

    The torques are nondimensional like the stiffnesses (torque / k0) and act
    as generalized forces ``Q_j`` in Lagrange's equations (8).
    """
    names = check_actuated(actuated)
    out = np.zeros((N_DOF, len(names)))
    for j, name in enumerate(names):
        out[DOF_NAMES.index(name), j] = 1.0
    return out


@dataclass(frozen=True)
class StateMatrixPolynomial:
    """``A(u) = A0 + u A1 + u^2 A2`` and ``G(u) = u G1`` of eq. (21); leading batch axes allowed."""

    A0: FloatArray
    A1: FloatArray
    A2: FloatArray
    G1: FloatArray

    def __call__(self, u: ArrayLike) -> FloatArray:
        """State matrices at speeds ``u`` (validated); shape ``batch + np.shape(u) + (8, 8)``.

        With batch axes, ``u`` must broadcast against them (e.g. shape ``batch`` or ``batch + (n,)``
        after the caller inserted axes); see :func:`flutter_env.analysis.stability_map`.
        """
        uu = check_flow_speed(u)[..., None, None]
        return self.A0 + uu * self.A1 + uu**2 * self.A2


def _first_order(Minv: FloatArray, C: FloatArray, K: FloatArray) -> FloatArray:
    """``[[0, I], [-M^-1 K, -M^-1 C]]`` with batch axes (C or K zero give a zero block), from ``M^-1``."""
    batch = np.broadcast_shapes(Minv.shape[:-2], C.shape[:-2], K.shape[:-2])
    A = np.zeros((*batch, N_STATE, N_STATE))
    A[..., N_DOF:, :N_DOF] = -Minv @ K
    A[..., N_DOF:, N_DOF:] = -Minv @ C
    return A


def state_matrix_polynomial(params: Any) -> StateMatrixPolynomial:
    """The three matrices of ``A(u) = A0 + u A1 + u^2 A2`` (and ``G1``) of eq. (21).

    (8, 8) each, or (12, 12) for ``aero="unsteady"`` (the augmented system of the module docstring,
    which is a quadratic polynomial in ``u`` too).
    """
    c = _coefficients(params)
    Minv = _per_distinct(np.linalg.inv, c.M)
    if is_unsteady(params):
        return _unsteady_polynomial(params, c, Minv)
    A0 = _first_order(Minv, c.C0, c.K0)
    A0[..., :N_DOF, N_DOF:] = np.eye(N_DOF)
    A1 = _first_order(Minv, c.C1, np.zeros_like(c.K0))
    A2 = _first_order(Minv, np.zeros_like(c.C0), c.K2)
    G1 = np.zeros((*c.b1.shape[:-1], N_STATE))
    G1[..., N_DOF:] = np.linalg.solve(c.M, c.b1[..., None])[..., 0]
    return StateMatrixPolynomial(A0, A1, A2, G1)


def _unsteady_polynomial(params: Any, c: _SecondOrderCoefficients, Minv: FloatArray) -> StateMatrixPolynomial:
    """The augmented (12, 12) ``A0, A1, A2`` and (12,) ``G1`` of ``aero="unsteady"`` (module docstring)."""
    g = {n: np.asarray(_field(params, n), dtype=float) for n in ("l", "a", "b", "gamma1", "gamma2", "xi", "chi")}
    shape = np.broadcast_shapes(*(v.shape for v in g.values()))
    op = _lift_operators(g, _unsteady_settings(params), shape)
    batch = np.broadcast_shapes(Minv.shape[:-2], shape)
    n = N_STATE + N_LAG
    A0, A1, A2 = (np.zeros((*batch, n, n)) for _ in range(3))
    q, v, z = slice(0, N_DOF), slice(N_DOF, N_STATE), slice(N_STATE, n)
    A0[..., q, v] = np.eye(N_DOF)
    A0[..., v, q] = -Minv @ c.K0
    A0[..., v, v] = -Minv @ c.C0
    A1[..., v, v] = -Minv @ c.C1
    # the lag states' share of the lift, moved to the left-hand side: + u chi (a + b) EL P zeta
    cs = (g["chi"] * (g["a"] + g["b"]))[..., None, None]
    A1[..., v, z] = -Minv @ (cs * (op.EL @ op.P))
    A2[..., v, q] = -Minv @ c.K2
    # zeta_ij' = u r_j (u theta_i + h_i' - w - zeta_ij), r_j = 2 b_j / (a + b)
    plate = [0, 0, 1, 1]
    r = op.rates[..., :, None]
    A1[..., z, v] = r * op.H[..., plate, :]
    A1[..., z, z] = -np.eye(N_LAG) * op.rates[..., None, :]
    A2[..., z, q] = r * op.Theta[plate, :]
    G1 = np.zeros((*batch, n))
    G1[..., v] = np.linalg.solve(c.M, c.b1[..., None])[..., 0]
    G1[..., z] = -op.rates
    return StateMatrixPolynomial(A0, A1, A2, G1)


@dataclass(frozen=True)
class LiftLag:
    """The circulatory lift of both plates as a linear system at one flow speed (``aero="unsteady"``).

    ``zeta' = A zeta + B v``, ``F = C zeta + D v``: input the downwash ``v_i = u theta_i + h_i' - w``
    of plate ``i`` (the normal velocity of the relative flow at its downwash point, nondimensional),
    output the lift forces ``F_i`` (nondimensional, the ``F_i`` of eqs. 1-3 over ``k0 / l1``); the
    states are the lag states :data:`LAG_NAMES`. ``quasi_steady`` (2, 2) is the lift without lag,
    ``F_qs = quasi_steady v``; ``C (i omega - A)^-1 B + D`` divided by it is Jones' ``C(k)``.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    quasi_steady: FloatArray
    flow_speed: float


def lift_lag(params: Any, u: float) -> LiftLag:
    """The lag filter of the unsteady lift law at flow speed ``u`` (see :class:`LiftLag`).

    Works for any ``params`` (their :class:`~flutter_env.params.UnsteadyLift` settings), so that the
    filter can be examined alone; the augmented model of ``aero="unsteady"`` is the structure with
    this filter in its feedback path.
    """
    uu = float(check_flow_speed(u))
    g = {n: float(_field(params, n)) for n in ("l", "a", "b", "gamma1", "gamma2", "xi", "chi")}
    lag = _unsteady_settings(params)
    op = _lift_operators({k: np.asarray(v) for k, v in g.items()}, lag, ())
    qs = -g["chi"] * (g["a"] + g["b"]) * uu * np.diag([1.0, g["l"]])  # F_qs,i = -chi (a + b) lambda_i u v_i
    plate = [0, 0, 1, 1]
    B = np.zeros((N_LAG, 2))
    B[np.arange(N_LAG), plate] = uu * op.rates
    return LiftLag(A=-uu * np.diag(op.rates), B=B, C=qs @ op.P, D=op.psi0 * qs, quasi_steady=qs, flow_speed=uu)


def first_order_columns(
    params: Mapping[str, Any], u: FloatArray, actuated: str | Iterable[str] = DOF_NAMES
) -> FloatArray:
    """``[A(u_i), B, G(u_i)]`` of ``k`` wings with the wings as the last axis, shape (8, 8 + n + 1, k)
    ((12, 12 + n + 1, k) for ``aero="unsteady"``, assembled from :func:`state_matrix_polynomial`).

    The batched form of :func:`state_space`'s matrices for per-episode plants: one inverse of each
    distinct mass matrix, then (compiled, :func:`flutter_env._zoh.first_order_columns`) ``-M^-1 K(u_i)``,
    ``-M^-1 C(u_i)``, the actuated columns of ``M^-1`` and ``u_i M^-1 b_1``; equal to
    ``state_matrix``/``input_matrix``/``gust_input`` to rounding.
    """
    from flutter_env import _zoh

    if is_unsteady(params):
        return _unsteady_columns(params, u, actuated)
    c = _coefficients(params)
    Minv = _per_distinct(np.linalg.inv, c.M)
    u = np.ascontiguousarray(u, dtype=float)
    index = np.array([DOF_NAMES.index(name) for name in check_actuated(actuated)], dtype=np.int64)
    T = np.empty((N_STATE, N_STATE + len(index) + 1, len(u)))

    def lead(x: FloatArray, tail: int) -> FloatArray:  # (1 or k, ...): every wing's or each wing's own
        x = np.ascontiguousarray(x.reshape(-1, *x.shape[x.ndim - tail :]))
        if len(x) not in (1, len(u)):  # (the compiled loop does not check its indices)
            raise InvalidParameterError(f"first_order_columns: {len(x)} wings' fields for {len(u)} speeds")
        return x

    _zoh.first_order_columns(
        lead(Minv, 2), lead(c.C0, 2), lead(c.C1, 2), lead(c.K0, 2), lead(c.K2, 2), lead(c.b1, 1), u, index, T
    )
    return T


def _unsteady_columns(params: Mapping[str, Any], u: FloatArray, actuated: str | Iterable[str]) -> FloatArray:
    """:func:`first_order_columns` of ``aero="unsteady"``: (12, 12 + n + 1, k), from the batched polynomial."""
    u = np.asarray(u, dtype=float)
    poly = state_matrix_polynomial(params)
    uu = u[:, None, None]
    A = poly.A0 + uu * poly.A1 + uu**2 * poly.A2  # (k, 12, 12) (the fields broadcast against the k speeds)
    B = np.broadcast_to(input_matrix(params, actuated), (len(u), *A.shape[-2:-1], len(check_actuated(actuated))))
    G = (u[:, None] * poly.G1)[..., None]
    return np.ascontiguousarray(np.concatenate([A, B, G], axis=-1).transpose(1, 2, 0))


def downwash_matrix(params: Any, u: float) -> FloatArray:
    """``V`` (2, 8): the downwash ``v_i = u theta_i + h_i'`` of each plate's downwash point from the state
    ``x = [q, q']`` in still air (the gust adds ``-w``; see the module docstring). The lag states of
    ``aero="unsteady"`` are this downwash lagged, ``zeta_ij -> v_i`` in a steady state; defined for any law
    (its :class:`~flutter_env.params.UnsteadyLift` settings give the downwash point)."""
    uu = float(check_flow_speed(u))
    g = {n: np.asarray(_field(params, n), dtype=float) for n in ("l", "a", "b", "gamma1", "gamma2", "xi", "chi")}
    op = _lift_operators(g, _unsteady_settings(params), ())
    return np.concatenate([uu * op.Theta, op.H], axis=-1)


def state_matrix(params: Any, u: ArrayLike) -> FloatArray:
    """State matrix ``A(u)`` of eq. (21); shape ``np.shape(u) + (8, 8)``."""
    return state_matrix_polynomial(params)(u)


def input_matrix(params: Any, actuated: str | Iterable[str] = DOF_NAMES) -> FloatArray:
    """Torque input matrix ``B = [0; M^-1 B_tau]`` of the first-order form, shape (8, n) (batch axes first
    for arrays of parameters); (12, n) for ``aero="unsteady"``, zero in the lag rows."""
    Bt = actuator_matrix(actuated)
    M = _coefficients(params).M if is_unsteady(params) else mass_matrix(params)  # (+ apparent mass)
    B = np.zeros((*M.shape[:-2], n_state(params), Bt.shape[1]))
    B[..., N_DOF:N_STATE, :] = _per_distinct(
        lambda m: np.linalg.solve(m, np.broadcast_to(Bt, (*m.shape[:-2], *Bt.shape))), M
    )
    return B


def _per_distinct(f: Callable[[FloatArray], FloatArray], M: FloatArray) -> FloatArray:
    """``f`` of a stack of matrices ``M`` (..., r, c), evaluated once per distinct matrix (the mass matrix is
    the same for every draw that leaves ``l``, ``a``, ``b`` alone). ``f`` must act on each matrix alone
    (numpy's batched ``inv``/``solve`` do: one LAPACK call per matrix), so the result is bit for bit the
    one of ``f(M)``, whatever else is in the stack."""
    stack = M.reshape(-1, *M.shape[-2:])
    if len(stack) < 2:
        return f(M)
    flat = stack.reshape(len(stack), -1)
    if (flat == flat[0]).all():
        out = np.repeat(f(stack[:1]), len(stack), axis=0)
    else:
        distinct, index = np.unique(flat, axis=0, return_inverse=True)
        out = f(distinct.reshape(-1, *M.shape[-2:]))[index.reshape(-1)]
    return out.reshape(*M.shape[:-2], *out.shape[1:])


def gust_input(params: Any, u: ArrayLike) -> FloatArray:
    """Gust input column ``G(u) = [0; M^-1 b_w(u)]``; shape ``np.shape(u) + (8,)``."""
    return check_flow_speed(u)[..., None] * state_matrix_polynomial(params).G1


def discretize(A: ArrayLike, B: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretization of ``x' = A x + B v`` over a step ``dt``.

    ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]`` (Van Loan), so that with
    ``v`` held constant over the step, ``x[k+1] = Ad x[k] + Bd v[k]`` exactly.
    Leading batch axes of ``A`` and ``B`` broadcast.

    Returns
    -------
    Ad, Bd
        Shapes ``(..., n, n)`` and ``(..., n, m)``.
    """
    dt = real("dt", dt, low=0.0, low_open=True, what="nondimensional time")
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    if A.shape[-2] != n or B.shape[-2] != n:
        raise InvalidParameterError(
            f"A must be (..., n, n) and B (..., n, m) with the same n, got {A.shape} and {B.shape}"
        )
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    if batch:  # a stack: the batched Taylor series of the top block rows (the bottom rows are [0, I])
        T = np.concatenate([np.broadcast_to(A, (*batch, n, n)), np.broadcast_to(B, (*batch, n, m))], axis=-1)
        top = discretize_columns(np.ascontiguousarray(T.reshape(-1, n, n + m).transpose(1, 2, 0)), dt)
        top = top.transpose(2, 0, 1)
        return top[:, :, :n].reshape(*batch, n, n), top[:, :, n:].reshape(*batch, n, m)
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    E = scipy.linalg.expm(aug * dt)
    return E[..., :n, :n], E[..., :n, n:]


def discretize_columns(T: FloatArray, dt: float) -> FloatArray:
    """The top rows ``[Ad, Bd]`` of ``expm([[A, B], [0, 0]] dt)`` of members ``T = [A, B]`` (n, n + m, k), the
    members as the last axis (compiled: :func:`flutter_env._zoh.zoh_columns`, :func:`expm_stack`'s algorithm,
    its scaling rule included, on the block structure).

    Powers of ``X = [[A, B], [0, 0]] dt`` are ``[[P_j, Q_j], [0, 0]]`` with top rows
    ``T_j = P_(j-1) T_1``, so every product is ``(n, n) @ (n, n + m)``; the 1-norm that sets the
    squarings is that of the whole ``X`` (the largest column sum of ``[A, B] dt``). Each member
    gets its own squarings, as in :func:`expm_stack`.
    """
    from flutter_env import _zoh

    if not np.all(np.isfinite(T)):
        raise InvalidParameterError("discretize: A and B must be finite")
    E = np.empty_like(T)
    _zoh.zoh_columns(T, float(dt), _TAYLOR_BLOCKS, _TAYLOR_NORM, _EXPM_CHUNK, E)
    return E


def _chunked(f: Callable[[FloatArray], FloatArray], X: FloatArray) -> FloatArray:
    """``f`` on chunks of :data:`_EXPM_CHUNK` matrices of the stack ``X`` (small enough to stay in the cache)."""
    out = np.empty_like(X)
    for i in range(0, len(X), _EXPM_CHUNK):
        out[i : i + _EXPM_CHUNK] = f(X[i : i + _EXPM_CHUNK])
    return out


def _scaled(X: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """``(s, X 2^-s)``: per matrix (k, n, n) the fewest halvings ``s`` that bring its 1-norm (the largest column
    sum) to :data:`_TAYLOR_NORM`: ``ceil(log2(norm / bound))`` exactly, from the binary exponent (as
    :func:`flutter_env._zoh.zoh_columns` takes it; a rounded ``log2`` is one short just above a power of two)."""
    norm = np.abs(X).sum(axis=1).max(axis=1)
    s = np.zeros(len(X), dtype=np.int64)
    big = norm > _TAYLOR_NORM
    f, e = np.frexp(norm[big] / _TAYLOR_NORM)
    s[big] = np.where(f == 0.5, e - 1, e)
    return s, X * np.ldexp(1.0, -s)[:, None, None]


#: Taylor coefficients 1/k! of the degree-15 polynomial :func:`expm_stack` evaluates.
_TAYLOR = [1.0 / math.factorial(k) for k in range(16)]
#: The 1-norm a scaled matrix is brought under: the Taylor remainder of degree 15 at norm 1/2,
#: ``sum_{k>15} 0.5^k / k! < 1e-18``, is far below the unit roundoff.
_TAYLOR_NORM = 0.5


def expm_stack(M: ArrayLike) -> FloatArray:
    """``expm`` of each matrix of a stack ``(..., n, n)``, in a few batched products.

    Scaling and squaring: matrix ``i`` is scaled by ``2**-s_i`` (exact) so that its 1-norm is
    at most 1/2, its exponential is the degree-15 Taylor polynomial (Paterson-Stockmeyer: six
    products; remainder below 1e-18), then it is squared ``s_i`` times. Each matrix gets its own
    ``s_i``, so a matrix's result does not depend on the others in the stack (a wing's zero-order
    hold is the same whether it is computed alone or with others). Agrees with
    ``scipy.linalg.expm`` to rounding (``tests/test_model.py``); scipy's loops over the stack in
    Python, which the per-episode plants of the vector env cannot afford.
    """
    X = np.array(M, dtype=float)
    shape = X.shape
    if X.ndim < 2 or shape[-1] != shape[-2]:
        raise InvalidParameterError(f"expm_stack needs a stack of square matrices (..., n, n), got shape {shape}")
    n = shape[-1]
    X = X.reshape(-1, n, n)
    if not np.all(np.isfinite(X)):
        raise InvalidParameterError("expm_stack: the matrices must be finite")
    return _chunked(_expm_taylor, X).reshape(shape)


#: Matrices per chunk of :func:`expm_stack`.
_EXPM_CHUNK = 128
#: The Taylor coefficients of :func:`_expm_taylor` as rows (j, [1, X, X^2, X^3]) of the blocks in X^4.
_TAYLOR_BLOCKS = np.array(_TAYLOR).reshape(4, 4)


def _expm_taylor(X: FloatArray) -> FloatArray:
    """:func:`expm_stack` of one chunk ``(k, n, n)``."""
    k, n, _ = X.shape
    s, X = _scaled(X)
    powers = np.empty((3, k, n, n))
    powers[0] = X
    np.matmul(X, X, out=powers[1])
    np.matmul(powers[1], X, out=powers[2])
    X4 = powers[1] @ powers[1]
    diag = np.arange(n)

    def block(j: int) -> FloatArray:  # c_4j I + c_4j+1 X + c_4j+2 X^2 + c_4j+3 X^3
        b = np.tensordot(_TAYLOR_BLOCKS[j, 1:], powers, axes=1)
        b[:, diag, diag] += _TAYLOR_BLOCKS[j, 0]
        return b

    E = block(3)
    for j in (2, 1, 0):  # Horner in X^4
        E = E @ X4 + block(j)
    for m in range(int(s.max(initial=0))):
        more = s > m
        if more.all():
            E = E @ E
        else:
            idx = np.flatnonzero(more)
            E[idx] = E[idx] @ E[idx]
    return E


@dataclass(frozen=True)
class StateSpace:
    """Continuous-time model ``x' = A x + B tau + G w`` at one flow speed (eq. 21).

    Attributes
    ----------
    A:
        (8, 8) state matrix.
    B:
        (8, n) torque input matrix (columns in the order of ``actuated``).
    G:
        (8, 1) gust input matrix.
    flow_speed:
        The nondimensional flow speed ``u``.
    actuated:
        Names of the actuated coordinates.
    """

    A: FloatArray
    B: FloatArray
    G: FloatArray
    flow_speed: float
    actuated: tuple[str, ...]

    def discretize(self, dt: float) -> DiscreteStateSpace:
        """Exact zero-order hold of torques and gust over a step ``dt``."""
        n_act = self.B.shape[1]
        Ad, BGd = discretize(self.A, np.hstack([self.B, self.G]), dt)
        return DiscreteStateSpace(Ad, BGd[:, :n_act], BGd[:, n_act:], float(dt), self.flow_speed, self.actuated)


@dataclass(frozen=True)
class DiscreteStateSpace:
    """``x[k+1] = Ad x[k] + Bd tau[k] + Gd w[k]``: exact zero-order hold of a :class:`StateSpace`."""

    Ad: FloatArray
    Bd: FloatArray
    Gd: FloatArray
    dt: float
    flow_speed: float
    actuated: tuple[str, ...]


def state_space(params: Any, u: float, actuated: str | Iterable[str] = DOF_NAMES) -> StateSpace:
    """The continuous state-space model (eq. 21) at flow speed ``u``, with torques and gust."""
    uu = float(check_flow_speed(u))
    names = check_actuated(actuated)
    return StateSpace(
        A=state_matrix(params, uu),
        B=input_matrix(params, names),
        G=gust_input(params, uu)[:, None],
        flow_speed=uu,
        actuated=names,
    )
