"""The unlinearized model (flutter_env.nonlinear) and its limit cycles (flutter_env.lco).

The equations come from ``scripts/derive_nonlinear.py`` (sympy, no linearization); these
tests hold them to the linear model, to the energy, to an independent integrator and to
themselves (batch against scalar entry point).
"""

from __future__ import annotations

import importlib.util
import json
import math
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from wings import random_params

from flutter_env import _nonlinear_generated
from flutter_env.env import TwoPlateWingEnv
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.lco import QS_HARDENING_LCO, STALL_LCO, cycle_measures, lco_diagram, plot_lco_diagram
from flutter_env.model import state_space
from flutter_env.nonlinear import ERROR_RATE, NonlinearModel, accurate_substeps, fastest_rate
from flutter_env.params import get_preset
from flutter_env.plant.config import EnvConfig

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------
# The linear model is the linearization at rest
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("aero", ["paper", "quasi-steady"])
@pytest.mark.parametrize("seed", range(4))
def test_linearization_at_rest_equals_state_space(aero: str, seed: int) -> None:
    """Complex-step Jacobians of the generated rhs at rest equal A, B, G of eq. (21) to 1e-12,
    for either lift curve and with cubic springs (whose cubes vanish to first order)."""
    rng = np.random.default_rng(seed)
    p = random_params(rng, aero)
    for u in (0.0, float(rng.uniform(0.05, 3))):
        ss = state_space(p, u)
        for lift in ("linear", "stall"):
            model = NonlinearModel(p, lift=lift, stall_angle=0.15, cubic_stiffness={"g1": 3.0, "k2": -1.0})
            lin = model.linearize(u)
            for name in ("A", "B", "G"):
                np.testing.assert_allclose(
                    getattr(lin, name), getattr(ss, name), rtol=1e-12, atol=1e-12, err_msg=f"{name}, lift={lift}, u={u}"
                )


def test_linearization_sees_a_changed_model() -> None:
    """The comparison above can fail: another aero law or a stiffer spring changes A."""
    p = get_preset("fig3", l=1.3, a=0.3, b=0.2)
    A = NonlinearModel(p).linearize(0.7).A
    assert np.abs(A - state_space(p.replace(aero="quasi-steady"), 0.7).A).max() > 1e-3
    assert np.abs(A - state_space(p.replace(g1=0.11), 0.7).A).max() > 1e-3


def test_equations_are_odd() -> None:
    """f(-x, -tau, -w) = -f(x, tau, w): the expansion about rest has no even terms, so the
    first correction to the linear model is cubic (see the small-amplitude test)."""
    rng = np.random.default_rng(1)
    for aero in ("paper", "quasi-steady"):
        model = NonlinearModel(
            get_preset("fig2", aero=aero), lift="stall", cubic_stiffness={"g2": 2.0}, freeplay={"phi1": 0.02}
        )
        x, tau, w = rng.normal(scale=0.3, size=(16, 8)), rng.normal(scale=0.1, size=(16, 4)), rng.normal(size=16)
        np.testing.assert_allclose(model.rhs(-x, -tau, -w, 0.4), -model.rhs(x, tau, w, 0.4), rtol=1e-13, atol=1e-15)


# ----------------------------------------------------------------------------------------------
# Small amplitudes, energy, integrator
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("aero", "u"), [("paper", 0.1), ("quasi-steady", 1.0)])
def test_small_amplitude_limit_error_is_cubic(aero: str, u: float) -> None:
    """Free response from ``A v``: nonlinear (RK4, h = 0.02) against the exact ZOH of the linear model.

    The equations are odd in (x, tau, w) (``test_equations_are_odd``: the kinematics enter
    through sin, cos and the even normalization of the normal; the lift is linear in theta,
    z' and w), so ``x(t; A) = A x1(t) + A^3 x3(t) + O(A^5)``: the difference divided by the
    amplitude shrinks like ``A^2`` (not ``A``, as quadratic terms would give). Doubling the
    amplitude must multiply it by 4.
    """
    p = get_preset("fig2", aero=aero)
    model = NonlinearModel(p)
    v = np.random.default_rng(0).normal(size=8)
    v /= np.abs(v[:4]).max()
    dt, n = 0.1, 200
    Ad = state_space(p, u).discretize(dt).Ad
    lin = np.empty((n, 8))
    x = v.copy()
    for k in range(n):
        x = Ad @ x
        lin[k] = x
    amps = np.array([0.02, 0.04, 0.08])
    tr = model.simulate(amps[:, None] * v, u, dt=dt, n_steps=n, substeps=5)
    rel = np.array([np.abs(tr.x[i] - a * lin).max() / a for i, a in enumerate(amps)])
    order = np.log2(rel[1:] / rel[:-1])
    np.testing.assert_allclose(order, 2.0, atol=0.05)
    assert rel[0] < 1e-3  # and small: the linear model is the small-amplitude limit


