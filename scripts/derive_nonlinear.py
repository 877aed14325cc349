r"""Derive the unlinearized equations of motion of the two-plate wing with sympy; emit numpy/math code.

Run ``python scripts/derive_nonlinear.py`` to rewrite ``flutter_env/_nonlinear_generated.py``
(``--check`` compares instead of writing; ``--out PATH`` writes elsewhere). The runtime never
imports sympy: :mod:`flutter_env.nonlinear` uses the committed generated module, and
``tests/test_nonlinear.py`` regenerates it into a temporary file and checks it is unchanged.

The derivation (Langthjem & Sugiyama 2011, eqs. (1)-(10), (15); no linearization)
------------------------------------------------------------------------------------
Kinematics, from the positions (10) extended to every point ``(x, y)`` of a plate
(``-a <= x <= b``, ``0 <= y <= l1`` or ``l2``)::

    r_in(x, y)  = (x cos theta1, y cos phi1, x sin theta1 + y sin phi1)
    r_out(x, y) = (x cos theta2, l1 cos phi1 + y cos phi2, x sin theta2 + l1 sin phi1 + y sin phi2)

The lift points are ``r_in(-xi, gamma1)`` and ``r_out(-xi, gamma2)``, which is (10) exactly.
Each plate stays plane, with the chord at the angle ``theta_i`` and the span at ``phi_i``.

Kinetic energy, eq. (4) with the paper's convention ``T = m integral |v|^2 dA`` (no 1/2,
``m`` half the areal density; see docs/paper_errata.md), now with the full velocity
``v = dr/dt`` of the kinematics above instead of its vertical part to first order. It
comes out as ``T = 1/2 q'^T M(q) q'`` with a configuration-dependent mass matrix whose
couplings carry ``cos theta_i cos phi_j`` and ``cos(phi1 - phi2)``; at rest it is (4)-(5).

Potential, eq. (6), with each spring ``k`` (``k1, k2, g1, g2`` on ``phi1, phi2, theta1,
theta2``) generalized to the moment ``k (e + kappa e^3)`` of the spring deflection
``e = q - clip(q, -delta, delta)``: ``kappa`` a cubic hardening (> 0) or softening (< 0)
coefficient, ``delta >= 0`` a free play (dead band); ``kappa = delta = 0`` is (6). The
potential is ``V = k (e^2/2 + kappa e^4/4)``.

Dissipation, eq. (7), unchanged: ``D = 1/2 sum(c_i phi_i'^2 + d_i theta_i'^2)``.

Lift forces (1)-(3). Direction: the unit normal to the plate,
``n_i = (t_x x t_y) / |t_x x t_y|`` with ``t_x = dr/dx``, ``t_y = dr/dy``::

    n_i = (-sin theta_i cos phi_i, -cos theta_i sin phi_i, cos theta_i cos phi_i)
          / sqrt(1 - sin^2 theta_i sin^2 phi_i)

The paper's (1) prints ``(-sin theta_i, -sin theta_i, cos theta_i cos phi_i)``; its
y-component is a typo for ``-sin phi_i`` (docs/paper_errata.md), and with it (1) agrees
with ``n_i`` to second order in the angles (the equations of motion differ at fifth
order). Magnitude, (2)-(3), with the angle of attack::

    alpha_i = theta_i - sign (z_i' - W) / U,    sign = +1 (paper), -1 (quasi-steady)
    F_1 = -C rho/2 (a + b) l1 U^2 f(alpha_1),   F_2 = -C rho/2 (a + b) l2 U^2 f(alpha_2)

where ``z_i'`` is the vertical velocity of the lift point due to bending, from (10):
``z_1' = gamma1 cos phi1 phi1'``, ``z_2' = l1 cos phi1 phi1' + gamma2 cos phi2 phi2'``
(like the paper, the pitch-rate part ``-xi cos theta_i theta_i'`` is left out, so that
the linearization is the paper's (16)); ``W`` the vertical gust. The lift curve
``f`` is ``f(alpha) = alpha`` (the paper) or ``f(alpha) = alpha_s tanh(alpha / alpha_s)``
(a saturating, "stall" curve: ``|F|`` never exceeds ``C rho/2 (a + b) l U^2 alpha_s``).

Generalized forces, eq. (9): ``Q_j = sum_k F_k n_k . dr_k/dq_j + tau_j``, the actuator
torques ``tau_j`` acting on the coordinates themselves (``B_tau`` = identity columns).

Lagrange's equations (8), ``d/dt dT/dq_j' - dT/dq_j + dV/dq_j + dD/dq_j' = Q_j``, are then
made nondimensional with eq. (15) by substituting ``t = tau/omega0``, lengths ``= l1 *``
nondimensional, ``m = k0 / (omega0^2 l1^3 (a + b))``, ``C rho = 2 chi k0 / (l1^5 omega0^2)``,
``U = u l1 omega0``, ``W = w l1 omega0``, stiffnesses and torques ``= k0 *``, dashpots
``= k0/omega0 *``, and dividing by ``k0``; the script checks that ``l1``, ``k0`` and
``omega0`` then drop out. The result is ``M(q) q'' = f(q, q', tau, w, u)``.

Unsteady lift (``aero="unsteady"``, the 12-state functions ``*_unsteady``). The lift above is then
the quasi-steady lift ``lq_i = u^2 f(alpha_i)`` (``sign = -1``), with ``z_i'`` the vertical velocity
of the downwash point ``x = x_w`` (``UnsteadyLift.downwash_x``): the bending part above plus the
pitch part ``x_w cos theta_i theta_i'``. It passes through Wagner's function in R. T. Jones'
two-term form exactly as in the linear model (``flutter_env.model``, docs/guide/unsteady-lift.md):
two lag states per plate, the lagged downwash velocities ``zeta_ij`` (``lq_i = u v_i``)::

    zeta_ij' = (2 b_j / (a + b)) (lq_i - u zeta_ij),                 j = 1, 2
    lam_i    = (1 - A1 - A2) lq_i + u (A1 zeta_i1 + A2 zeta_i2)

and ``lam_i`` loads the structure in place of ``u^2 f(alpha_i)``. The lag rows are linear in
``(lq_i, zeta)``: at rest their Jacobian is the linear model's, whatever the lift curve.

Code generation
---------------
Parameter-only coefficients become entries of a constants tuple computed once per wing
(``constants(...)``); sines and cosines of the four angles are computed once per call;
the mass-matrix solve is an LDL factorization of the symbolic ``M(q)`` in the order
``(theta1, theta2, phi1, phi2)``, in which the first two pivots are constant; everything
is reduced by common-subexpression elimination (``sympy.cse``). One function body is
printed and emitted twice: over floats with ``math`` functions bound as locals
(``rhs_scalar``, ``rk4_scalar``, ``energy_scalar``) and over numpy arrays of a leading
batch axis (``rhs_batch``, ``rk4_batch``, ``energy_batch``).
"""

from __future__ import annotations

import argparse
import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "flutter_env" / "_nonlinear_generated.py"

DOF = ("phi1", "phi2", "theta1", "theta2")
SPRINGS = ("k1", "k2", "g1", "g2")  # the spring constant on each coordinate, eq. (6)
DASHPOTS = ("c1", "c2", "d1", "d2")  # the dashpot on each coordinate, eq. (7)
#: The nondimensional wing parameters of eq. (15), in the order of ``WingParams``.
WING = ("l", "a", "b", "gamma1", "gamma2", "xi", "chi", "c1", "c2", "d1", "d2", "k1", "k2", "g1", "g2")
#: The further parameters of the unlinearized model.
EXTRA = ("sigma", "kappa1", "kappa2", "kappa3", "kappa4", "delta1", "delta2", "delta3", "delta4", "alpha_s")
#: The constants of the unsteady lift (``UnsteadyLift``: ``A1, A2, b1, b2, downwash_x``).
LAG_PARAMS = ("lag_A1", "lag_A2", "lag_b1", "lag_b2", "x_w")
PARAMS = WING + EXTRA + LAG_PARAMS


