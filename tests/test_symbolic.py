"""The coded matrices against a symbolic Lagrange derivation of the paper's own model.

Kinetic energy (4), potential (6), dissipation (7), lift forces (1)-(3) (with a
vertical gust w: phi1' gamma1 -> phi1' gamma1 - w), positions (9)-(10),
Lagrange's equations (8); linearized at rest and made nondimensional by (15).

Both lift laws are derived: the paper's (2)-(3), proportional to ``-(theta - z'/U)``, and
the quasi-steady law ``alpha_eff = -(theta + z'/U)`` (``WingParams.aero = "quasi-steady"``),
``z'`` the vertical velocity of the lift point with the gust ``w`` subtracted.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import sympy as sp
from wings import random_params

from flutter_env.model import damping_matrix, gust_vector, mass_matrix, stiffness_matrix
from flutter_env.paper import printed_eq16
from flutter_env.params import WingParams

t = sp.Symbol("t")
x, y = sp.symbols("x y", real=True)
m, l1, l2, a, b, C, rho, xi, g1_, g2_, U, w = sp.symbols("m l1 l2 a b C rho xi gamma1 gamma2 U w", positive=True)
k1, k2, G1, G2, c1, c2, d1, d2 = sp.symbols("k1 k2 g1 g2 c1 c2 d1 d2", positive=True)
phi1, phi2, th1, th2 = (sp.Function(n)(t) for n in ("phi1", "phi2", "theta1", "theta2"))
Q = [phi1, phi2, th1, th2]
DIM_SYMBOLS = (m, l1, l2, a, b, C, rho, xi, g1_, g2_, U, k1, k2, G1, G2, c1, c2, d1, d2)


def _dot(f: sp.Expr) -> sp.Expr:
    return sp.diff(f, t)


def _integrand_from_positions() -> tuple[sp.Expr, sp.Expr]:
    """z-velocity squared of a plate point, from the kinematics behind (10)."""
    z1 = x * sp.sin(th1) + y * sp.sin(phi1)
    z2 = x * sp.sin(th2) + l1 * sp.sin(phi1) + y * sp.sin(phi2)
    lin = {sp.sin(f): f for f in Q}
    return (sp.expand(_dot(z1.subs(lin)) ** 2), sp.expand(_dot(z2.subs(lin)) ** 2))


def _integrands_eq4() -> tuple[sp.Expr, sp.Expr]:
    """The integrands of eq. (4), as printed."""
    p1, p2, t1, t2 = (_dot(f) for f in Q)
    inner = x**2 * t1**2 + y**2 * p1**2 + 2 * x * y * t1 * p1
    outer = (
        l1**2 * p1**2 + y**2 * p2**2 + x**2 * t2**2 + 2 * l1 * y * p1 * p2 + 2 * l1 * x * p1 * t2 + 2 * x * y * p2 * t2
    )
    return inner, outer


#: Sign of the plunge-rate term in the angle of attack ``theta - sign z'/U`` of each lift law.
PLUNGE_SIGN = {"paper": 1, "quasi-steady": -1}


@functools.lru_cache(maxsize=4)
def derive(force_y_component: str = "printed", aero: str = "paper") -> dict[str, sp.Matrix]:
    """Dimensional linear matrices M, C, K and gust column g (M q.. + C q. + K q = g w).

    ``aero`` picks the lift law: the angle of attack is ``theta - sign (z' - w)/U`` with
    ``sign`` from :data:`PLUNGE_SIGN` (``+1`` the paper's (2)-(3), ``-1`` quasi-steady).
    """
    sign = PLUNGE_SIGN[aero]
    inner, outer = _integrands_eq4()
    T = m * (sp.integrate(inner, (x, -a, b), (y, 0, l1)) + sp.integrate(outer, (x, -a, b), (y, 0, l2)))
    V = sp.Rational(1, 2) * (k1 * phi1**2 + G1 * th1**2 + k2 * phi2**2 + G2 * th2**2)  # (6)
    D = sp.Rational(1, 2) * (
        c1 * _dot(phi1) ** 2 + d1 * _dot(th1) ** 2 + c2 * _dot(phi2) ** 2 + d2 * _dot(th2) ** 2
    )  # (7)
    # Lift magnitudes (2)-(3) with the gust as a change of the plate's vertical velocity.
    F1 = -C * rho / 2 * U**2 * (th1 - sign * (_dot(phi1) * g1_ - w) / U) * (a + b) * l1
    F2 = -C * rho / 2 * U**2 * (th2 - sign * (_dot(phi1) * l1 + _dot(phi2) * g2_ - w) / U) * (a + b) * l2

    def direction(th: sp.Expr, ph: sp.Expr) -> sp.Matrix:  # (1)
        ycomp = -sp.sin(th) if force_y_component == "printed" else -sp.sin(ph)
        return sp.Matrix([-sp.sin(th), ycomp, sp.cos(th) * sp.cos(ph)])

    r1 = sp.Matrix([-xi * sp.cos(th1), g1_ * sp.cos(phi1), -xi * sp.sin(th1) + g1_ * sp.sin(phi1)])
    r2 = sp.Matrix(
        [
            -xi * sp.cos(th2),
            l1 * sp.cos(phi1) + g2_ * sp.cos(phi2),
            -xi * sp.sin(th2) + l1 * sp.sin(phi1) + g2_ * sp.sin(phi2),
        ]
    )  # (10)
    L = T - V
    eqs = []
    for q in Q:  # (8) with (9)
        Qj = (F1 * direction(th1, phi1)).dot(r1.diff(q)) + (F2 * direction(th2, phi2)).dot(r2.diff(q))
        eqs.append(_dot(L.diff(_dot(q))) - L.diff(q) + D.diff(_dot(q)) - Qj)
    # Jacobians at rest (q = q. = q.. = w = 0) are the linearized equations.
    acc = [sp.Symbol(f"acc{i}") for i in range(4)]
    vel = [sp.Symbol(f"vel{i}") for i in range(4)]
    pos = [sp.Symbol(f"pos{i}") for i in range(4)]
    subs = {}
    for q, A_, V_ in zip(Q, acc, vel, strict=True):
        subs[sp.diff(q, t, 2)] = A_
        subs[sp.diff(q, t)] = V_
    eqs = [e.subs(subs) for e in eqs]
    eqs = [e.subs(dict(zip(Q, pos, strict=True))) for e in eqs]
    rest = {s: 0 for s in (*acc, *vel, *pos, w)}

    def jac(vars_: list[sp.Symbol]) -> sp.Matrix:
        return sp.Matrix([[sp.simplify(e.diff(v).subs(rest)) for v in vars_] for e in eqs])

    return {
        "M": jac(acc),
        "C": jac(vel),
        "K": jac(pos),
        "g": -sp.Matrix([sp.simplify(e.diff(w).subs(rest)) for e in eqs]),
        "at_rest": sp.Matrix([sp.simplify(e.subs(rest)) for e in eqs]),
    }


def test_eq4_integrand_follows_from_the_positions() -> None:
    """Eq. (4) is m * integral of the squared z-velocity of the kinematics behind (10)."""
    for from_pos, printed in zip(_integrand_from_positions(), _integrands_eq4(), strict=True):
        assert sp.simplify(from_pos - printed) == 0


@pytest.mark.slow
def test_equilibrium_is_at_rest() -> None:
    assert derive()["at_rest"] == sp.zeros(4, 1)


@pytest.mark.slow
def test_force_direction_typo_does_not_change_the_linear_equations() -> None:
    """(1) prints -sin(theta_i) as the y-component; -sin(phi_i) gives the same linearization."""
    printed, corrected = derive("printed"), derive("corrected")
    for key in ("M", "C", "K", "g"):
        assert sp.simplify(printed[key] - corrected[key]) == sp.zeros(*printed[key].shape)


def _nondimensional(eqs: dict[str, sp.Matrix], p: WingParams, scale: dict[str, float], u: float):
    """Evaluate the derivation for nondimensional ``p`` and scales, then apply eq. (15)."""
    ml, L1, k0 = scale["m"], scale["l1"], scale["k0"]
    chord = (p.a + p.b) * L1
    omega0 = np.sqrt(k0 / (ml * L1**3 * chord))  # eq. (15)
    crho = 2 * p.chi * k0 / ((L1 * omega0) ** 2 * L1**3)  # chi = C rho (l1 w0)^2 l1^3 / (2 k0)
    values = {
        m: ml,
        l1: L1,
        l2: p.l * L1,
        a: p.a * L1,
        b: p.b * L1,
        C: crho,
        rho: 1.0,
        xi: p.xi * L1,
        g1_: p.gamma1 * L1,
        g2_: p.gamma2 * L1,
        U: u * L1 * omega0,
        k1: p.k1 * k0,
        k2: p.k2 * k0,
        G1: p.g1 * k0,
        G2: p.g2 * k0,
        c1: p.c1 * k0 / omega0,
        c2: p.c2 * k0 / omega0,
        d1: p.d1 * k0 / omega0,
        d2: p.d2 * k0 / omega0,
    }

    def num(mat: sp.Matrix) -> np.ndarray:
        return np.array(mat.subs(values).evalf(30), dtype=float)

    return {
        "M": num(eqs["M"]) * omega0**2 / k0,
        "C": num(eqs["C"]) * omega0 / k0,
        "K": num(eqs["K"]) / k0,
        "g": num(eqs["g"])[:, 0] * L1 * omega0 / k0,  # W = w l1 omega0
    }


@pytest.mark.parametrize("seed", range(6))
def test_coded_matrices_equal_the_derivation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = random_params(rng)
    u = float(rng.uniform(0, 3))
    scale = {"m": rng.uniform(0.5, 20), "l1": rng.uniform(0.2, 3), "k0": rng.uniform(1, 500)}
    ref = _nondimensional(derive(), p, scale, u)
    np.testing.assert_allclose(mass_matrix(p), ref["M"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(damping_matrix(p, u), ref["C"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stiffness_matrix(p, u), ref["K"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gust_vector(p, u), ref["g"], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_coded_quasi_steady_matrices_equal_the_derivation(seed: int) -> None:
    """``aero="quasi-steady"``: the derivation with ``alpha_eff = -(theta + (z' - w)/U)``."""
    rng = np.random.default_rng(100 + seed)
    p = random_params(rng, aero="quasi-steady")
    u = float(rng.uniform(0.05, 3))
    scale = {"m": rng.uniform(0.5, 20), "l1": rng.uniform(0.2, 3), "k0": rng.uniform(1, 500)}
    ref = _nondimensional(derive(aero="quasi-steady"), p, scale, u)
    np.testing.assert_allclose(mass_matrix(p), ref["M"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(damping_matrix(p, u), ref["C"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stiffness_matrix(p, u), ref["K"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gust_vector(p, u), ref["g"], rtol=1e-12, atol=1e-12)
    # the two laws really differ here (the comparison above could not pass for the wrong law)
    other = _nondimensional(derive(), p, scale, u)
    assert np.max(np.abs(other["C"] - ref["C"])) > 1e-3 and np.max(np.abs(other["g"] - ref["g"])) > 1e-3


def test_lift_laws_differ_exactly_in_the_plunge_rate_terms() -> None:
    """Quasi-steady minus paper: the plunge-rate (phi') columns of C and the gust column flip sign;
    the mass, the stiffness and the theta' columns are the same."""
    paper, qs = derive(), derive(aero="quasi-steady")
    assert sp.simplify(paper["M"] - qs["M"]) == sp.zeros(4, 4)
    assert sp.simplify(paper["K"] - qs["K"]) == sp.zeros(4, 4)
    structural = sp.diag(c1, c2, d1, d2)
    aero_paper, aero_qs = paper["C"] - structural, qs["C"] - structural
    assert sp.simplify(aero_paper[:, :2] + aero_qs[:, :2]) == sp.zeros(4, 2)
    assert aero_paper[:, 2:] == sp.zeros(4, 2) and aero_qs[:, 2:] == sp.zeros(4, 2)
    assert sp.simplify(paper["g"] + qs["g"]) == sp.zeros(4, 1)
    assert qs["at_rest"] == sp.zeros(4, 1)


def test_printed_eq16_differs_from_the_derivation_only_in_C_theta2_phi2() -> None:
    """docs/paper_errata.md lists this entry; every other entry of (16) agrees."""
    p = random_params(np.random.default_rng(42))
    u = 0.7
    printed = printed_eq16(p, u)
    coded = {"M": mass_matrix(p), "C": damping_matrix(p, u), "K": stiffness_matrix(p, u)}
    for key in ("M", "K"):
        np.testing.assert_allclose(printed[key], coded[key], rtol=1e-13, atol=1e-14)
    diff = np.abs(printed["C"] - coded["C"]) > 1e-12
    assert diff.sum() == 1 and diff[3, 1]
    # the printed entry carries one extra factor l
    assert printed["C"][3, 1] == pytest.approx(coded["C"][3, 1] * p.l, rel=1e-13)


def test_printed_eq16_equals_the_derivation_at_the_paper_presets() -> None:
    """With l = 1 the misprint is invisible: Figs. 2-3 are unaffected by it."""
    from flutter_env.params import PRESETS

    for p in PRESETS.values():
        printed = printed_eq16(p, 1.3)
        np.testing.assert_allclose(printed["C"], damping_matrix(p, 1.3), atol=1e-15)


def test_printed_eqs_11_to_14_mass_terms_are_typos() -> None:
    """(12) prints 2/3 l1^3 for the phi2'' term and (14) 1/2 l1^2 (a^2 - b^2) for phi2'';
    the derivation has l2 in both (the nondimensional (16) has them right)."""
    M = derive()["M"]
    assert sp.simplify(M[1, 1] - m * (a + b) * sp.Rational(2, 3) * l2**3) == 0
    assert sp.simplify(M[1, 1] - m * (a + b) * sp.Rational(2, 3) * l1**3) != 0
    assert sp.simplify(M[3, 1] + m * sp.Rational(1, 2) * l2**2 * (a**2 - b**2)) == 0
    assert sp.simplify(M[3, 1] + m * sp.Rational(1, 2) * l1**2 * (a**2 - b**2)) != 0
