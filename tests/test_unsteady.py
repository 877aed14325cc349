"""The unsteady lift law (``aero="unsteady"``): Wagner's function in Jones' form, four lag states."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.special

from flutter_env.analysis import critical_speeds, eigen_sweep
from flutter_env.commands import main
from flutter_env.errors import InvalidParameterError
from flutter_env.model import (
    LAG_NAMES,
    N_DOF,
    apparent_mass_matrices,
    discretize,
    lift_lag,
    mass_matrix,
    n_state,
    plunge_sign,
    state_names,
    state_space,
)
from flutter_env.params import UnsteadyLift, WingParams, get_preset

FIG2 = get_preset("fig2", aero="unsteady")
FIG3 = get_preset("fig3", aero="unsteady")
# an asymmetric wing with unequal plates, so that no entry is hidden by a = b or l = 1
ODD = WingParams(
    l=0.7,
    a=0.3,
    b=0.15,
    gamma1=0.4,
    gamma2=0.55,
    xi=0.05,
    chi=1.3,
    c1=0.05,
    c2=0.08,
    d1=0.06,
    d2=0.04,
    k1=0.3,
    k2=0.2,
    g1=0.9,
    g2=0.6,
    aero="unsteady",
    unsteady=UnsteadyLift(A1=0.2, b1=0.07, A2=0.3, b2=0.45, downwash_x=0.1),
)


def _reduced_time(params: WingParams, u: float, tau: np.ndarray) -> np.ndarray:
    return 2.0 * u * tau / (params.a + params.b)


@pytest.mark.parametrize("params", [FIG2, ODD])
@pytest.mark.parametrize("u", [0.3, 1.7])
def test_step_in_the_angle_of_attack_gives_wagners_function_at_the_samples(params: WingParams, u: float) -> None:
    lag = lift_lag(params, u)
    dt = 0.37
    Ad, Bd = discretize(lag.A, lag.B, dt)
    v = np.array([1.0, -0.6])  # a step of the downwash u theta_i + h_i' - w of both plates at tau = 0
    zeta = np.zeros(4)
    lift = []
    for _ in range(60):
        lift.append(lag.C @ zeta + lag.D @ v)
        zeta = Ad @ zeta + Bd @ v
    tau = dt * np.arange(60)
    expected = np.outer(params.unsteady.indicial(_reduced_time(params, u, tau)), lag.quasi_steady @ v)
    np.testing.assert_allclose(np.array(lift), expected, rtol=1e-12, atol=1e-14)
    assert np.all(np.diff(np.array(lift)[:, 0]) * np.sign(expected[-1, 0]) > 0)  # rises monotonically


def test_indicial_function_is_jones_form() -> None:
    s = np.array([0.0, 1.0, 10.0, 1e4])
    np.testing.assert_allclose(
        UnsteadyLift().indicial(s), 1 - 0.165 * np.exp(-0.0455 * s) - 0.335 * np.exp(-0.3 * s), rtol=1e-15
    )
    assert UnsteadyLift().indicial(0.0) == pytest.approx(0.5)


@pytest.mark.parametrize("params", [FIG2, ODD])
def test_constant_angle_of_attack_gives_the_quasi_steady_lift(params: WingParams) -> None:
    lag = lift_lag(params, 0.9)
    np.testing.assert_allclose(lag.D - lag.C @ np.linalg.solve(lag.A, lag.B), lag.quasi_steady, rtol=1e-13)
    # the whole wing: the static deflection under constant torques is that of the quasi-steady law
    for u in (0.4, 1.3):
        un = state_space(params, u)
        qs = state_space(params.replace(aero="quasi-steady"), u)
        tau = np.array([0.01, -0.02, 0.005, 0.003])
        x_un = -np.linalg.solve(un.A, un.B @ tau)
        x_qs = -np.linalg.solve(qs.A, qs.B @ tau)
        np.testing.assert_allclose(x_un[:8], x_qs, rtol=1e-10, atol=1e-15)
        theta = x_un[2:4]
        np.testing.assert_allclose(x_un[8:], u * np.repeat(theta, 2), rtol=1e-10)  # lag states = downwash u theta


def _theodorsen(k: np.ndarray) -> np.ndarray:
    """Theodorsen's C(k) = H1(k) / (H1(k) + i H0(k)) (Hankel functions of the second kind); C(0) = 1."""
    k = np.asarray(k, dtype=float)
    out = np.ones(k.shape, dtype=complex)
    pos = k > 0
    h1, h0 = scipy.special.hankel2(1, k[pos]), scipy.special.hankel2(0, k[pos])
    out[pos] = h1 / (h1 + 1j * h0)
    return out