def _sym(name: str, **kw: bool) -> sp.Symbol:
    return sp.Symbol(name, real=True, **kw)


# ----------------------------------------------------------------------------------------------
# Nondimensional symbols (the generated code's variable names)
# ----------------------------------------------------------------------------------------------

P = {n: _sym(n) for n in PARAMS}
POS = [_sym(n) for n in DOF]  # q
VEL = [_sym("d" + n) for n in DOF]  # q' = dq/dtau
ACC = [_sym("dd" + n) for n in DOF]  # q''
TAU = [_sym(f"tau{i + 1}") for i in range(4)]  # torques / k0 on the coordinates
W_, U_, RU = _sym("w"), _sym("u"), _sym("ru")  # gust, flow speed, 1/u (0 at u = 0)
SIN = [_sym("s_" + n) for n in DOF]
COS = [_sym("c_" + n) for n in DOF]
C12, S12 = _sym("c_12"), _sym("s_12")  # cos(phi1 - phi2), sin(phi1 - phi2)
DEFL = [_sym("e_" + n) for n in DOF]  # spring deflections e = q - clip(q, -delta, delta)
SPRING = [_sym("sm_" + n) for n in DOF]  # spring moments dV/dq = k (e + kappa e^3)
PLUNGE = [_sym("zd1"), _sym("zd2")]  # z_i': vertical velocity of lift point i due to bending
LAM = [_sym("lam1"), _sym("lam2")]  # u^2 f(alpha_i): the lift of plate i per (-chi (a + b) l_i)
NU = [_sym("nu1"), _sym("nu2")]  # 1 / sqrt(1 - sin^2 theta_i sin^2 phi_i): normalization of n_i
LIFT = [_sym("g1_"), _sym("g2_")]  # lam_i nu_i
LAG = [_sym(n) for n in ("zeta1_1", "zeta1_2", "zeta2_1", "zeta2_2")]  # lag states (unsteady), plate i, term j
DLAG = [_sym("d" + s.name) for s in LAG]  # their derivatives
LAMQ = [_sym("lq1"), _sym("lq2")]  # the quasi-steady lift u^2 f(alpha_i) that the lags filter (unsteady)


@dataclass(frozen=True)
class Derivation:
    """The nondimensional equations ``M(q) q'' = f`` and what the code generator needs.

    Attributes
    ----------
    M:
        4x4 mass matrix in ``POS`` (sin/cos of the angles).
    f:
        4 generalized forces minus the velocity terms of (8), in ``POS, VEL, TAU`` and the
        symbols ``SPRING`` (the spring moments ``dV/dq``) and ``LAM`` (``u^2 f(alpha_i)``);
        the normalization ``1/|t_x x t_y|`` of the normals is written with ``sqrt``.
    T, V:
        Kinetic energy (4) and potential (6) (nondimensional: divided by ``k0``).
    plunge:
        The vertical velocities ``z_i'`` of the lift points due to bending (divided by ``l1 omega0``).
    pitch:
        The vertical velocities of the downwash points ``x = x_w`` due to pitch, ``x_w cos theta_i theta_i'``
        (the unsteady lift's downwash adds them).
    alpha:
        The angles of attack ``alpha_i = theta_i - sigma (z_i' - w)/u``.
    residual:
        The nondimensional Lagrange equations (8), ``E_j = 0``, in ``POS, VEL, ACC``.
    """

    M: sp.Matrix
    f: sp.Matrix
    T: sp.Expr
    V: sp.Expr
    plunge: tuple[sp.Expr, sp.Expr]
    pitch: tuple[sp.Expr, sp.Expr]
    alpha: tuple[sp.Expr, sp.Expr]
    residual: sp.Matrix


