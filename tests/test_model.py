"""Parameters, matrices, state space and discretization."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from flutter_env.errors import InvalidParameterError
from flutter_env.model import (
    DOF_NAMES,
    actuator_matrix,
    damping_matrix,
    discretize,
    expm_stack,
    first_order_columns,
    gust_input,
    input_matrix,
    mass_matrix,
    state_matrix,
    state_space,
    stiffness_matrix,
)
from flutter_env.params import PRESETS, WingParams, from_dimensional, get_preset

FIG2 = PRESETS["fig2"]


def test_presets_are_section5_of_the_paper() -> None:
    common = dict(l=1.0, a=0.25, b=0.25, gamma1=0.5, gamma2=0.5, xi=0.125, chi=1.0, c1=0.1, c2=0.1, d1=0.1, d2=0.1)
    assert PRESETS["fig2"] == WingParams(**common, g1=1.0, g2=0.5, k1=0.1, k2=0.05)
    assert PRESETS["fig3"] == WingParams(**common, g1=0.1, g2=0.05, k1=1.0, k2=0.5)


def test_params_are_frozen_and_replace_validates() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        FIG2.k1 = 0.3  # type: ignore[misc]
    assert FIG2.replace(k1=0.3).k1 == 0.3
    with pytest.raises(InvalidParameterError, match="k1"):
        FIG2.replace(k1=-0.3)
    with pytest.raises(TypeError, match="bogus"):
        FIG2.replace(bogus=1.0)
    with pytest.raises(TypeError):
        WingParams(**FIG2.to_dict(), bogus=1.0)


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("l", 0.0, r"l must be > 0"),
        ("a", -0.1, r"a must be >= 0"),
        ("b", -0.1, r"b must be >= 0"),
        ("gamma1", 1.5, r"gamma1 must be >= 0 and <= 1"),
        ("gamma2", 1.5, r"gamma2 must be >= 0 and <= 1"),
        ("xi", 0.3, r"xi must be >= -0.25 and <= 0.25"),
        ("chi", -1.0, r"chi must be >= 0"),
        ("c1", -0.1, r"c1 must be >= 0"),
        ("d2", -0.1, r"d2 must be >= 0"),
        ("k2", 0.0, r"k2 must be > 0"),
        ("g1", -1.0, r"g1 must be > 0"),
        ("k1", math.nan, r"k1 must be finite"),
        ("g2", math.inf, r"g2 must be finite"),
    ],
)
def test_every_bad_field_is_named(field: str, value: float, pattern: str) -> None:
    with pytest.raises(InvalidParameterError, match=pattern):
        FIG2.replace(**{field: value})


def test_chord_must_be_positive_and_values_real() -> None:
    with pytest.raises(InvalidParameterError, match=r"a \+ b must be > 0"):
        FIG2.replace(a=0.0, b=0.0, xi=0.0)
    with pytest.raises(TypeError, match="k1 must be a real number"):
        FIG2.replace(k1="0.1")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="chi must be a real number"):
        FIG2.replace(chi=True)


def test_get_preset() -> None:
    assert get_preset("fig3") is PRESETS["fig3"]
    assert get_preset("fig2", k1=0.2).k1 == 0.2
    with pytest.raises(InvalidParameterError, match=r"params must be one of \['fig2', 'fig3'\]"):
        get_preset("fig4")


def test_from_dimensional_recovers_a_preset_and_its_scales() -> None:
    m, l1, k0, C, rho = 3.0, 0.8, 40.0, 2 * math.pi, 1.2
    p = FIG2
    omega0 = math.sqrt(k0 / (m * l1**3 * (p.a + p.b) * l1))
    # choose C rho such that chi = 1
    rho = 2 * p.chi * k0 / (C * (l1 * omega0) ** 2 * l1**3)
    scales = from_dimensional(
        m=m,
        l1=l1,
        l2=p.l * l1,
        a=p.a * l1,
        b=p.b * l1,
        k0=k0,
        k1=p.k1 * k0,
        k2=p.k2 * k0,
        g1=p.g1 * k0,
        g2=p.g2 * k0,
        c1=p.c1 * k0 / omega0,
        c2=p.c2 * k0 / omega0,
        d1=p.d1 * k0 / omega0,
        d2=p.d2 * k0 / omega0,
        C=C,
        rho=rho,
        xi=p.xi * l1,
        gamma1=p.gamma1 * l1,
        gamma2=p.gamma2 * l1,
    )
    for name, value in p.numeric().items():
        assert getattr(scales.params, name) == pytest.approx(value, rel=1e-12), name
    assert scales.params.aero == p.aero == "paper"
    assert scales.omega0 == pytest.approx(omega0, rel=1e-12)
    assert scales.speed_scale == pytest.approx(l1 * omega0, rel=1e-12)
    assert scales.airspeed(scales.flow_speed(25.0)) == pytest.approx(25.0, rel=1e-12)
    assert scales.seconds(2.0) == pytest.approx(2.0 / omega0, rel=1e-12)


def test_from_dimensional_errors_name_the_quantity() -> None:
    kw = dict(
        m=1.0,
        l1=1.0,
        l2=1.0,
        a=0.25,
        b=0.25,
        k0=1.0,
        k1=0.1,
        k2=0.05,
        g1=1.0,
        g2=0.5,
        c1=0.1,
        c2=0.1,
        d1=0.1,
        d2=0.1,
        C=1.0,
        rho=1.0,
        xi=0.125,
        gamma1=0.5,
        gamma2=0.5,
    )
    # omega0^2 = k0 / (m l1^3 (a + b)) = 2, chi = C rho omega0^2 / 2 = 1
    assert from_dimensional(**kw).params.chi == pytest.approx(1.0)
    with pytest.raises(InvalidParameterError, match="rho must be > 0"):
        from_dimensional(**{**kw, "rho": 0.0})
    with pytest.raises(InvalidParameterError, match="m must be > 0"):
        from_dimensional(**{**kw, "m": -1.0})
    with pytest.raises(TypeError):
        from_dimensional(**kw, sigma=1.0)  # type: ignore[call-arg]


def test_mass_matrix_is_symmetric_positive_definite() -> None:
    p = FIG2.replace(l=1.7, a=0.4, b=0.1, gamma2=1.2)
    M = mass_matrix(p)
    np.testing.assert_allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("u", [-0.1, math.nan, math.inf])
def test_bad_flow_speed(u: float) -> None:
    with pytest.raises(InvalidParameterError, match="flow speed u must be finite and >= 0"):
        stiffness_matrix(FIG2, u)
    with pytest.raises(ValueError, match="flow speed"):
        state_space(FIG2, u)


def test_matrices_vectorize_over_speed() -> None:
    u = np.array([0.0, 0.3, 1.1])
    C = damping_matrix(FIG2, u)
    K = stiffness_matrix(FIG2, u)
    A = state_matrix(FIG2, u)
    assert C.shape == K.shape == (3, 4, 4) and A.shape == (3, 8, 8)
    for i, ui in enumerate(u):
        np.testing.assert_array_equal(A[i], state_matrix(FIG2, ui))
        M = mass_matrix(FIG2)
        expected = np.block([[np.zeros((4, 4)), np.eye(4)], [-np.linalg.solve(M, K[i]), -np.linalg.solve(M, C[i])]])
        np.testing.assert_allclose(A[i], expected, atol=1e-14)


def test_undamped_eigenvalues_at_zero_speed() -> None:
    """At u = 0 with no damping the eigenvalues are +-i sqrt(eig(K, M))."""
    p = FIG2.replace(c1=0, c2=0, d1=0, d2=0, l=1.3, a=0.3, b=0.1, gamma2=0.9)
    omega = np.sqrt(scipy.linalg.eigh(stiffness_matrix(p, 0.0), mass_matrix(p), eigvals_only=True))
    ev = np.linalg.eigvals(state_matrix(p, 0.0))
    np.testing.assert_allclose(ev.real, 0, atol=1e-12)
    np.testing.assert_allclose(np.sort(ev.imag), np.sort(np.r_[omega, -omega]), rtol=1e-10)


def test_actuator_and_input_matrices() -> None:
    Bt = actuator_matrix(("theta2", "phi1"))
    np.testing.assert_array_equal(Bt, np.eye(4)[:, [0, 3]])  # in the order of DOF_NAMES
    B = input_matrix(FIG2, DOF_NAMES)
    np.testing.assert_allclose(B[4:], np.linalg.inv(mass_matrix(FIG2)), atol=1e-14)
    np.testing.assert_array_equal(B[:4], 0)
    assert actuator_matrix(()).shape == (4, 0)
    with pytest.raises(InvalidParameterError, match="actuated must be a subset"):
        actuator_matrix(["phi3"])
    with pytest.raises(InvalidParameterError, match="must not repeat"):
        actuator_matrix(["phi1", "phi1"])


def test_gust_input_is_proportional_to_speed() -> None:
    np.testing.assert_array_equal(gust_input(FIG2, 0.0), 0)
    np.testing.assert_allclose(gust_input(FIG2, 0.6), 2 * gust_input(FIG2, 0.3))


def test_zero_order_hold_equals_expm_of_augmented_matrix() -> None:
    ss = state_space(FIG2, 0.4, ("phi1", "theta2"))
    dt = 0.1
    d = ss.discretize(dt)
    BG = np.hstack([ss.B, ss.G])
    aug = np.zeros((11, 11))
    aug[:8, :8], aug[:8, 8:] = ss.A, BG
    E = scipy.linalg.expm(aug * dt)
    np.testing.assert_allclose(d.Ad, E[:8, :8], rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.hstack([d.Bd, d.Gd]), E[:8, 8:], rtol=0, atol=1e-14)
    # and the textbook formula Bd = A^-1 (Ad - I) B (A is invertible below divergence)
    np.testing.assert_allclose(d.Ad, scipy.linalg.expm(ss.A * dt), atol=1e-13)
    np.testing.assert_allclose(d.Bd, np.linalg.solve(ss.A, (d.Ad - np.eye(8)) @ ss.B), atol=1e-12)


def test_zero_order_hold_matches_ode_integration() -> None:
    from scipy.integrate import solve_ivp

    ss = state_space(FIG2, 0.5)
    x0 = np.linspace(-0.05, 0.05, 8)
    tau = np.array([0.01, -0.02, 0.005, 0.0])
    d = ss.discretize(0.25)
    sol = solve_ivp(lambda _t, x: ss.A @ x + ss.B @ tau, (0, 0.25), x0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.Ad @ x0 + d.Bd @ tau, sol.y[:, -1], atol=1e-11)


def test_discretize_validates() -> None:
    with pytest.raises(InvalidParameterError, match="dt must be > 0 \\(nondimensional time\\)"):
        discretize(np.eye(2), np.ones((2, 1)), 0.0)
    with pytest.raises(InvalidParameterError, match="same n"):
        discretize(np.eye(2), np.ones((3, 1)), 0.1)
    Ad, Bd = discretize(state_matrix(FIG2, [0.1, 0.2]), input_matrix(FIG2), 0.1)
    assert Ad.shape == (2, 8, 8) and Bd.shape == (2, 8, 4)


def test_expm_stack_is_accurate_next_to_every_power_of_two() -> None:
    """``expm_stack`` scales a matrix by powers of two before its series; at and next to the norms
    ``2^j / 2`` where the number of halvings changes (a rounded ``log2`` was one short there), the
    exponential of ``diag(t, -t, 0)`` is ``exp(+-t)`` to a few ulp times exp's condition number ``t``,
    and a stack gives each member's own bits."""
    norms = [0.25, 0.5]
    for j in range(1, 11):  # up to t = 512 (exp(t) finite)
        t = 0.5 * 2.0**j
        norms += [np.nextafter(t, 0.0), t, np.nextafter(t, np.inf), np.nextafter(np.nextafter(t, np.inf), np.inf)]
    t = np.array(norms)
    X = np.zeros((len(norms), 3, 3))
    X[:, 0, 0], X[:, 1, 1] = t, -t
    E = expm_stack(X)
    tol = 64 * np.finfo(float).eps * (1 + t)  # exp's own condition number is t
    for got, want in ((E[:, 0, 0], np.exp(t)), (E[:, 1, 1], np.exp(-t))):
        rel = np.abs(got - want) / want
        assert (rel <= tol).all(), (t[rel > tol], rel[rel > tol])
    assert np.array_equal(E[:, 2, 2], np.ones(len(norms)))
    for i in range(len(norms)):
        assert np.array_equal(expm_stack(X[i : i + 1])[0], E[i])