@pytest.mark.parametrize("u", [0.25, 2.0])
def test_harmonic_motion_gives_jones_approximation_of_theodorsen(u: float) -> None:
    params = FIG3
    lag = lift_lag(params, u)
    k = np.linspace(0.0, 2.0, 81)
    omega = k * 2.0 * u / (params.a + params.b)  # k = omega (a + b) / (2 u), semi-chords per radian
    ratio = []
    for w in omega:
        G = lag.C @ np.linalg.solve(1j * w * np.eye(4) - lag.A, lag.B) + lag.D
        R = G @ np.linalg.inv(lag.quasi_steady)
        assert abs(R[0, 1]) < 1e-14 and abs(R[1, 0]) < 1e-14  # each plate's lift lags its own downwash
        np.testing.assert_allclose(R[0, 0], R[1, 1], rtol=1e-13)
        ratio.append(R[0, 0])
    ratio = np.array(ratio)
    np.testing.assert_allclose(ratio, params.unsteady.theodorsen(k), rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(ratio - _theodorsen(k))) < 0.02
    assert np.max(np.abs(ratio - _theodorsen(k))) > 1e-3  # an approximation, not the exact C(k)


def _theodorsen_noncirculatory(p: WingParams) -> tuple[np.ndarray, np.ndarray]:
    """``(M_a, C_a)`` from Theodorsen's non-circulatory lift and moment of each plate, in his notation
    (plunge h down, pitch alpha nose up, axis ``a_T`` semi-chords behind the mid-chord), mapped to the
    generalized forces of eq. (16) column by column."""
    bc, xm = (p.a + p.b) / 2, (p.b - p.a) / 2
    a_t = -xm / bc
    pi_rho = 2 * np.pi * p.chi / p.unsteady.lift_slope  # pi rho in the units of eq. (15)

    def forces(qd: np.ndarray, qdd: np.ndarray, u: float) -> np.ndarray:
        Q = np.zeros(4)
        for lam, dz, th in ((1.0, np.array([p.gamma1, 0, 0, 0]), 2), (p.l, np.array([1.0, p.gamma2, 0, 0]), 3)):
            hdd, ad, add = -dz @ qdd, -qd[th], -qdd[th]  # h = -z, alpha = -theta (no hd term)
            L = pi_rho * bc**2 * (hdd + u * ad - bc * a_t * add)  # lift, up
            Mn = pi_rho * bc**2 * (bc * a_t * hdd - u * bc * (0.5 - a_t) * ad - bc**2 * (1 / 8 + a_t**2) * add)
            Q += lam * (L * dz)  # a lift up does work on z
            Q[th] += lam * (-Mn)  # a nose-up moment does negative work on theta (nose down)
        return Q

    eye = np.eye(4)
    Ma = -np.column_stack([forces(np.zeros(4), e, 0.0) for e in eye])
    Ca = -np.column_stack([forces(e, np.zeros(4), 1.0) for e in eye])
    return Ma, Ca