@functools.lru_cache(maxsize=1)
def derive() -> Derivation:
    """Lagrange's equations (8) of the paper's model without linearization, made nondimensional (15)."""
    t = sp.Symbol("t")
    x, y = sp.symbols("x y", real=True)
    # Dimensional quantities (SI); the names end in _ to tell them from the nondimensional ones.
    m, L1, L2, A, B, Crho, Xi, Gam1, Gam2, Uinf, Wg = sp.symbols(
        "m_ l1_ l2_ a_ b_ Crho_ xi_ gamma1_ gamma2_ U_ W_", positive=True
    )
    Xw = sp.Symbol("x_w_", real=True)  # the downwash point of the unsteady lift on the chord
    dash = sp.symbols("c1_ c2_ d1_ d2_", positive=True)
    torque = sp.symbols("tau1_ tau2_ tau3_ tau4_", real=True)
    moment = sp.symbols("sm1_ sm2_ sm3_ sm4_", real=True)  # the spring moments dV/dq_j, N m
    lift_fn = sp.symbols("lam1_ lam2_", real=True)  # U^2 f(alpha_i), a speed squared
    q = [sp.Function(n)(t) for n in DOF]
    phi1, phi2, th1, th2 = q

    def r_in(xx: sp.Expr, yy: sp.Expr) -> sp.Matrix:
        return sp.Matrix([xx * sp.cos(th1), yy * sp.cos(phi1), xx * sp.sin(th1) + yy * sp.sin(phi1)])

    def r_out(xx: sp.Expr, yy: sp.Expr) -> sp.Matrix:
        return sp.Matrix(
            [
                xx * sp.cos(th2),
                L1 * sp.cos(phi1) + yy * sp.cos(phi2),
                xx * sp.sin(th2) + L1 * sp.sin(phi1) + yy * sp.sin(phi2),
            ]
        )

    # (4): T = m * integral |v|^2 over each plate, with the exact velocity of the kinematics.
    def kinetic(r: sp.Matrix, span: sp.Expr) -> sp.Expr:
        v = r.diff(t)
        return sp.integrate(sp.expand(v.dot(v)), (x, -A, B), (y, 0, span))

    T = sp.trigsimp(sp.expand(m * (kinetic(r_in(x, y), L1) + kinetic(r_out(x, y), L2))))

    # (1): the unit normal of each (plane) plate.
    def normal(r: sp.Matrix) -> sp.Matrix:
        n = r.diff(x).cross(r.diff(y))
        return n / sp.sqrt(sp.trigsimp(n.dot(n)))

    n1, n2 = normal(r_in(x, y)), normal(r_out(x, y))
    R1, R2 = r_in(-Xi, Gam1), r_out(-Xi, Gam2)  # (10)
    # (2)-(3): the lift magnitudes; lift_fn stands for U^2 f(alpha), formed after (15).
    F1 = -Crho / 2 * (A + B) * L1 * lift_fn[0]
    F2 = -Crho / 2 * (A + B) * L2 * lift_fn[1]
    plunge_dim = [sum(R[2].diff(p) * p.diff(t) for p in (phi1, phi2)) for R in (R1, R2)]
    pitch_dim = [R[2].diff(th) * th.diff(t) for R, th in ((r_in(Xw, Gam1), th1), (r_out(Xw, Gam2), th2))]

    eqs = []
    for j, qj in enumerate(q):
        Qj = sp.trigsimp(F1 * n1.dot(R1.diff(qj)) + F2 * n2.dot(R2.diff(qj))) + torque[j]  # (9)
        dT = T.diff(qj.diff(t))
        # (8) with the spring moment dV/dq_j (6) and dD/dq_j' = c_j q_j' (7)
        eqs.append(dT.diff(t) - T.diff(qj) + moment[j] + dash[j] * qj.diff(t) - Qj)

    # (15): dimensional quantities in terms of the nondimensional ones and the scales l1, k0, omega0.
    l1s, k0, w0 = sp.symbols("l1_scale k0 omega0", positive=True)
    p = P
    scale = {
        L1: l1s,
        L2: p["l"] * l1s,
        A: p["a"] * l1s,
        B: p["b"] * l1s,
        Xi: p["xi"] * l1s,
        Xw: p["x_w"] * l1s,
        Gam1: p["gamma1"] * l1s,
        Gam2: p["gamma2"] * l1s,
        m: k0 / (w0**2 * l1s**3 * (p["a"] + p["b"]) * l1s),  # omega0^2 = k0 / (m l1^3 (a + b))
        Crho: 2 * p["chi"] * k0 / (l1s**5 * w0**2),  # chi = C rho (l1 omega0)^2 l1^3 / (2 k0)
        Uinf: U_ * l1s * w0,
        Wg: W_ * l1s * w0,
        **{s: p[n] * k0 / w0 for s, n in zip(dash, DASHPOTS, strict=True)},
        **{s: TAU[i] * k0 for i, s in enumerate(torque)},
        **{s: SPRING[i] * k0 for i, s in enumerate(moment)},
        **{s: LAM[i] * (l1s * w0) ** 2 for i, s in enumerate(lift_fn)},
    }

    def nondim(expr: sp.Expr) -> sp.Expr:
        """Replace q'' -> omega0^2 ACC, q' -> omega0 VEL, q -> POS and apply (15)."""
        expr = expr.subs({qi.diff(t, 2): w0**2 * ai for qi, ai in zip(q, ACC, strict=True)})
        expr = expr.subs({qi.diff(t): w0 * vi for qi, vi in zip(q, VEL, strict=True)})
        expr = expr.subs(dict(zip(q, POS, strict=True)))
        return expr.subs(scale)

    def cancel_terms(expr: sp.Expr) -> sp.Expr:
        """Expand and cancel each term (the scales cancel term by term)."""
        return sp.Add(*(sp.cancel(term) for term in sp.Add.make_args(sp.expand(expr))))

    residual = []
    for e in eqs:
        r = cancel_terms(nondim(e) / k0)
        leftover = r.free_symbols & {l1s, k0, w0}
        if leftover:
            raise AssertionError(f"eq. (15) does not make the equations nondimensional: {leftover} left")
        residual.append(r)
    residual_m = sp.Matrix(residual)
    M = residual_m.jacobian(ACC)
    f = -residual_m.subs(dict.fromkeys(ACC, 0))
    M = M.applyfunc(lambda e: sp.factor(sp.trigsimp(e)))
    if (residual_m - (M * sp.Matrix(ACC) - f)).applyfunc(sp.simplify) != sp.zeros(4, 1):
        raise AssertionError("the equations are not linear in the accelerations")

    T_nd = cancel_terms(nondim(T) / k0)
    if T_nd.free_symbols & {l1s, k0, w0}:
        raise AssertionError("T does not scale with k0")
    if sp.simplify(T_nd - (sp.Matrix(VEL).T * M * sp.Matrix(VEL))[0] / 2) != 0:
        raise AssertionError("T is not 1/2 q'^T M q'")
    V = sum(
        p[k] * (e**2 / 2 + p[f"kappa{i + 1}"] * e**4 / 4) for i, (k, e) in enumerate(zip(SPRINGS, DEFL, strict=True))
    )
    smooth = dict(zip(DEFL, POS, strict=True))  # no free play: e = q
    for qi, moment_i in zip(POS, spring_moments(), strict=True):
        if sp.expand(V.subs(smooth).diff(qi) - moment_i.subs(smooth)) != 0:
            raise AssertionError("the spring moments are not dV/dq")
    plunge = tuple(cancel_terms(nondim(z) / (l1s * w0)) for z in plunge_dim)
    pitch = tuple(cancel_terms(nondim(z) / (l1s * w0)) for z in pitch_dim)
    alpha = tuple(POS[2 + i] - p["sigma"] * (plunge[i] - W_) / U_ for i in range(2))
    return Derivation(M, sp.Matrix(f), T_nd, V, plunge, pitch, alpha, residual_m)  # type: ignore[arg-type]


def spring_moments() -> list[sp.Expr]:
    """``dV/dq = k (e + kappa e^3)`` of each spring, ``e`` its deflection (nondimensional)."""
    return [P[k] * (e + P[f"kappa{i + 1}"] * e**3) for i, (k, e) in enumerate(zip(SPRINGS, DEFL, strict=True))]


def lift_laws() -> dict[str, tuple[sp.Expr, sp.Expr]]:
    """``u^2 f(alpha_i)`` of each lift curve, written without a division by ``u``.

    Linear: ``u^2 alpha = u (u theta - sigma (z' - w))``; stall:
    ``u^2 alpha_s tanh(alpha/alpha_s)`` with ``1/u`` written as ``ru`` (0 at ``u = 0``, where
    the factor ``u^2`` makes the lift zero, its limit, since ``|tanh| <= 1``).
    """
    d = derive()
    lin = tuple(sp.expand(U_**2 * al) for al in d.alpha)
    stall = tuple(U_**2 * P["alpha_s"] * sp.tanh(stall_argument(al)) for al in d.alpha)
    return {"linear": lin, "stall": stall}  # type: ignore[dict-item]


def stall_argument(alpha: sp.Expr) -> sp.Expr:
    """``alpha / alpha_s`` with ``1/u`` as ``ru``."""
    return sp.expand(alpha.subs(1 / U_, RU) / P["alpha_s"])


# ----------------------------------------------------------------------------------------------
# Code generation
# ----------------------------------------------------------------------------------------------


class _Printer(PythonCodePrinter):
    """Plain arithmetic; functions by bare names (bound to math or numpy in each entry point)."""

    _kf = {"sin": "sin", "cos": "cos", "tanh": "tanh", "sqrt": "sqrt"}

    def _print_Function(self, expr: sp.Expr) -> str:  # sin, cos, tanh
        name = type(expr).__name__
        if name in self._kf:
            return f"{name}({', '.join(self._print(a) for a in expr.args)})"
        raise ValueError(f"no code for the function {name}")

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        base, ex = expr.as_base_exp()
        b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Pow"])
        if ex == sp.Rational(1, 2):
            return f"sqrt({self._print(base)})"
        if ex == -sp.Rational(1, 2):
            return f"1.0/sqrt({self._print(base)})"
        if ex.is_Integer and 2 <= int(ex) <= 4:
            return "*".join([b] * int(ex))
        if ex == -1:
            return f"1.0/{b}"
        if ex.is_Integer and -4 <= int(ex) <= -2:
            return "1.0/(" + "*".join([b] * -int(ex)) + ")"
        return super()._print_Pow(expr, rational=rational)

    def _print_Rational(self, expr: sp.Rational) -> str:
        return repr(float(expr))

    def _print_Integer(self, expr: sp.Integer) -> str:
        return f"{int(expr)}.0" if abs(int(expr)) > 1 else str(int(expr))

    def _print_Max(self, expr: sp.Expr) -> str:
        a, b = expr.args
        return f"maximum({self._print(a)}, {self._print(b)})"

    def _print_Min(self, expr: sp.Expr) -> str:
        a, b = expr.args
        return f"minimum({self._print(a)}, {self._print(b)})"


_PRINTER = _Printer({"fully_qualified_modules": False})


def _code(expr: sp.Expr) -> str:
    return _PRINTER.doprint(expr)


def _wrap(line: str, indent: str, width: int = 118) -> list[str]:
    """Break a long ``name = expression`` inside parentheses at spaces."""
    if len(indent) + len(line) <= width:
        return [indent + line]
    name, expr = line.split(" = ", 1)
    out, cur = [], indent + name + " = ("
    for tok in expr.split(" "):
        if len(cur) + 1 + len(tok) > width:
            out.append(cur)
            cur = indent + "    " + tok
        else:
            cur = cur + ("" if cur.endswith("(") else " ") + tok
    out.append(cur + ")")
    return out