@pytest.mark.parametrize("scale", [1e-3, 0.3, 2.0, 6.0])
def test_expm_stack_agrees_with_scipy_and_does_not_depend_on_the_stack(scale: float) -> None:
    rng = np.random.default_rng(3)
    M = rng.standard_normal((40, 13, 13)) * scale / 13
    M[::7] *= 20.0  # matrices of different norms in one stack: different squarings
    E = expm_stack(M)
    for i in range(len(M)):
        ref = scipy.linalg.expm(M[i])
        np.testing.assert_allclose(E[i], ref, rtol=0, atol=1e-13 * max(1.0, np.abs(ref).max()))
        assert np.array_equal(expm_stack(M[i : i + 1])[0], E[i])  # alone or in a stack: the same bits
    assert np.array_equal(expm_stack(M.reshape(4, 10, 13, 13)).reshape(40, 13, 13), E)
    # the zero-order hold of a stack goes through it and matches the one-matrix discretization
    A, B = M[:5, :8, :8], M[:5, :8, 8:]
    Ad, Bd = discretize(A, B, 0.1)
    for i in range(5):
        ad, bd = discretize(A[i], B[i], 0.1)
        np.testing.assert_allclose(Ad[i], ad, rtol=0, atol=1e-14 * max(1.0, np.abs(ad).max()))
        np.testing.assert_allclose(Bd[i], bd, rtol=0, atol=1e-14 * max(1.0, np.abs(bd).max()))