def test_energy_is_conserved_without_flow_and_damping() -> None:
    """u = 0, no dashpots, no torque: T + V (4) + (6) is a constant of the exact motion.

    Along 200 time units at large amplitude (0.4 rad, cubic springs) the RK4 drift must vanish
    as the step shrinks (h = 0.05, 0.025), at least like the method's order 4 (halving h: >= 12 ~ 2^4). On
    oscillations RK4 does better, ~2^5: its amplification factor on the imaginary axis has
    ``|R(iy)|^2 = 1 - y^6/72 + ...``, an energy error of order h^6 per step. A wrong inertial
    or spring term would leave a drift that does not shrink.
    """
    p = get_preset("fig2", c1=0, c2=0, d1=0, d2=0)
    model = NonlinearModel(p, cubic_stiffness={"g1": 2.0, "k1": 1.0}, lift="stall")
    x0 = np.array([[0.4, -0.3, 0.2, -0.25, 0.1, 0.0, 0.3, -0.2]])
    E0 = model.energy(x0)[0]
    drift = []
    for h in (0.05, 0.025):
        tr = model.simulate(x0, 0.0, dt=h, n_steps=round(200 / h), substeps=1)
        drift.append(np.abs(model.energy(tr.x[0]) - E0).max())
    assert drift[0] / E0 < 0.01
    assert 12 <= drift[0] / drift[1] <= 40, drift


def test_rk4_agrees_with_solve_ivp() -> None:
    """Against DOP853 at rtol 1e-10: the error of RK4 over T = 10 is within 1.5 times its
    Richardson estimate ``|x_h - x_{h/2}| * 16/15`` and falls ~2^4 per halving (order 4)."""
    model = NonlinearModel(get_preset("fig2"), lift="stall", stall_angle=0.1, cubic_stiffness={"g1": 2.0})
    x0 = np.array([0.3, -0.2, 0.1, -0.15, 0.05, 0.0, 0.2, -0.1])
    tau, w, u, T = np.array([0.01, -0.02, 0.005, 0.0]), 0.02, 0.3, 10.0
    ref = solve_ivp(
        lambda t, x: np.array(model.rhs_scalar(x, tau, w, u)), (0, T), x0, method="DOP853", rtol=1e-10, atol=1e-13
    ).y[:, -1]
    xs = {h: np.array(model.step_scalar(x0, tau, w, u, dt=T, substeps=round(T / h))) for h in (0.1, 0.05)}
    err = {h: np.abs(x - ref).max() for h, x in xs.items()}
    richardson = np.abs(xs[0.1] - xs[0.05]).max() * 16 / 15
    assert err[0.05] > 1e-3 * err[0.1] and err[0.05] > 100 * 1e-10  # the reference is far more accurate
    assert err[0.1] <= 1.5 * richardson
    assert 12 <= err[0.1] / err[0.05] <= 20, err
    assert err[0.1] < 2e-3 * 0.1**4 * T / 0.1  # ~ C h^4 T with C from the estimate, generously


def _converged(model: NonlinearModel, x0: np.ndarray, u: float, dt: float, n: int) -> np.ndarray:
    """The same equations integrated by DOP853 at rtol 1e-12, sampled after each of ``n`` steps."""
    t = dt * np.arange(1, n + 1)
    return solve_ivp(
        lambda _, x: np.array(model.rhs_scalar(x, None, 0.0, u)),
        (0, t[-1]),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
        t_eval=t,
    ).y.T