class _Constants:
    """Parameter-only coefficients collected into numbered constants ``K[i]``."""

    def __init__(self) -> None:
        self.exprs: list[sp.Expr] = []
        self.index: dict[sp.Expr, sp.Symbol] = {}

    def value(self, sym: sp.Symbol) -> sp.Expr:
        """The parameter expression behind a constant symbol (or a parameter itself)."""
        if sym in P.values():
            return sym
        return self.exprs[int(sym.name[1:])]

    def symbol(self, coeff: sp.Expr) -> sp.Expr:
        """A constant symbol for ``coeff`` (numbers stay numbers; a sign stays outside)."""
        coeff = sp.factor(coeff)
        if coeff.is_Number:
            return coeff
        sign = 1
        if coeff.could_extract_minus_sign():
            coeff, sign = -coeff, -1
        if coeff in P.values():
            return sign * coeff
        if coeff not in self.index:
            self.index[coeff] = _sym(f"K{len(self.exprs)}")
            self.exprs.append(coeff)
        return sign * self.index[coeff]

    def fold(self, expr: sp.Expr, gens: list[sp.Symbol]) -> sp.Expr:
        """``expr`` as a polynomial in the state-dependent ``gens`` with constant coefficients."""
        expr = sp.expand(expr)
        present = [g for g in gens if expr.has(g)]
        if not present:
            return self.symbol(expr)
        poly = sp.Poly(expr, *present)
        terms = []
        for monom, coeff in poly.terms():
            mono = sp.Mul(*(g**k for g, k in zip(present, monom, strict=True)))
            terms.append(self.symbol(coeff) * mono)
        return sp.Add(*terms)


Stage = list[tuple[sp.Symbol, sp.Expr]]


@dataclass
class _Generated:
    """The printed pieces: constants, then the stages of a function body in order."""

    constants: list[sp.Expr]
    trig: Stage  # sines, cosines, cos and sin of phi1 - phi2
    deflection: dict[bool, Stage]  # keyed by freeplay
    spring: dict[bool, Stage]  # keyed by cubic
    plunge: Stage
    lift: dict[bool, Stage]  # keyed by stall
    core: Stage  # normals, mass matrix, forces, LDL solve
    outputs: list[sp.Expr]  # q'' in the order of DOF
    energy: Stage
    energy_out: list[sp.Expr]  # T, V
    lag_plunge: Stage  # unsteady: z_i' at the downwash point (bending and pitch)
    lag_lift: dict[bool, Stage]  # unsteady: the quasi-steady lift LAMQ, keyed by stall
    lag: Stage  # unsteady: the lag states' derivatives and the lift LAM that loads the structure


def _trig_symbols(expr: sp.Expr) -> sp.Expr:
    """sin/cos of the angles and of ``phi1 - phi2`` -> the precomputed symbols; no trig left."""
    d12 = POS[0] - POS[1]
    expr = expr.subs({sp.cos(d12): C12, sp.sin(d12): S12, sp.sin(-d12): -S12})
    sub = {}
    for qi, s, c in zip(POS, SIN, COS, strict=True):
        sub[sp.sin(qi)] = s
        sub[sp.cos(qi)] = c
    expr = expr.subs(sub)
    if expr.atoms(sp.sin, sp.cos):
        raise AssertionError(f"trigonometric functions left: {expr.atoms(sp.sin, sp.cos)}")
    return expr


def _ldl_solve(
    Msym: sp.Matrix, fsym: list[sp.Symbol], K: _Constants, gens: list[sp.Symbol]
) -> tuple[Stage, list[sp.Expr]]:
    """Assignments solving ``M acc = f`` by an LDL^T factorization of the symbolic ``M``, and ``acc``.

    The order ``(theta1, theta2, phi1, phi2)`` puts the two constant torsion pivots first
    (``M[theta1, theta2] = 0``), so that the factorization needs two divisions per call.
    Structural zeros of ``M`` are kept out; constant entries of ``L`` and ``1/D`` are folded
    into the constants.
    """
    order = [2, 3, 0, 1]
    A = Msym.extract(order, order)
    b = [fsym[i] for i in order]
    n = len(order)
    out: Stage = []
    constant_symbols = set(K.index.values())

    def assign(name: str, expr: sp.Expr) -> sp.Expr:
        if expr == 0 or expr.is_Number or expr.is_Symbol:  # nothing to compute
            return expr
        if not expr.has(*gens, *(s_ for s_, _ in out), *fsym, *(Msym.free_symbols - constant_symbols)):
            return K.fold(expr.subs({v: k for k, v in K.index.items()}), gens)
        sym = _sym(name)
        out.append((sym, expr))
        return sym

    Lm = sp.zeros(n, n)
    Dinv = [sp.S.Zero] * n
    Dv = [sp.S.Zero] * n
    for j in range(n):
        dj = A[j, j] - sum((Lm[j, k] ** 2 * Dv[k] for k in range(j)), sp.S.Zero)
        Dv[j] = assign(f"D{j}", dj)
        Dinv[j] = assign(f"iD{j}", 1 / Dv[j])
        for i in range(j + 1, n):
            lij = (A[i, j] - sum((Lm[i, k] * Lm[j, k] * Dv[k] for k in range(j)), sp.S.Zero)) * Dinv[j]
            Lm[i, j] = assign(f"L{i}{j}", lij)
    z = [sp.S.Zero] * n
    for i in range(n):  # forward: L z = b
        z[i] = assign(f"z{i}", b[i] - sum((Lm[i, k] * z[k] for k in range(i)), sp.S.Zero))
    y = [assign(f"y{i}", z[i] * Dinv[i]) for i in range(n)]  # D y = z
    acc = [sp.S.Zero] * n
    for i in reversed(range(n)):  # back: L^T acc = y
        acc[i] = y[i] - sum((Lm[k, i] * acc[k] for k in range(i + 1, n)), sp.S.Zero)
        acc[i] = assign(f"acc{order[i] + 1}", acc[i])
    result = [sp.S.Zero] * n
    for k, i in enumerate(order):
        result[i] = acc[k]
    return out, result