def _interconnection(p: WingParams, u: float) -> control.StateSpace:
    """The unsteady wing built independently: the structure with the lift as an input, the lag filters
    written out from Jones' constants, joined by python-control."""
    lag = p.unsteady
    s, l, xw = p.a + p.b, p.l, lag.downwash_x
    M = mass_matrix(p)
    C0 = np.diag([p.c1, p.c2, p.d1, p.d2])
    if lag.apparent_mass:
        Ma, Ca = _theodorsen_noncirculatory(p)
        M, C0 = M + Ma, C0 + u * Ca
    Minv = np.linalg.inv(M)
    K0 = np.diag([p.k1, p.k2, p.g1, p.g2])
    # generalized forces of a lift F_1 at (-xi, gamma1) and F_2 at (-xi, l1 + gamma2), eqs. (9)-(10)
    E = np.array([[p.gamma1, 1.0], [0.0, p.gamma2], [-p.xi, 0.0], [0.0, -p.xi]])
    # structure: inputs [F1, F2, tau (4), w], outputs the downwash v_i = u theta_i + h_i' - w
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-Minv @ K0, -Minv @ C0]])
    B = np.zeros((8, 7))
    B[4:, :2] = Minv @ E
    B[4:, 2:6] = Minv
    Cv = np.zeros((2, 8))
    Cv[0, 2], Cv[1, 3] = u, u
    Cv[0, 4], Cv[0, 6] = p.gamma1, xw  # h1' = gamma1 phi1' + x theta1'
    Cv[1, 4], Cv[1, 5], Cv[1, 7] = 1.0, p.gamma2, xw  # h2' = phi1' + gamma2 phi2' + x theta2'
    Dv = np.zeros((2, 7))
    Dv[:, 6] = -1.0
    structure = control.ss(A, B, Cv, Dv, inputs=["F1", "F2", "t1", "t2", "t3", "t4", "w"], outputs=["v1", "v2"])
    # F_i = -chi (a + b) lambda_i u [(1 - A1 - A2) v_i + A1 z_i1 + A2 z_i2],  z_ij' = (2 u b_j / s) (v_i - z_ij)
    filters = []
    for i, lam in enumerate((1.0, l)):
        q = -p.chi * s * lam * u
        rates = 2.0 * u / s * np.array([lag.b1, lag.b2])
        filters.append(
            control.ss(
                np.diag(-rates),
                rates[:, None],
                [[q * lag.A1, q * lag.A2]],
                [[q * (1 - lag.A1 - lag.A2)]],
                inputs=[f"v{i + 1}"],
                outputs=[f"F{i + 1}"],
            )
        )
    return control.interconnect([structure, *filters], inplist=["t1", "t2", "t3", "t4", "w"], outlist=["v1", "v2"])


@pytest.mark.parametrize(
    "params",
    [
        FIG2,
        ODD,
        ODD.replace(unsteady=UnsteadyLift()),
        ODD.replace(unsteady=UnsteadyLift(apparent_mass=True, lift_slope=5.5)),
    ],
)
@pytest.mark.parametrize("u", [0.0, 0.35, 2.2])
def test_augmented_model_equals_an_independent_interconnection(params: WingParams, u: float) -> None:
    ref = _interconnection(params, u)
    ss = state_space(params, u)
    assert ss.A.shape == (12, 12) and n_state(params) == 12
    assert state_names(params)[8:] == LAG_NAMES
    np.testing.assert_allclose(ss.A, ref.A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.hstack([ss.B, ss.G]), ref.B, rtol=1e-12, atol=1e-12)