def _env_run(x0: np.ndarray, n: int, **kwargs: object) -> np.ndarray:
    """The exact states of ``n`` unforced steps of the single env from ``x0`` (until it terminates)."""
    env = TwoPlateWingEnv(dynamics="nonlinear", **kwargs)
    env.reset(seed=0, options={"state": x0})
    out = []
    for _ in range(n):
        _, _, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
        out.append(info["state"])
        if terminated:
            break
    return np.array(out)


def _relative_error(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(x - ref[: len(x)]).max() / np.abs(ref[: len(x)]).max())


def test_accurate_substeps_bound_rk4_on_the_fastest_mode() -> None:
    """On ``y' = lambda y`` the chosen substeps keep RK4's error within ERROR_RATE per unit time, and one
    substep fewer does not (the rule is the fewest): for oscillating, growing and decaying modes."""
    T = 50.0
    for lam in (4.7j, 0.3 + 2.0j, -0.5 + 9.0j, 3.0):
        for dt in (0.1, 0.25):
            n = accurate_substeps(dt, abs(lam))

            def error(k: int, lam: complex = lam, dt: float = dt) -> float:
                z = lam * dt / k
                R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
                steps = round(T / dt) * k
                return abs(R**steps - np.exp(lam * T)) / abs(np.exp(lam * T)) / T

            assert error(n) <= ERROR_RATE, (lam, dt, n)
            if n > 1:
                assert error(n - 1) > 0.5 * ERROR_RATE, (lam, dt, n)


def test_default_substeps_are_accurate_without_flow() -> None:
    """Issue 30's case: fig2 with a = 0.3, b = 0.2, no flow, no dashpots, angles of 0.35-0.5 rad, 200
    steps of dt = 0.1. The env's default (the exponential step, its measured substeps) is within 1e-4 of
    the motion's amplitude of a converged integration; an explicit substeps is honoured (and more
    accurate); one classical RK4 step per env step would be 3 % off."""
    p = get_preset("fig2", a=0.3, b=0.2, c1=0, c2=0, d1=0, d2=0)
    x0 = np.array([0.5, -0.4, 0.3, -0.35, 0.0, 0.0, 0.0, 0.0])
    model = NonlinearModel(p)
    ref = _converged(model, x0, 0.0, 0.1, 200)
    kwargs = {"params": p, "flow_speed": 0.0, "dt": 0.1}
    n = EnvConfig(dynamics="nonlinear", **kwargs).substeps
    assert EnvConfig(dynamics="nonlinear", substeps=3, **kwargs).substeps == 3
    default = _relative_error(_env_run(x0, 200, **kwargs), ref)
    more = _relative_error(_env_run(x0, 200, substeps=2 * n, **kwargs), ref)
    rk4 = _relative_error(model.simulate(x0[None], 0.0, dt=0.1, n_steps=200, substeps=1).x[0], ref)
    print(f"relative deviation after 200 steps: default ({n}) {default:.2e}, {2 * n} {more:.2e}, one RK4 {rk4:.2e}")
    assert default < 1e-4
    assert more < default / 4
    assert rk4 > 1e-2
    simulated = model.simulate(x0[None], 0.0, dt=0.1, n_steps=200).x[0]  # RK4 at its accurate default
    assert _relative_error(simulated, ref) < 1e-4


def test_default_substeps_are_accurate_above_the_flutter_speed() -> None:
    """fig2 at u = 0.5 (u_f = 0.152): the flutter oscillation grows from 0.1 rad until the structure
    fails (angle_limit 1.4 rad, ~900 steps); the env's default is within 1e-4 of the amplitude of a
    converged integration all the way, one classical RK4 step per env step is not."""
    p = get_preset("fig2")
    x0 = 0.2 * np.array([0.5, -0.4, 0.3, -0.35, 0.0, 0.0, 0.0, 0.0])
    model = NonlinearModel(p)
    ref = _converged(model, x0, 0.5, 0.1, 1000)
    kwargs = {"params": p, "flow_speed": 0.5, "dt": 0.1, "angle_limit": 1.4}
    x = _env_run(x0, 1000, **kwargs)
    assert 500 < len(x) < 1000  # it failed, late
    default = _relative_error(x, ref)
    one = model.simulate(x0[None], 0.5, dt=0.1, n_steps=len(x), substeps=1).x[0]
    rk4 = _relative_error(one[: int(np.isfinite(one).all(axis=1).sum())], ref)  # (until it fails)
    print(f"relative deviation until failure ({len(x)} steps): default {default:.2e}, one RK4 {rk4:.2e}")
    assert default < 1e-4
    assert rk4 > 1e-4