def _assemble() -> _Generated:
    """Fold the derivation into constants and stages, with common-subexpression elimination."""
    d = derive()
    K = _Constants()
    gens = [*POS, *SIN, *COS, C12, S12, *VEL, *DEFL, *SPRING, *PLUNGE, *LAM, *NU, *LIFT, *TAU, W_, U_, RU]

    # The normals' normalizations as NU, then the lift times it as LIFT.
    nu_sub = {}
    for i, (th, ph) in enumerate(((POS[2], POS[0]), (POS[3], POS[1]))):
        nu_sub[1 / sp.sqrt(1 - sp.sin(th) ** 2 * sp.sin(ph) ** 2)] = NU[i]
        nu_sub[sp.sqrt(1 - sp.sin(th) ** 2 * sp.sin(ph) ** 2)] = 1 / NU[i]
    f = []
    for fi in d.f:
        fi = _trig_symbols(sp.expand(fi).subs(nu_sub))
        fi = sp.expand(fi).subs({LAM[0] * NU[0]: LIFT[0], LAM[1] * NU[1]: LIFT[1]})
        if fi.has(*LAM, *NU, *POS):
            raise AssertionError(f"the generalized forces are not in lam_i nu_i and sin/cos: {fi}")
        f.append(K.fold(fi, gens))
    M = d.M.applyfunc(_trig_symbols)

    # Mass-matrix entries: constants, or symbols m_ij computed per call.
    Msym = sp.zeros(4, 4)
    mentries = []
    for i in range(4):
        for j in range(i, 4):
            e = M[i, j]
            if e == 0:
                continue
            if not e.has(*gens):
                Msym[i, j] = Msym[j, i] = K.symbol(e)
            else:
                sym = _sym(f"m{i + 1}{j + 1}")
                mentries.append((sym, K.fold(e, gens)))
                Msym[i, j] = Msym[j, i] = sym
    fsym = [_sym(f"f{i + 1}") for i in range(4)]
    core_in = [*mentries, *zip(fsym, f, strict=True)]
    rep, red = sp.cse([e for _, e in core_in], symbols=sp.numbered_symbols("cse"), optimizations="basic")
    nu_stage = [
        (NU[0], 1 / sp.sqrt(1 - SIN[2] ** 2 * SIN[0] ** 2)),
        (NU[1], 1 / sp.sqrt(1 - SIN[3] ** 2 * SIN[1] ** 2)),
        (LIFT[0], LAM[0] * NU[0]),
        (LIFT[1], LAM[1] * NU[1]),
    ]
    core = [*nu_stage, *rep, *((sym, e) for (sym, _), e in zip(core_in, red, strict=True))]
    solve, outputs = _ldl_solve(Msym, fsym, K, gens)
    core += solve

    trig = [(s_, sp.sin(qi)) for s_, qi in zip(SIN, POS, strict=True)]
    trig += [(c, sp.cos(qi)) for c, qi in zip(COS, POS, strict=True)]
    trig += [(C12, COS[0] * COS[1] + SIN[0] * SIN[1]), (S12, SIN[0] * COS[1] - COS[0] * SIN[1])]
    deflection = {
        False: list(zip(DEFL, POS, strict=True)),
        True: [
            (e, qi - sp.Min(sp.Max(qi, -P[f"delta{i + 1}"]), P[f"delta{i + 1}"]))
            for i, (e, qi) in enumerate(zip(DEFL, POS, strict=True))
        ],
    }
    spring = {
        False: [(sm, P[k] * e) for sm, k, e in zip(SPRING, SPRINGS, DEFL, strict=True)],
        True: [
            (sm, e * (P[k] + K.symbol(P[k] * P[f"kappa{i + 1}"]) * e**2))
            for i, (sm, k, e) in enumerate(zip(SPRING, SPRINGS, DEFL, strict=True))
        ],
    }
    # Lift: u^2 f(alpha), alpha = theta - sigma (z' - w)/u, written without dividing by u (ru = 1/u or 0).
    plunge = [(zd, K.fold(_trig_symbols(z), gens)) for zd, z in zip(PLUNGE, d.plunge, strict=True)]
    sig, a_s = P["sigma"], P["alpha_s"]
    lift = {
        False: [(lam, U_ * (U_ * POS[2 + i] - sig * (PLUNGE[i] - W_))) for i, lam in enumerate(LAM)],
        True: [
            (lam, U_ * U_ * a_s * sp.tanh(K.symbol(1 / a_s) * (POS[2 + i] - sig * (PLUNGE[i] - W_) * RU)))
            for i, lam in enumerate(LAM)
        ],
    }
    # the printed lift laws are lift_laws(): u^2 f(alpha) with the derivation's alpha
    for stall, name in ((False, "linear"), (True, "stall")):
        for i in range(2):
            printed = lift[stall][i][1].subs(PLUNGE[i], d.plunge[i]).subs({v: k for k, v in K.index.items()})
            if sp.simplify(printed - lift_laws()[name][i]) != 0:
                raise AssertionError(f"the printed {name} lift law differs from the derivation")

    # Energy: T = 1/2 q'^T M(q) q' (4), V (6) with the spring law.
    T_expr = K.fold(_trig_symbols(d.T), gens)
    V_expr = K.fold(d.V, gens)
    erep, ered = sp.cse([T_expr, V_expr], symbols=sp.numbered_symbols("ecse"), optimizations="basic")

    # Unsteady lift (after every other constant, so that their numbers stay): the quasi-steady lift of the
    # downwash point as LAMQ, its two lags per plate, and the lift LAM of Wagner's function in Jones' form.
    lag_plunge = [
        (zd, K.fold(_trig_symbols(z + zp), gens)) for zd, z, zp in zip(PLUNGE, d.plunge, d.pitch, strict=True)
    ]
    lag_lift = {st: [(lq, e) for lq, (_, e) in zip(LAMQ, lift[st], strict=True)] for st in (False, True)}
    A1, A2 = P["lag_A1"], P["lag_A2"]
    psi0 = K.symbol(1 - A1 - A2)  # phi(0)
    rates = [K.symbol(2 * P[f"lag_b{j + 1}"] / (P["a"] + P["b"])) for j in range(2)]  # ds/dtau per unit u
    lag: Stage = []
    for i in range(2):
        for j in range(2):
            lag.append((DLAG[2 * i + j], rates[j] * (LAMQ[i] - U_ * LAG[2 * i + j])))
    for i in range(2):
        lag.append((LAM[i], psi0 * LAMQ[i] + U_ * (A1 * LAG[2 * i] + A2 * LAG[2 * i + 1])))
    return _Generated(
        K.exprs,
        trig,
        deflection,
        spring,
        plunge,
        lift,
        core,
        outputs,
        list(erep),
        list(ered),
        lag_plunge,
        lag_lift,
        lag,
    )


def _assignments(stage: Stage, indent: str, needed: set[sp.Symbol] | None = None) -> list[str]:
    lines = []
    for s_, e in stage:
        if needed is None or s_ in needed:
            lines += _wrap(f"{_code(s_)} = {_code(e)}", indent)
    return lines


def _branch(flag: str, stages: dict[bool, Stage], indent: str) -> list[str]:
    return [
        f"{indent}if {flag}:",
        *_assignments(stages[True], indent + "    "),
        f"{indent}else:",
        *_assignments(stages[False], indent + "    "),
    ]


def _body(g: _Generated, indent: str, *, energy: bool = False, unsteady: bool = False) -> list[str]:
    """The printed statements of the rhs (or of the energy), in ``indent``; ``unsteady``: with the lag states."""
    if energy:
        later = [e for _, e in g.energy] + g.energy_out
    else:
        later = [e for _, e in g.core] + [e for _, e in g.plunge] + [e for st in g.lift.values() for _, e in st]
        later += [e for _, e in g.lag_plunge] if unsteady else []
    needed = set().union(*(e.free_symbols for e in later))
    for s_, e in reversed(g.trig):  # c_12 and s_12 need the sines and cosines
        if s_ in needed:
            needed |= e.free_symbols
    lines = _assignments(g.trig, indent, needed)
    lines += _branch("freeplay", g.deflection, indent)
    if energy:
        lines += _assignments(g.energy, indent)
        lines += _wrap(f"T = {_code(g.energy_out[0])}", indent) + _wrap(f"V = {_code(g.energy_out[1])}", indent)
        return lines
    lines += _branch("cubic", g.spring, indent)
    if unsteady:
        lines += _assignments(g.lag_plunge, indent)
        lines += _branch("stall", g.lag_lift, indent)
        lines += _assignments(g.lag, indent)
    else:
        lines += _assignments(g.plunge, indent)
        lines += _branch("stall", g.lift, indent)
    lines += _assignments(g.core, indent)
    return lines


_FLAGS = ["stall", "freeplay", "cubic"]
_STATE = [_code(s) for s in [*POS, *VEL]]
_STATE_UNSTEADY = [*_STATE, *(_code(s) for s in LAG)]
_TORQUE = [_code(s) for s in TAU]
_MATH = "sin=math.sin, cos=math.cos, sqrt=math.sqrt, tanh=math.tanh, maximum=max, minimum=min"
_NUMPY = "sin=np.sin, cos=np.cos, sqrt=np.sqrt, tanh=np.tanh, maximum=np.maximum, minimum=np.minimum"