def test_zero_order_hold_of_twelve_states_is_exact() -> None:
    ss = state_space(ODD, 0.8)
    d = ss.discretize(0.1)
    n = 12
    aug = np.zeros((n + 5, n + 5))
    aug[:n, :n], aug[:n, n : n + 4], aug[:n, n + 4 :] = ss.A, ss.B, ss.G
    E = scipy.linalg.expm(aug * 0.1)
    np.testing.assert_allclose(d.Ad, E[:n, :n], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(np.hstack([d.Bd, d.Gd]), E[:n, n:], rtol=1e-13, atol=1e-15)
    # the batched path (a stack of wings) gives the same
    stack = np.stack([ss.A, state_space(FIG2, 1.1).A])
    Ad, Bd = discretize(stack, np.stack([ss.B, ss.B]), 0.1)
    np.testing.assert_allclose(Ad[0], d.Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd[0], d.Bd, rtol=1e-12, atol=1e-14)


def test_fast_lags_tend_to_the_quasi_steady_speeds() -> None:
    for base in ("fig2", "fig3"):
        qs = critical_speeds(get_preset(base, aero="quasi-steady"))
        errors = []
        for rate in (3.0, 30.0, 300.0):
            p = get_preset(base, aero="unsteady", unsteady=UnsteadyLift(b1=rate, b2=rate * 6.6))
            cs = critical_speeds(p)
            errors.append(abs(cs.flutter_speed - qs.flutter_speed))
            assert cs.divergence_speed == qs.divergence_speed
            # (the sign of det A near zero resolves to ~1e-13 of the largest |s|: the fast lags set that scale)
            assert cs.divergence_speed_numeric == pytest.approx(qs.divergence_speed_numeric, rel=1e-7)
        assert errors[0] > errors[1] > errors[2]
        assert errors[2] < 1e-3 * qs.flutter_speed


def test_critical_speeds_track_the_structural_modes() -> None:
    for p in (FIG2, FIG3):
        cs = critical_speeds(p)
        qs = critical_speeds(p.replace(aero="quasi-steady"))
        # the lag eigenvalues are 0 at u = 0 (frozen wake) and stable above: never an instability
        assert cs.flutter_speed is not None and cs.flutter_speed > 1.0
        assert cs.divergence_speed == qs.divergence_speed
        assert abs(cs.critical_eigenvalue.real) < 1e-9
        assert sum(cs.dof_energy_share.values()) == pytest.approx(1.0)
        sweep = eigen_sweep(p, np.linspace(0.0, 0.99 * cs.critical_speed, 200))
        assert sweep.eigenvalues.shape == (200, 12)
        lag = np.abs(sweep.eigenvalues[0]) < 1e-12  # the four branches that start at the frozen wake
        assert lag.sum() == 4
        assert np.all(sweep.eigenvalues[1:, lag].real < 0)
        assert np.all(sweep.max_growth_rate[1:] < 0)
    # the flutter mode of fig2 (above divergence) is the structural pair found by the quasi-steady law too
    u_f = critical_speeds(FIG2).flutter_speed
    s = np.linalg.eigvals(state_space(FIG2, u_f).A)
    top = s[np.argmax(np.where(s.imag > 0, s.real, -np.inf))]
    assert top.imag > 0.5 and abs(top.real) < 1e-8


def test_sampled_analysis_of_the_unsteady_wing() -> None:
    cont = critical_speeds(FIG3)
    sampled = critical_speeds(FIG3, dt=0.05)
    assert sampled.flutter_speed == pytest.approx(cont.flutter_speed, rel=1e-6)


def test_downwash_point_enters_through_the_pitch_rate() -> None:
    base = critical_speeds(FIG2).flutter_speed
    three_quarter = FIG2.replace(unsteady=UnsteadyLift(downwash_x=FIG2.b - (FIG2.a + FIG2.b) / 4))
    moved = critical_speeds(three_quarter).flutter_speed
    assert moved is not None and abs(moved - base) > 1e-3


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(A1=-0.1), r"unsteady\.A1 must be >= 0"),
        (dict(A2=1.5), r"unsteady\.A2 must be >= 0 and <= 1"),
        (dict(A1=0.6, A2=0.5), r"unsteady\.A1 \+ unsteady\.A2 must be <= 1"),
        (dict(b1=0.0), r"unsteady\.b1 must be > 0"),
        (dict(b2=float("inf")), r"unsteady\.b2"),
    ],
)
def test_bad_lag_constants_are_named(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        UnsteadyLift(**kwargs)


def test_bad_downwash_point_and_settings_are_named() -> None:
    with pytest.raises(InvalidParameterError, match=r"unsteady\.downwash_x must be >= -0\.25 and <= 0\.25"):
        get_preset("fig2", aero="unsteady", unsteady=UnsteadyLift(downwash_x=0.3))
    with pytest.raises(InvalidParameterError, match="unsteady must be an UnsteadyLift"):
        get_preset("fig2", unsteady=0.5)
    with pytest.raises(InvalidParameterError, match="aero must be one of"):
        get_preset("fig2", aero="theodorsen")


def test_settings_round_trip_and_show_only_when_used() -> None:
    assert WingParams(**ODD.to_dict()) == ODD
    assert json.loads(json.dumps(ODD.to_dict()))["unsteady"]["b2"] == 0.45
    assert "unsteady" not in get_preset("fig2").to_dict()
    assert "unsteady" not in repr(get_preset("fig2")) and "UnsteadyLift(A1=0.2" in repr(ODD)


def test_unsteady_lift_has_no_single_plunge_sign() -> None:
    """(The unlinearized dynamics take the lag states: ``tests/test_nonlinear_unsteady.py``.)"""
    with pytest.raises(InvalidParameterError, match=r"aero='unsteady' has no single plunge-rate sign"):
        plunge_sign(FIG2)
    assert plunge_sign(FIG2.replace(aero="quasi-steady")) == -1.0


def test_second_order_rows_hold_the_direct_part_of_the_lift() -> None:
    from flutter_env.model import damping_matrix, stiffness_matrix

    qs = FIG2.replace(aero="quasi-steady")
    for fn in (damping_matrix, stiffness_matrix):
        aero_un = fn(FIG2, 0.7) - fn(FIG2, 0.0)
        aero_qs = fn(qs, 0.7) - fn(qs, 0.0)
        np.testing.assert_allclose(aero_un, 0.5 * aero_qs, rtol=1e-14, atol=1e-16)  # phi(0) = 1/2
    A = state_space(FIG2, 0.7).A
    assert np.all(A[:N_DOF, 8:] == 0)


def test_cli_analyze_prints_the_unsteady_critical_speeds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--preset", "fig3", "--aero", "unsteady", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    cs = critical_speeds(FIG3)
    assert out["flutter_speed"] == cs.flutter_speed and out["params"]["aero"] == "unsteady"
    assert out["instability"] == "divergence"
    assert main(["analyze", "--preset", "fig2", "--aero", "unsteady", "--lag", "b1=0.1", "A2=0.3"]) == 0
    text = capsys.readouterr().out
    assert "UnsteadyLift(A1=0.165, b1=0.1, A2=0.3" in text and "flutter speed" in text
    assert main(["analyze", "--preset", "fig2", "--aero", "unsteady", "--lag", "apparent_mass=true", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"]["unsteady"]["apparent_mass"] is True
    heavy = critical_speeds(FIG2.replace(unsteady=UnsteadyLift(apparent_mass=True)))
    assert out["flutter_speed"] == heavy.flutter_speed
    with pytest.raises(SystemExit):
        main(["analyze", "--aero", "unsteady", "--lag", "apparent_mass=maybe"])
    with pytest.raises(SystemExit):
        main(["analyze", "--lag", "b1=0.1"])  # needs --aero unsteady
    assert "needs --aero unsteady" in capsys.readouterr().err


def test_apparent_mass_is_theodorsens_noncirculatory_force() -> None:
    p = ODD.replace(unsteady=UnsteadyLift(apparent_mass=True))
    Ma, Ca = apparent_mass_matrices(p)
    ref_M, ref_C = _theodorsen_noncirculatory(p)
    np.testing.assert_allclose(Ma, ref_M, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(Ca, ref_C, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(Ma, Ma.T, rtol=0, atol=1e-16)
    assert np.linalg.eigvalsh(Ma).min() > -1e-15
    # off by default: the same wing without it has no trace of it
    plain = state_space(ODD, 0.9).A
    assert not np.allclose(state_space(p, 0.9).A, plain)
    np.testing.assert_array_equal(
        state_space(
            ODD.replace(unsteady=UnsteadyLift(A1=0.2, b1=0.07, A2=0.3, b2=0.45, downwash_x=0.1, apparent_mass=False)),
            0.9,
        ).A,
        plain,
    )
    with pytest.raises(InvalidParameterError, match=r"unsteady\.apparent_mass must be True or False"):
        UnsteadyLift(apparent_mass=1)
    with pytest.raises(InvalidParameterError, match=r"unsteady\.lift_slope must be > 0"):
        UnsteadyLift(lift_slope=0.0)
    # the presets' plates are light against the air they carry: the flutter speed moves a little
    base, heavy = critical_speeds(FIG2), critical_speeds(FIG2.replace(unsteady=UnsteadyLift(apparent_mass=True)))
    assert heavy.flutter_speed != base.flutter_speed
    assert heavy.flutter_speed == pytest.approx(base.flutter_speed, rel=0.2)


def test_batched_analyses_keep_the_lift_law() -> None:
    from flutter_env.analysis import flutter_speed_distribution, stability_map

    smap = stability_map(FIG3, ("k1", [0.8, 1.0]), ("g1", [0.1]))
    assert smap.flutter_speed[0, 1] == pytest.approx(critical_speeds(FIG3).flutter_speed, rel=1e-9)
    qs = FIG3.replace(aero="quasi-steady")  # (the map used to build every wing with the paper's law)
    assert stability_map(qs, ("k1", [1.0]), ("g1", [0.1])).flutter_speed[0, 0] == pytest.approx(
        critical_speeds(qs).flutter_speed, rel=1e-9
    )
    dist = flutter_speed_distribution(FIG2, {"k1": 0.1}, 3, seed=1, speeds=[1.0, 2.0])
    for wing, u_f in zip(dist.params, dist.flutter_speed, strict=True):
        assert wing.aero == "unsteady"
        assert u_f == pytest.approx(critical_speeds(wing).flutter_speed, rel=1e-9)