def test_exponential_step_is_exact_for_the_linear_equations() -> None:
    """At amplitudes where the remainder vanishes (it is cubic in the state: ~1e-14 of it at 1e-7), a
    step is the zero-order hold of the linear model (the linear env's step); for the
    unlinearized wing in deep stall it converges to the solution as the substeps shrink."""
    p = get_preset("fig2")
    model = NonlinearModel(p, lift="stall", stall_angle=0.1)
    rng = np.random.default_rng(3)
    x0 = np.zeros((4, 8))
    x0[:, :4] = 1e-7 * rng.normal(size=(4, 4))  # (the remainder is cubic: ~1e-14 of the state)
    tau, w = 1e-7 * rng.normal(size=(4, 4)), 1e-7 * rng.normal(size=4)
    d = state_space(p, 0.4).discretize(0.1)
    linear = x0 @ d.Ad.T + tau @ d.Bd.T + w[:, None] * d.Gd[:, 0]
    step = model.step_exponential(x0, tau, w, 0.4, dt=0.1)
    np.testing.assert_allclose(step, linear, rtol=0, atol=1e-12 * np.abs(linear).max())
    x1 = x0 * 3e6  # 0.3 rad
    ref = np.array([_converged(model, x, 0.4, 0.5, 1)[0] for x in x1])
    err = [np.abs(model.step_exponential(x1, None, 0.0, 0.4, dt=0.5, substeps=n) - ref).max() for n in (2, 16)]
    assert err[1] < 1e-3 * err[0]  # (8^4 = 4096 asymptotically)


def test_fastest_rate_is_the_fastest_linear_mode() -> None:
    """max |eig A(u)| over the speeds and wings; hardening springs raise it, softening ones do not."""
    p, q = get_preset("fig2"), get_preset("fig3")
    expected = max(np.abs(np.linalg.eigvals(state_space(w, u).A)).max() for w in (p, q) for u in (0.1, 0.4, 2.0))
    assert fastest_rate([p, q], [0.1, 0.4, 2.0]) == pytest.approx(expected, rel=1e-12)
    assert fastest_rate(p, [0.3], cubic_stiffness={"g1": 10.0}) > 1.5 * fastest_rate(p, [0.3])
    assert fastest_rate(p, [0.3], cubic_stiffness={"g1": -10.0}) == fastest_rate(p, [0.3])


# ----------------------------------------------------------------------------------------------
# One set of expressions, several entry points
# ----------------------------------------------------------------------------------------------