def test_expm_stack_rejects_what_is_not_a_stack_of_finite_square_matrices() -> None:
    with pytest.raises(InvalidParameterError, match="square"):
        expm_stack(np.zeros((3, 2, 4)))
    with pytest.raises(InvalidParameterError, match="finite"):
        expm_stack(np.full((2, 3, 3), np.nan))


def test_first_order_columns_are_the_state_space_of_each_wing_at_its_speed() -> None:
    """The batched matrices of per-episode plants (one wing a column) equal the one-wing ones (different
    wings and speeds, with masses that differ and masses that repeat)."""
    rng = np.random.default_rng(5)
    wings = [
        FIG2.replace(
            k1=float(rng.uniform(0.05, 0.2)),
            g1=float(rng.uniform(0.5, 2.0)),
            chi=float(rng.uniform(0.5, 1.5)),
            l=float(rng.choice([0.8, 1.0])),
        )
        for _ in range(12)
    ]
    u = rng.uniform(0.0, 3.0, 12)
    fields = {n: np.array([getattr(w, n) for w in wings]) for n in WingParams.names()}
    fields["aero"] = "paper"
    T = first_order_columns(fields, u, ("phi1", "theta2"))
    assert T.shape == (8, 8 + 2 + 1, 12)
    with pytest.raises(InvalidParameterError, match="12 wings' fields for 11 speeds"):
        first_order_columns(fields, u[:11])
    A, B, G = T[:, :8].transpose(2, 0, 1), T[:, 8:10].transpose(2, 0, 1), T[:, 10:].transpose(2, 0, 1)
    for i, w in enumerate(wings):
        ss = state_space(w, float(u[i]), ("phi1", "theta2"))
        np.testing.assert_allclose(A[i], ss.A, rtol=0, atol=1e-13 * np.abs(ss.A).max())
        np.testing.assert_allclose(B[i], ss.B, rtol=0, atol=1e-13 * np.abs(ss.B).max())
        np.testing.assert_allclose(G[i], ss.G, rtol=0, atol=1e-13 * max(1.0, np.abs(ss.G).max()))