def _tuple_lines(names: list[str], head: str, tail: str, width: int = 118, hang: int = 4) -> list[str]:
    """``head name0, name1, ..., tail`` broken into lines of at most ``width`` characters."""
    indent = " " * (len(head) - len(head.lstrip()) + hang)
    out, cur = [], head
    for nm in names:
        tok = nm + ","
        if len(cur) + 1 + len(tok) > width:
            out.append(cur.rstrip())
            cur = indent + tok
        else:
            cur = cur + ("" if cur.endswith("(") else " ") + tok
    out.append(cur + tail)
    return out


def _used(lines: list[str], names: list[str]) -> list[str]:
    """The ``names`` that occur as words in ``lines``, in their order."""
    import re

    words = set(re.findall(r"[A-Za-z_][A-Za-z_0-9]*", "\n".join(lines)))
    return [n for n in names if n in words]


def _unpacked(g: _Generated, k_rhs: list[str], *, unsteady: bool) -> tuple[list[str], dict[int, str]]:
    """The names that unpack ``K`` in a function of this variant (``_k`` for an entry its body does not use)
    and the used ones by their index in ``K``."""
    used = set(_used(_body(g, "", unsteady=unsteady), k_rhs))
    return [n if n in used else "_k" for n in k_rhs], {j: n for j, n in enumerate(k_rhs) if n in used}


def _def(name: str, args: list[str], bind: str, doc: str) -> list[str]:
    """A ``def`` line (wrapped) with ``bind`` as default arguments, and its docstring."""
    lines = _tuple_lines([*args, *(bind.split(", ") if bind else [])], f"def {name}(", "):", hang=8)
    lines[-1] = lines[-1].replace(",):", "):")
    return [*lines, f'    """{doc}"""']


def generate_source() -> str:
    """The text of ``flutter_env/_nonlinear_generated.py``."""
    g = _assemble()
    every = [f"K{i}" for i in range(len(g.constants))] + list(PARAMS)
    rhs_body = _body(g, "    ")
    energy_body = _body(g, "    ", energy=True)
    energy_ret = "    return T, V"
    k_rhs = _used(rhs_body, every)
    k_rhs += [n for n in _used(_body(g, "    ", unsteady=True), every) if n not in k_rhs]  # (the lags' last)
    k_energy = _used([*energy_body, energy_ret], every)
    derivs = [_code(v) for v in [*VEL, *g.outputs]]
    derivs_unsteady = [*derivs, *(_code(v) for v in DLAG)]

    L: list[str] = [
        '"""Generated by scripts/derive_nonlinear.py from its sympy derivation: do not edit.',
        "",
        "The unlinearized equations of motion ``M(q) q'' = f(q, q', tau, w, u)`` of the two-plate wing",
        "(Langthjem & Sugiyama 2011, eqs. (1)-(10) and (15), no linearization) as the state derivative",
        "``x' = [q', q'']`` of ``x = [phi1, phi2, theta1, theta2, phi1', phi2', theta1', theta2']``",
        "(nondimensional). Use it through :mod:`flutter_env.nonlinear`; the script documents the derivation.",
        "",
        "``constants`` (once per wing, floats or arrays of one shape) gives the tuples ``K`` of the rhs and",
        "of the energy. The same printed body serves ``rhs_scalar``, ``rk4_scalar``, ``energy_scalar``",
        "(floats, ``math`` functions bound as locals) and ``rhs_batch``, ``rk4_batch``, ``energy_batch``",
        "(numpy arrays with a leading batch axis).",
        "",
        'The functions ending in ``_unsteady`` are those of the unsteady lift (``aero="unsteady"``): the',
        "state ``x = [q, q', zeta1_1, zeta1_2, zeta2_1, zeta2_2]`` (12) with the lag states of Wagner's",
        "function; ``rhs_scalar``, ``rhs_batch`` and ``rk4_batch`` take ``unsteady=True`` for them.",
        '"""',
        "",
        "import math",
        "",
        "import numpy as np",
        "",
        f"SYMPY_VERSION = {sp.__version__!r}",
        "#: The parameters of :func:`constants`, in order.",
        *_tuple_lines([repr(n) for n in PARAMS], "PARAMS = (", ")"),
        "",
        "",
        *_def(
            "constants",
            list(PARAMS),
            "",
            "The constant tuples ``(K_rhs, K_energy)`` of one wing (floats) or of a batch (arrays).",
        ),
    ]
    for i, e in enumerate(g.constants):
        L += _wrap(f"K{i} = {_code(e)}", "    ")
    L += _tuple_lines(k_rhs, "    K_rhs = (", ")")
    L += _tuple_lines(k_energy, "    K_energy = (", ")")
    L += ["    return K_rhs, K_energy", "", ""]

    for kind, bind, what in (("scalar", _MATH, "floats"), ("components", _NUMPY, "arrays")):
        L += _rhs_function(g, f"_rhs_{kind}", bind, what, k_rhs, derivs, unsteady=False)
        L += _def(
            f"_energy_{kind}",
            [*_STATE, "K", "freeplay"],
            bind,
            f"Kinetic energy (4) and potential (6) ``(T, V)``, nondimensional, over {what}.",
        )
        L += _tuple_lines(k_energy, "    (", ") = K")
        L += energy_body
        L += [energy_ret, "", ""]
    L += _rk4_scalar(g, "rk4_scalar", k_rhs, derivs, unsteady=False)
    L += _rk4_columns(g, "make_rk4_columns", k_rhs, derivs, unsteady=False)
    L += _lawson_columns(g, "make_lawson_columns", k_rhs, derivs, unsteady=False)
    # the same for the unsteady lift: 12 states
    for kind, bind, what in (("scalar", _MATH, "floats"), ("components", _NUMPY, "arrays")):
        L += _rhs_function(g, f"_rhs_{kind}_unsteady", bind, what, k_rhs, derivs_unsteady, unsteady=True)
    L += _rk4_scalar(g, "rk4_scalar_unsteady", k_rhs, derivs_unsteady, unsteady=True)
    L += _rk4_columns(g, "make_rk4_columns_unsteady", k_rhs, derivs_unsteady, unsteady=True)
    L += _lawson_columns(g, "make_lawson_columns_unsteady", k_rhs, derivs_unsteady, unsteady=True)
    L.append(_TEMPLATE_API)
    return "\n".join(L).rstrip() + "\n"


def _rhs_function(
    g: _Generated, name: str, bind: str, what: str, k_rhs: list[str], derivs: list[str], *, unsteady: bool
) -> list[str]:
    """``name(*state, *tau, w, u, ru, K, stall, freeplay, cubic)``: the state derivative as a tuple."""
    state = _STATE_UNSTEADY if unsteady else _STATE
    extra = ", with the lag states of the unsteady lift" if unsteady else ""
    L = _def(
        name,
        [*state, *_TORQUE, "w", "u", "ru", "K", *_FLAGS],
        bind,
        f"x' = [q', M(q)^-1 f] of Lagrange's equations (8){extra}, over {what}.",
    )
    L += _tuple_lines(_unpacked(g, k_rhs, unsteady=unsteady)[0], "    (", ") = K")
    L += _body(g, "    ", unsteady=unsteady)
    L += _tuple_lines(derivs, "    return (", ")")
    return [*L, "", ""]