def test_polynomial_sine_and_cosine_of_the_compiled_step() -> None:
    """The compiled step's sin and cos (fdlibm's polynomials) agree with libm's to a few 1e-16."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            np.linspace(-40.0, 40.0, 20001),
            rng.normal(scale=0.3, size=5000),
            rng.uniform(-1e6, 1e6, size=2000),
            [0.0, -0.0, math.pi / 4, math.pi / 2, -math.pi],
        ]
    )
    s, c = np.array([_nonlinear_generated.poly_sincos(float(v)) for v in x]).T
    tol = 4e-16 * np.maximum(1.0, np.abs(x) / 1e4)  # (the reduction's error grows with |x|)
    assert np.all(np.abs(s - np.sin(x)) <= tol) and np.all(np.abs(c - np.cos(x)) <= tol)
    small = np.abs(x) < 0.5  # near zero: relative accuracy
    assert np.all(np.abs(s[small] - np.sin(x[small])) <= 2 * np.spacing(np.abs(np.sin(x[small]))))
    with np.errstate(invalid="ignore"):
        assert all(
            math.isnan(v)
            for v in (*_nonlinear_generated.poly_sincos(math.nan), *_nonlinear_generated.poly_sincos(-math.inf))
        )


@pytest.mark.parametrize("per_wing", [False, True])
def test_compiled_step_is_the_generated_loop(per_wing: bool) -> None:
    """The compiled RK4 equals its own source run as Python with the same functions, bit for bit,
    and the Python-float reference (libm's sin and cos) to rounding."""
    rng = np.random.default_rng(4)
    n = 5
    params = [random_params(rng, "paper") for _ in range(n)] if per_wing else get_preset("fig2")
    model = NonlinearModel(params, lift="stall", freeplay={"theta2": 0.01}, cubic_stiffness={"k1": 3.0})
    x, tau = rng.normal(scale=0.3, size=(n, 8)), rng.normal(scale=0.1, size=(n, 4))
    w, u = rng.normal(scale=0.05, size=n), rng.uniform(0.1, 2, size=n)
    compiled = model.step(x, tau, w, u, dt=0.1, substeps=2)
    flags, K = model.loop_arguments
    gen = _nonlinear_generated
    loop = gen.make_rk4_columns(*flags, per_wing, gen.poly_sin, gen.poly_cos, math.sqrt, math.tanh, max, min)
    out = np.empty((8, n))
    loop(x.T.copy(), tau.T.copy(), w, u, 1.0 / u, K, 0.05, 2, out)
    np.testing.assert_array_equal(compiled, out.T)
    reference = gen.make_rk4_columns(*flags, per_wing, math.sin, math.cos, math.sqrt, math.tanh, max, min)
    reference(x.T.copy(), tau.T.copy(), w, u, 1.0 / u, K, 0.05, 2, out)
    np.testing.assert_allclose(compiled, out.T, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("lift", ["linear", "stall"])
@pytest.mark.parametrize("freeplay", [None, {"theta1": 0.03, "k2": 0.01}])
def test_batch_and_scalar_entry_points_agree(lift: str, freeplay: dict | None) -> None:
    rng = np.random.default_rng(3)
    model = NonlinearModel(
        get_preset("fig3", aero="quasi-steady"), lift=lift, freeplay=freeplay, cubic_stiffness={"g2": 5.0}
    )
    n = 12
    x, tau = rng.normal(scale=0.3, size=(n, 8)), rng.normal(scale=0.1, size=(n, 4))
    w, u = rng.normal(scale=0.05, size=n), rng.uniform(0, 2, size=n)
    u[0] = 0.0
    f = model.rhs(x, tau, w, u)
    xn = model.step(x, tau, w, u, dt=0.1, substeps=3)
    E = model.energy(x)
    for i in range(n):
        np.testing.assert_allclose(model.rhs_scalar(x[i], tau[i], w[i], u[i]), f[i], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(
            model.step_scalar(x[i], tau[i], w[i], u[i], dt=0.1, substeps=3), xn[i], rtol=1e-13, atol=1e-13
        )
        assert model.energy_scalar(x[i]) == pytest.approx(E[i], rel=1e-13)
    # the environments' one-wing step is the compiled batch step on one column: the same floats
    stepper = pickle.loads(pickle.dumps(model.scalar_stepper(u[1], dt=0.1, substeps=3)))
    assert stepper(tuple(x[1]), tuple(tau[1]), w[1]) == xn[1].tolist()
    tr_s = model.simulate(x[:3], u[:3], dt=0.1, n_steps=20, tau=tau[:3], w=w[:3], method="scalar")
    tr_b = model.simulate(x[:3], u[:3], dt=0.1, n_steps=20, tau=tau[:3], w=w[:3], method="batch")
    np.testing.assert_allclose(tr_s.x, tr_b.x, rtol=1e-12, atol=1e-13)


def test_one_wing_per_row() -> None:
    """A sequence of WingParams: each row of the batch is its own wing (as each alone)."""
    rng = np.random.default_rng(5)
    wings = [random_params(rng, aero) for aero in ("paper", "quasi-steady", "paper")]
    many = NonlinearModel(wings, lift="stall", cubic_stiffness={"g1": 1.0})
    x, u = rng.normal(scale=0.2, size=(3, 8)), np.array([0.3, 1.1, 0.0])
    f = many.step(x, None, 0.01, u, dt=0.2, substeps=2)
    for i, p in enumerate(wings):
        one = NonlinearModel(p, lift="stall", cubic_stiffness={"g1": 1.0})
        np.testing.assert_allclose(
            one.step_scalar(x[i], None, 0.01, u[i], dt=0.2, substeps=2), f[i], rtol=1e-13, atol=1e-13
        )
    with pytest.raises(InvalidParameterError, match=r"x must have one row per wing, shape \(3, 8\)"):
        many.rhs(x[:2], None, 0.0, 0.3)
    with pytest.raises(InvalidParameterError, match="scalar entry points need one wing"):
        many.rhs_scalar(x[0])


# ----------------------------------------------------------------------------------------------
# The nonlinearities as defined
# ----------------------------------------------------------------------------------------------


def test_spring_laws_cubic_and_freeplay() -> None:
    """V = k (e^2/2 + kappa e^4/4), e = q - clip(q, -delta, delta); the moment is dV/dq."""
    p = get_preset("fig2")
    model = NonlinearModel(p, cubic_stiffness={"theta1": 4.0, "k2": -2.0}, freeplay={"g1": 0.05})
    for q in (0.03, 0.08, -0.2):
        x = np.zeros((1, 8))
        x[0, 2] = q
        e = q - np.clip(q, -0.05, 0.05)
        assert model.energy_parts(x)[1][0] == pytest.approx(p.g1 * (e**2 / 2 + 4.0 * e**4 / 4), rel=1e-14, abs=1e-18)
        x[0, 2], x[0, 1] = 0.0, q
        assert model.energy_parts(x)[1][0] == pytest.approx(p.k2 * (q**2 / 2 - 2.0 * q**4 / 4), rel=1e-14)
    # inside the dead band the theta1 spring exerts nothing: at rest otherwise, no acceleration at u = 0
    x = np.zeros((1, 8))
    x[0, 2] = 0.04
    assert np.abs(model.rhs(x)).max() == 0.0
    x[0, 2] = 0.06
    assert np.abs(model.rhs(x)).max() > 0.0


def test_stall_bounds_the_lift() -> None:
    """With lift="stall" the aerodynamic force saturates as the plunge rate grows; linear: it grows."""
    p = get_preset("fig2", c1=0, c2=0, d1=0, d2=0)
    x = np.zeros((3, 8))
    x[:, 4] = [1.0, 10.0, 100.0]  # phi1' (z' of both lift points)
    for lift, bounded in (("stall", True), ("linear", False)):
        acc = NonlinearModel(p, lift=lift, stall_angle=0.1).rhs(x, None, 0.0, 0.5)[:, 6]  # theta1''
        # at rest otherwise, theta1'' is the lift moment (plus velocity terms, zero for theta1 here)
        if bounded:
            assert abs(acc[2]) == pytest.approx(abs(acc[1]), rel=1e-6)
            bound = p.chi * (p.a + p.b) * 0.5**2 * 0.1 * p.xi / (2 * (p.a**2 - p.a * p.b + p.b**2) / 3)
            assert np.all(np.abs(acc) <= bound * (1 + 1e-12))
        else:
            assert abs(acc[2]) == pytest.approx(10 * abs(acc[1]), rel=1e-9)


def test_arguments_are_validated() -> None:
    p = get_preset("fig2")
    with pytest.raises(InvalidParameterError, match=r"lift must be one of \['linear', 'stall'\], got 'tanh'"):
        NonlinearModel(p, lift="tanh")
    with pytest.raises(InvalidParameterError, match="stall_angle must be > 0"):
        NonlinearModel(p, lift="stall", stall_angle=0.0)
    with pytest.raises(InvalidParameterError, match="cubic_stiffness keys must be among"):
        NonlinearModel(p, cubic_stiffness={"g3": 1.0})
    with pytest.raises(InvalidParameterError, match="names the spring of theta1 twice"):
        NonlinearModel(p, cubic_stiffness={"g1": 1.0, "theta1": 2.0})
    with pytest.raises(InvalidParameterError, match=r"freeplay\['g1'\] must be >= 0"):
        NonlinearModel(p, freeplay={"g1": -0.1})
    with pytest.raises(ParameterTypeError, match="cubic_stiffness must be None or a mapping"):
        NonlinearModel(p, cubic_stiffness=3.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterTypeError, match="params must be a WingParams"):
        NonlinearModel("fig2")  # type: ignore[arg-type]
    model = NonlinearModel(p)
    x = np.zeros((2, 8))
    with pytest.raises(InvalidParameterError, match=r"x must have shape \(N, 8\), got \(2, 7\)"):
        model.rhs(np.zeros((2, 7)))
    with pytest.raises(InvalidParameterError, match="u must be >= 0"):
        model.rhs(x, None, 0.0, -0.1)
    with pytest.raises(InvalidParameterError, match=r"tau must have shape \(2, 4\) or \(4,\)"):
        model.rhs(x, np.zeros((2, 3)))
    with pytest.raises(InvalidParameterError, match=r"w must be a number or an array of shape \(2,\)"):
        model.rhs(x, None, np.zeros(3))
    with pytest.raises(InvalidParameterError, match="dt must be > 0"):
        model.step(x, dt=0.0)
    with pytest.raises(InvalidParameterError, match="substeps must be an integer >= 1"):
        model.step(x, dt=0.1, substeps=0)
    with pytest.raises(InvalidParameterError, match="x must have 8 entries, got 7"):
        model.step_scalar((0.0,) * 7, dt=0.1)
    with pytest.raises(InvalidParameterError, match="x must be finite"):
        model.rhs_scalar((math.nan,) + (0.0,) * 7)
    with pytest.raises(InvalidParameterError, match=r"angle_limit must be > 0 and < 1\.5708"):
        model.simulate(x, 0.1, dt=0.1, n_steps=3, angle_limit=2.0)


def test_simulate_stops_a_diverging_run() -> None:
    """Far above the flutter speed without stall the motion leaves the model: failed, NaN after."""
    model = NonlinearModel(get_preset("fig2"))
    x0 = np.zeros((2, 8))
    x0[:, 0] = 0.1
    for method in ("scalar", "batch"):
        tr = model.simulate(x0, np.array([0.05, 1.5]), dt=0.2, n_steps=400, angle_limit=1.0, method=method)
        assert tr.failed.tolist() == [False, True]
        assert np.isnan(tr.x[1, -1]).all() and np.isfinite(tr.x[0]).all()


# ----------------------------------------------------------------------------------------------
# The generated module is the derivation's
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_generated_module_is_up_to_date(tmp_path: Path) -> None:
    """Regenerate from the sympy derivation (~10 s) and compare with the committed module."""
    sympy = pytest.importorskip("sympy")
    if sympy.__version__ != _nonlinear_generated.SYMPY_VERSION:
        pytest.skip(f"generated with sympy {_nonlinear_generated.SYMPY_VERSION}, have {sympy.__version__}")
    spec = importlib.util.spec_from_file_location("derive_nonlinear", ROOT / "scripts" / "derive_nonlinear.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["derive_nonlinear"] = module
    try:
        spec.loader.exec_module(module)
        out = tmp_path / "generated.py"
        assert module.main(["--out", str(out)]) == 0
    finally:
        del sys.modules["derive_nonlinear"]
    assert out.read_text() == (ROOT / "flutter_env" / "_nonlinear_generated.py").read_text()


# ----------------------------------------------------------------------------------------------
# Limit cycles
# ----------------------------------------------------------------------------------------------


def test_cycle_measures() -> None:
    t = np.linspace(0, 100, 4001)
    peak, half, freq, growth = cycle_measures(t, 0.3 * np.sin(0.7 * t) + 0.01)
    assert peak == pytest.approx(0.31, rel=1e-4)
    assert half == pytest.approx(0.3, rel=1e-4)
    assert freq == pytest.approx(0.7, rel=1e-4)
    assert growth == pytest.approx(1.0, abs=1e-3)
    assert cycle_measures(t, np.exp(-0.05 * t) * np.sin(t))[3] < 0.2


def test_below_the_flutter_speed_the_oscillation_decays() -> None:
    """STALL_LCO at a third of u_f: from either start the motion dies out."""
    d = lco_diagram(speeds=[0.05], amplitudes=(0.05, 0.4), t_end=400.0, dt=0.25, **STALL_LCO)
    assert d.flutter_speed == pytest.approx(0.1517512904, abs=1e-9)
    assert np.all(d.amplitude < 0.02 * np.array([0.05, 0.4]))  # after 400 time units, ~ e^(-0.011 t)
    assert np.all(d.growth < 0.8)  # and still decaying (by ~45 % within the window): no cycle
    assert d.up.amplitude[0] < 1e-3 and d.down.amplitude[0] < 0.02 * 0.4
    assert not d.on_cycle().any()


def test_stable_limit_cycle_above_the_flutter_speed() -> None:
    """STALL_LCO at about 2 u_f: one amplitude (phi1 ~ 0.315 rad) from small and large starts."""
    d = lco_diagram(speeds=[0.3], amplitudes=(0.05, 0.6), t_end=800.0, dt=0.25, **STALL_LCO)
    assert d.on_cycle().all()
    np.testing.assert_allclose(d.amplitude[0], 0.3148, rtol=1e-3)
    assert abs(d.amplitude[0, 0] - d.amplitude[0, 1]) < 1e-3 * d.amplitude[0, 0]
    assert d.frequency[0] == pytest.approx([0.1681, 0.1681], rel=1e-3)
    assert d.hysteresis() == []


def test_hardening_torsion_limit_cycle_quasi_steady() -> None:
    """QS_HARDENING_LCO just above its u_f = 2.7588: a small stable cycle (theta2 ~ 0.059)."""
    d = lco_diagram(
        speeds=[2.79], amplitudes=(0.01, 0.2), coordinate="theta2", t_end=250.0, dt=0.05, **QS_HARDENING_LCO
    )
    assert d.flutter_speed == pytest.approx(2.7588489818, abs=1e-8)
    assert d.on_cycle().all()
    np.testing.assert_allclose(d.amplitude[0], 0.0588, rtol=1e-2)
    assert d.frequency[0] == pytest.approx([1.552, 1.552], rel=1e-3)


def test_diagram_json_plot_and_hysteresis(tmp_path: Path) -> None:
    """A softening torsion spring (quasi-steady law) below u_f: the small start stays at rest, the
    large one diverges, so the sweeps end on different attractors (subcritical)."""
    p = get_preset("fig2", aero="quasi-steady")
    d = lco_diagram(
        p,
        [2.70, 2.72],
        cubic_stiffness={"g1": -3.0, "g2": -3.0},
        coordinate="theta2",
        amplitudes=(0.005, 0.2),
        t_end=150.0,
        t_sweep=150.0,
        dt=0.05,
    )
    assert d.failed[:, 1].all() and not d.failed[:, 0].any()
    assert d.up.settled(rest=d.rest_amplitude).all() and d.down.failed.all()
    assert d.hysteresis() == [2.70, 2.72]
    # the accurate default substeps (hardened springs at their tangent stiffness)
    chosen = accurate_substeps(0.05, fastest_rate(p, [2.70, 2.72], cubic_stiffness={"g1": -3.0, "g2": -3.0}))
    assert d.settings["substeps"] == chosen > 1
    text = json.dumps(d.to_dict())
    assert json.loads(text)["settings"]["cubic_stiffness"] == {"g1": -3.0, "g2": -3.0}
    fig = plot_lco_diagram(d, tmp_path / "lco.png")
    assert (tmp_path / "lco.png").stat().st_size > 1000
    assert len(fig.axes) == 2


def test_lco_arguments_are_validated() -> None:
    p = get_preset("fig2")
    with pytest.raises(InvalidParameterError, match="speeds must be strictly increasing"):
        lco_diagram(p, [0.2, 0.1])
    with pytest.raises(InvalidParameterError, match="coordinate must be one of"):
        lco_diagram(p, [0.2], coordinate="psi")
    with pytest.raises(InvalidParameterError, match="amplitudes must be > 0 and < angle_limit"):
        lco_diagram(p, [0.2], amplitudes=(0.0, 0.1))
    with pytest.raises(InvalidParameterError, match=r"window must be > 0 and <= 0\.5"):
        lco_diagram(p, [0.2], window=0.9)