def _rk4_scalar(g: _Generated, name: str, k_rhs: list[str], derivs: list[str], *, unsteady: bool) -> list[str]:
    """RK4 over floats with the body inlined four times (no calls, no tuples inside a step)."""
    state = _STATE_UNSTEADY if unsteady else _STATE
    nx = len(state)
    L = _def(
        name,
        ["x", "tau", "w", "u", "ru", "K", *_FLAGS, "h", "n"],
        _MATH,
        f"``n`` classical RK4 steps of length ``h`` of one wing, ``tau`` and ``w`` held; {nx} floats.",
    )
    L += _tuple_lines(_unpacked(g, k_rhs, unsteady=unsteady)[0], "    (", ") = K")
    L += [f"    {', '.join(_TORQUE)} = tau"]
    L += _tuple_lines([f"S{i}" for i in range(nx)], "    (", ") = x")
    L += ["    h2 = 0.5 * h", "    h6 = h / 6.0", "    for _ in range(n):"]
    for stage, (coef, prev) in enumerate(((None, None), ("h2", 1), ("h2", 2), ("h", 3)), start=1):
        if prev is None:  # plain assignments: cheaper than packing and unpacking a tuple
            L += [f"        {state[i]} = S{i}" for i in range(nx)]
        else:
            L += [f"        {state[i]} = S{i} + {coef} * k{prev}_{i}" for i in range(nx)]
        L += _body(g, "        ", unsteady=unsteady)
        L += [f"        k{stage}_{i} = {derivs[i]}" for i in range(nx)]
    L += [f"        S{i} += h6 * (k1_{i} + 2.0 * (k2_{i} + k3_{i}) + k4_{i})" for i in range(nx)]
    L += _tuple_lines([f"S{i}" for i in range(nx)], "    return (", ")")
    return [*L, "", ""]


def _rk4_columns(g: _Generated, name: str, k_rhs: list[str], derivs: list[str], *, unsteady: bool) -> list[str]:
    """The RK4 over the columns of arrays (one wing per column, the innermost loop over wings so that a
    compiler can vectorize it), in a closure over the flags and the functions, for numba:
    flutter_env.nonlinear compiles it. With math's functions it is plain Python, the same floats."""
    state = _STATE_UNSTEADY if unsteady else _STATE
    nx = len(state)
    scalar = "rk4_scalar_unsteady" if unsteady else "rk4_scalar"
    L = _def(
        name,
        [*_FLAGS, "per_wing", *(b.split("=")[0] for b in _MATH.split(", "))],
        "",
        "``rk4_columns(X, TAU, W, U, RU, K, h, n, out)`` for these flags and functions (see its docstring).",
    )
    L += [
        "    " + line
        for line in _def(
            "rk4_columns",
            ["X", "TAU", "W", "U", "RU", "K", "h", "n", "out"],
            "",
            f"``n`` RK4 steps of length ``h`` of each column of ``X`` ``({nx}, N)`` into ``out`` ``({nx}, N)``.\n\n"
            "        ``TAU`` ``(4, N)``; ``W``, ``U``, ``RU`` ``(N,)``; ``K`` the tuple ``K`` of all wings, or with\n"
            f"        ``per_wing`` an array ``(len(K), N)`` of each wing's entries. The body of ``{scalar}``:\n"
            "        with ``math``'s functions, the same floats. The loop over wings is the innermost one\n"
            "        (vectorizable when the functions are).\n        ",
        )
    ]
    L += ["        h2 = 0.5 * h", "        h6 = h / 6.0", "        out[:, :] = X"]
    names, used = _unpacked(g, k_rhs, unsteady=unsteady)
    L += ["        if not per_wing:", *_tuple_lines(names, "            (", ") = K")]
    L += ["        for _ in range(n):", "            for r in range(X.shape[1]):"]
    ind = "                "
    L += [f"{ind}if per_wing:", *[f"{ind}    {name} = K[{j}, r]" for j, name in used.items()]]
    L += [f"{ind}w = W[r]", f"{ind}u = U[r]", f"{ind}ru = RU[r]"]
    L += [f"{ind}{t} = TAU[{i}, r]" for i, t in enumerate(_TORQUE)]
    L += [f"{ind}S{i} = out[{i}, r]" for i in range(nx)]
    for stage, (coef, prev) in enumerate(((None, None), ("h2", 1), ("h2", 2), ("h", 3)), start=1):
        if prev is None:
            L += [f"{ind}{state[i]} = S{i}" for i in range(nx)]
        else:
            L += [f"{ind}{state[i]} = S{i} + {coef} * k{prev}_{i}" for i in range(nx)]
        L += _body(g, ind, unsteady=unsteady)
        L += [f"{ind}k{stage}_{i} = {derivs[i]}" for i in range(nx)]
    L += [f"{ind}out[{i}, r] = S{i} + h6 * (k1_{i} + 2.0 * (k2_{i} + k3_{i}) + k4_{i})" for i in range(nx)]
    L += ["", "    return rk4_columns", "", ""]
    return L


def _lawson_columns(g: _Generated, name: str, k_rhs: list[str], derivs: list[str], *, unsteady: bool) -> list[str]:
    """``make_lawson_columns``: the exponential (Lawson) RK4 over the columns, with the body inlined four
    times. The linear part ``x' = A x + B tau + G w`` of the equations is advanced exactly by the
    half-step flow ``x -> E x + P [tau; w]`` (``E = e^(A h/2)``, ``P`` its zero-order hold of ``[B, G]``)
    and RK4 integrates only the remainder ``N(x) = f(x) - A x - B tau - G w``. The first-order form's
    rows ``x_i' = x_(i+4)`` are linear (``A``'s top rows ``[0, I]``, no input), so ``N``'s top half is
    zero and only its bottom rows (``4..7`` of ``A`` and ``[B, G]``; ``4..11`` with the lag states of
    ``unsteady``, whose rows are linear in the quasi-steady lift, not in the state) are computed."""
    state = _STATE_UNSTEADY if unsteady else _STATE
    nx = len(state)
    rng8, rng4 = range(nx), range(nx - 4)
    acc = derivs[4:]
    inputs = [*_TORQUE, "w"]

    shapes = {"E": (nx, nx), "P": (nx, 5), "A": (nx - 4, nx), "BG": (nx - 4, 5)}
    entries = [(M, i, j) for M, (m, n) in shapes.items() for i in range(m) for j in range(n)]

    def entry(M: str, i: int, j: int) -> str:  # a matrix entry as a local (read once, as K's)
        return f"{M.lower()}{i}_{j}"

    def row(M: str, i: int, names: list[str], cols: range | None = None) -> str:
        cols = range(len(names)) if cols is None else cols
        return " + ".join(f"{entry(M, i, j)}*{names[k]}" for k, j in enumerate(cols))

    L = _def(
        name,
        [*_FLAGS, "per_wing", "own", *(b.split("=")[0] for b in _MATH.split(", "))],
        "",
        "``lawson_columns(X, TAU, W, U, RU, K, E, P, A, BG, h, n, out)`` for these flags and functions.",
    )
    L += [
        "    " + line
        for line in _def(
            "lawson_columns",
            ["X", "TAU", "W", "U", "RU", "K", "E", "P", "A", "BG", "h", "n", "out"],
            "",
            f"``n`` exponential RK4 steps (Lawson) of length ``h`` of each column of ``X`` ``({nx}, N)``\n"
            f"        into ``out``. ``TAU``, ``W``, ``U``, ``RU``, ``K`` as in ``rk4_columns``; ``E``\n"
            f"        ``({nx}, {nx}, M)`` = ``e^(A h/2)``, ``P`` ``({nx}, 5, M)`` its zero-order hold of ``[B, G]``,\n"
            f"        ``A`` ``({nx - 4}, {nx}, M)`` and ``BG`` ``({nx - 4}, 5, M)`` the bottom rows of ``A`` and\n"
            "        ``[B, G]`` of the linearization at rest: ``M = N`` with ``own`` (each wing's), else 1.\n"
            "        Exact for the linear equations.\n        ",
        )
    ]
    ind = "                "
    L += ["        h2 = 0.5 * h", "        h6 = h / 6.0", "        out[:, :] = X"]
    names, used = _unpacked(g, k_rhs, unsteady=unsteady)
    L += ["        if not per_wing:", *_tuple_lines(names, "            (", ") = K")]
    L += ["        if not own:", *[f"            {entry(M, i, j)} = {M}[{i}, {j}, 0]" for M, i, j in entries]]
    L += ["        for _ in range(n):", "            for r in range(X.shape[1]):"]
    L += [f"{ind}if per_wing:", *[f"{ind}    {name} = K[{j}, r]" for j, name in used.items()]]
    L += [f"{ind}if own:", *[f"{ind}    {entry(M, i, j)} = {M}[{i}, {j}, r]" for M, i, j in entries]]
    L += [f"{ind}w = W[r]", f"{ind}u = U[r]", f"{ind}ru = RU[r]"]
    L += [f"{ind}{t} = TAU[{i}, r]" for i, t in enumerate(_TORQUE)]
    L += [f"{ind}S{i} = out[{i}, r]" for i in rng8]
    # the inputs' part: c = [B, G] [tau; w] (bottom rows) and the half-step flow's P [tau; w]
    L += _wrap_all([f"{ind}lw_c{i} = {row('BG', i, inputs)}" for i in rng4])
    L += _wrap_all([f"{ind}lw_p{i} = {row('P', i, inputs)}" for i in rng8])

    def remainder(stage: int) -> list[str]:
        out = list(_body(g, ind, unsteady=unsteady))
        out += [f"{ind}n{stage}_{i} = {acc[i]} - ({row('A', i, state)}) - lw_c{i}" for i in rng4]
        return _wrap_all(out)

    # stage 1 at x: k1 = N(x); the half-step flows of x and of k1
    L += [f"{ind}{state[i]} = S{i}" for i in rng8]
    L += remainder(1)
    L += _wrap_all([f"{ind}lw_x{i} = {row('E', i, [f'S{j}' for j in rng8])} + lw_p{i}" for i in rng8])
    L += _wrap_all([f"{ind}lw_k{i} = {row('E', i, [f'n1_{j}' for j in rng4], range(4, nx))}" for i in rng8])
    # stage 2 at E x + h/2 E k1, stage 3 at E x + h/2 k2
    L += [f"{ind}{state[i]} = lw_x{i} + h2 * lw_k{i}" for i in rng8]
    L += remainder(2)
    L += [f"{ind}{state[i]} = lw_x{i}" + (f" + h2 * n2_{i - 4}" if i >= 4 else "") for i in rng8]
    L += remainder(3)
    # stage 4 at E (E x + h k3)
    L += [f"{ind}lw_y{i} = lw_x{i}" + (f" + h * n3_{i - 4}" if i >= 4 else "") for i in rng8]
    L += _wrap_all([f"{ind}{state[i]} = {row('E', i, [f'lw_y{j}' for j in rng8])} + lw_p{i}" for i in rng8])
    L += remainder(4)
    # x_next = E (E x + h/6 (E k1 + 2 (k2 + k3))) + h/6 k4
    L += [
        f"{ind}lw_y{i} = lw_x{i} + h6 * (lw_k{i}" + (f" + 2.0 * (n2_{i - 4} + n3_{i - 4})" if i >= 4 else "") + ")"
        for i in rng8
    ]
    L += _wrap_all(
        [
            f"{ind}out[{i}, r] = {row('E', i, [f'lw_y{j}' for j in rng8])} + lw_p{i}"
            + (f" + h6 * n4_{i - 4}" if i >= 4 else "")
            for i in rng8
        ]
    )
    L += ["", "    return lawson_columns", "", ""]
    return L


def _wrap_all(lines: list[str]) -> list[str]:
    """Each of ``lines`` (an indented statement) wrapped to the module's width."""
    out: list[str] = []
    for line in lines:
        indent = line[: len(line) - len(line.lstrip())]
        out += _wrap(line.lstrip(), indent) if len(line) > 118 else [line]
    return out


_TEMPLATE_API = '''# sin and cos for the compiled RK4 (flutter_env.nonlinear): fdlibm's kernel polynomials (k_sin.c,
# k_cos.c, error below one unit in the last place on [-pi/4, pi/4]) after a three-part Cody-Waite
# reduction by pi/2 (exact products for |q| < 2**20, i.e. |x| < 1.6e6), without data-dependent
# branches, so that a loop over wings vectorizes (libm's sin and cos are calls, which do not).
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050650619224932e-11
_PIO2_3 = 2.02226624879595063154e-21
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


def poly_sincos(x):
    """``(sin x, cos x)``: within a few 1e-16 of libm's for ``|x| < 1.6e6`` (``tests/test_nonlinear.py``)."""
    q = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    m = q - 4.0 * np.floor(0.25 * q)  # the quadrant, 0 to 3
    odd = m == 1.0 or m == 3.0
    s_q = c if odd else s
    c_q = s if odd else c
    return (-s_q if m >= 2.0 else s_q), (-c_q if m == 1.0 or m == 2.0 else c_q)


def poly_sin(x):
    """``sin x`` of :func:`poly_sincos`."""
    return poly_sincos(x)[0]


def poly_cos(x):
    """``cos x`` of :func:`poly_sincos`."""
    return poly_sincos(x)[1]


def rhs_scalar(x, tau, w, u, ru, K, stall, freeplay, cubic, unsteady=False):
    """State derivative of one wing: ``x`` 8 floats (12 if ``unsteady``), ``tau`` 4 floats; a tuple like ``x``."""
    f = _rhs_scalar_unsteady if unsteady else _rhs_scalar
    return f(*x, *tau, w, u, ru, K, stall, freeplay, cubic)


def energy_scalar(x, K, freeplay):
    """``(T, V)`` of one wing, nondimensional."""
    return _energy_scalar(*x, K, freeplay)


def rhs_batch(x, tau, w, u, ru, K, stall, freeplay, cubic, unsteady=False):
    """State derivatives ``(N, 8)`` of ``x`` ``(N, 8)`` (``(N, 12)`` if ``unsteady``) and ``tau`` ``(N, 4)``;
    ``w``, ``u``, ``ru`` and the entries of ``K`` are floats or arrays of shape ``(N,)``."""
    f = _rhs_components_unsteady if unsteady else _rhs_components
    return np.stack(f(*x.T, *tau.T, w, u, ru, K, stall, freeplay, cubic), axis=1)


def rk4_batch(x, tau, w, u, ru, K, stall, freeplay, cubic, h, n, unsteady=False):
    """``n`` classical RK4 steps of length ``h`` of a batch ``x`` ``(N, 8)`` (``(N, 12)`` if ``unsteady``),
    ``tau`` and ``w`` held."""
    f = _rhs_components_unsteady if unsteady else _rhs_components
    xs = list(np.ascontiguousarray(x.T))
    ts = list(np.ascontiguousarray(tau.T))
    h2 = 0.5 * h
    h6 = h / 6.0
    args = (*ts, w, u, ru, K, stall, freeplay, cubic)
    for _ in range(n):
        k1 = f(*xs, *args)
        k2 = f(*[a + h2 * b for a, b in zip(xs, k1, strict=True)], *args)
        k3 = f(*[a + h2 * b for a, b in zip(xs, k2, strict=True)], *args)
        k4 = f(*[a + h * b for a, b in zip(xs, k3, strict=True)], *args)
        xs = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(xs, k1, k2, k3, k4, strict=True)]
    return np.stack(xs, axis=1)


def energy_batch(x, K, freeplay):
    """``(T, V)`` of a batch ``x`` ``(N, 8)``, nondimensional, each of shape ``(N,)``."""
    return _energy_components(*x.T, K, freeplay)
'''


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where to write the module")
    parser.add_argument("--check", action="store_true", help="compare with --out instead of writing")
    args = parser.parse_args(argv)
    text = generate_source()
    if args.check:
        same = args.out.exists() and args.out.read_text() == text
        print(f"{args.out}: {'up to date' if same else 'DIFFERS from the derivation'}")
        return 0 if same else 1
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
