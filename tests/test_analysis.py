"""Eigen-analysis: sweeps, branch tracking, mode character, critical speeds, maps."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from flutter_env import analysis
from flutter_env.analysis import (
    critical_speeds,
    divergence_speed,
    eigen_sweep,
    eigenvalue_derivatives,
    flutter_speed,
    stability_map,
    track_branches,
)
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.model import discretize, input_matrix, mass_matrix, state_matrix, stiffness_matrix
from flutter_env.params import PRESETS, get_preset

FIG2, FIG3 = PRESETS["fig2"], PRESETS["fig3"]


def _sequential_reference(ev: np.ndarray) -> np.ndarray:
    """Independent tracker: optimal assignment step by step against a linear prediction."""
    out = np.empty_like(ev)
    out[0] = ev[0][np.lexsort((ev[0].real, -ev[0].imag))]
    for t in range(1, len(ev)):
        pred = out[t - 1] if t == 1 else 2 * out[t - 1] - out[t - 2]
        cost = np.abs(pred[:, None] - ev[t][None, :])
        _, cols = scipy.optimize.linear_sum_assignment(cost)
        out[t] = ev[t][cols]
    return out


def _assert_same_branches(a: np.ndarray, b: np.ndarray, atol: float, met: float = 0.05) -> None:
    """``a`` and ``b`` (n_u, n) are the same branches, except that branches that have met (come within
    ``met`` of each other, e.g. a complex pair coalescing on the real axis, where either continuation
    is right and rounding picks one) may continue swapped among themselves."""
    assert a.shape == b.shape
    gap = np.abs(a[:, :, None] - a[:, None, :])  # (n_u, n, n) distances between a's branches
    closest = np.minimum.accumulate(gap, axis=0)  # ... the closest they have come so far
    for t in np.flatnonzero(~np.all(np.abs(a - b) <= atol, axis=1)):
        cols = np.flatnonzero(np.abs(a[t] - b[t]) > atol)
        np.testing.assert_allclose(np.sort_complex(a[t, cols]), np.sort_complex(b[t, cols]), atol=atol)
        assert len(cols) >= 2 and closest[t][np.ix_(cols, cols)][~np.eye(len(cols), dtype=bool)].max() < met, (
            f"branches {cols.tolist()} differ at row {t} without having met"
        )


@pytest.mark.parametrize("params", [FIG2, FIG3], ids=["fig2", "fig3"])
def test_tracking_agrees_with_sequential_assignment_and_is_continuous(params) -> None:
    u = np.linspace(0, 2.5, 2001)
    sweep = eigen_sweep(params, u)
    ref = _sequential_reference(np.linalg.eigvals(state_matrix(params, u)))
    _assert_same_branches(sweep.eigenvalues, ref, atol=1e-12)
    # continuity: the largest step of any branch (near an exceptional point, where
    # eigenvalues move like a square root) is resolved by a 1000x finer grid into
    # small steps that end where the coarse branch ends.
    steps = np.abs(np.diff(sweep.eigenvalues, axis=0))
    t, b = np.unravel_index(steps.argmax(), steps.shape)
    fine = eigen_sweep(params, np.linspace(u[t], u[t + 1], 1001))
    bf = np.argmin(np.abs(fine.eigenvalues[0] - sweep.eigenvalues[t, b]))
    assert abs(fine.eigenvalues[-1, bf] - sweep.eigenvalues[t + 1, b]) < 1e-12
    assert np.abs(np.diff(fine.eigenvalues[:, bf])).max() < 0.1 * steps[t, b]


def test_tracking_passes_through_a_crossing() -> None:
    """Two straight lines that cross, shuffled per row: the tracker keeps the lines."""
    rng = np.random.default_rng(0)
    s = np.linspace(-1, 1, 401)
    lines = np.stack([s + 1j * s, -s + 1j * s + 0.0, 3 + 0j * s, -3 + 0.1j * s], axis=1)
    shuffled = np.array([row[rng.permutation(4)] for row in lines])
    perm = track_branches(shuffled)
    tracked = np.take_along_axis(shuffled, perm, axis=1)
    for col in range(4):
        assert any(np.allclose(tracked[:, col], lines[:, k]) for k in range(4))


def test_frequency_and_damping_follow_control_damp() -> None:
    sweep = eigen_sweep(FIG3, [0.0, 0.3, 1.0])
    for i, u in enumerate(sweep.flow_speed):
        sys = control.ss(state_matrix(FIG3, u), np.zeros((8, 1)), np.eye(8), 0)
        wn, zeta, poles = control.damp(sys, doprint=False)
        order = np.argsort(poles.real + 1e-3 * poles.imag)
        mine = np.argsort(sweep.eigenvalues[i].real + 1e-3 * sweep.eigenvalues[i].imag)
        np.testing.assert_allclose(sweep.natural_frequency[i][mine], wn[order], rtol=1e-10)
        np.testing.assert_allclose(sweep.damping_ratio[i][mine], zeta[order], rtol=1e-9, atol=1e-12)


def test_mode_character_equals_full_eigendecomposition() -> None:
    params = FIG2.replace(l=1.4, a=0.35, b=0.15, gamma2=1.0)
    u = np.linspace(0, 2, 301)
    sweep = eigen_sweep(params, u)
    shares = sweep.dof_energy
    assert shares.shape == (301, 8, 4)
    np.testing.assert_allclose(shares.sum(axis=-1), 1.0, atol=1e-12)
    # reference: np.linalg.eig, energy M_jj |v'_j|^2 + S_jj |v_j|^2, matched by eigenvalue
    from flutter_env.model import mass_matrix, structural_stiffness

    md, sd = np.diag(mass_matrix(params)), np.diag(structural_stiffness(params))
    for i in (0, 50, 150, 300):
        w, V = np.linalg.eig(state_matrix(params, u[i]))
        E = (md[:, None] * np.abs(V[4:]) ** 2 + sd[:, None] * np.abs(V[:4]) ** 2).T
        E /= E.sum(axis=1, keepdims=True)
        for b in range(8):
            j = np.argmin(np.abs(w - sweep.eigenvalues[i, b]))
            np.testing.assert_allclose(shares[i, b], E[j], atol=1e-7)


def test_decoupled_structure_has_pure_modes() -> None:
    """Without flow and with a = b, bending and torsion decouple: shares are 0 or 1."""
    sweep = eigen_sweep(FIG2, [0.0])
    np.testing.assert_allclose(np.sort(sweep.bending_share[0]), [0] * 4 + [1] * 4, atol=1e-12)
    np.testing.assert_allclose(sweep.bending_share + sweep.torsion_share, 1.0)


def test_divergence_speed_is_eq19_and_K_is_singular_there() -> None:
    for p in (FIG2, FIG3, FIG2.replace(l=0.6, gamma2=0.3)):
        s = p.a + p.b
        expected = min(math.sqrt(p.g1 / (p.chi * p.xi * s)), math.sqrt(p.g2 / (p.chi * p.xi * p.l * s)))
        assert divergence_speed(p) == pytest.approx(expected, rel=1e-15)
        K = stiffness_matrix(p, expected)
        assert np.linalg.svd(K, compute_uv=False).min() < 1e-12
        cs = critical_speeds(p, u_max=5)
        assert cs.divergence_speed_numeric == pytest.approx(expected, abs=1e-10)


def test_no_divergence_behind_the_axis() -> None:
    assert divergence_speed(FIG2.replace(xi=-0.1)) is None
    assert divergence_speed(FIG2.replace(chi=0.0)) is None


@pytest.mark.parametrize("params", [FIG2, FIG3], ids=["fig2", "fig3"])
def test_flutter_speed_is_a_root_to_1e10(params) -> None:
    cs = critical_speeds(params, u_max=2.5)
    uf = cs.flutter_speed
    assert uf is not None and cs.instability == "flutter"

    def growth(u: float) -> float:
        ev = np.linalg.eigvals(state_matrix(params, u))
        return ev[np.abs(ev.imag) > 1e-6].real.max()

    assert growth(uf - 1e-10) < 0 < growth(uf + 1e-10)
    ref = scipy.optimize.brentq(growth, 0.05, 0.5, xtol=1e-14)
    assert uf == pytest.approx(ref, abs=1e-10)
    assert flutter_speed(params) == pytest.approx(uf, abs=1e-11)
    assert cs.flutter_frequency == pytest.approx(abs(cs.critical_eigenvalue.imag), rel=1e-6)
    assert cs.dominant_dofs[0] in ("phi1", "phi2")


def test_no_instability_says_so() -> None:
    still = FIG2.replace(chi=0.0)
    cs = critical_speeds(still, u_max=5)
    assert cs.flutter_speed is None and cs.divergence_speed is None
    assert cs.critical_speed is None and cs.instability is None and cs.dominant_dofs == ()
    assert "no instability up to u_max = 5" in cs.summary()
    assert flutter_speed(still) is None
    # divergence above u_max is not reported either
    assert critical_speeds(FIG2, u_max=2.0).divergence_speed is None


def test_divergence_first_when_flutter_is_damped_out() -> None:
    stiff = FIG3.replace(c1=2.0, c2=2.0)
    cs = critical_speeds(stiff, u_max=5)
    assert cs.instability == "divergence"
    assert cs.critical_speed == pytest.approx(divergence_speed(stiff))
    assert cs.critical_eigenvalue.imag == 0 and abs(cs.critical_eigenvalue) < 1e-9
    # theta2 diverges first (g2 / l < g1); its static shape also bends the plates through the
    # aerodynamic stiffness, but leaves theta1 at rest.
    assert "theta2" in cs.dominant_dofs and cs.dof_energy_share["theta1"] < 1e-12
    assert cs.flutter_speed is None or cs.flutter_speed > cs.critical_speed


def _lqr_gain(params, u: float) -> np.ndarray:
    A = state_matrix(params, u)
    B = input_matrix(params)
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(8), 0.1 * np.eye(4))
    return np.linalg.solve(0.1 * np.eye(4), B.T @ P)


@pytest.mark.slow
def test_closed_loop_with_zero_gain_is_the_open_loop() -> None:
    u = np.linspace(0, 2, 101)
    open_ = eigen_sweep(FIG2, u)
    zero = eigen_sweep(FIG2, u, gain=np.zeros((4, 8)))
    np.testing.assert_allclose(zero.eigenvalues, open_.eigenvalues, atol=1e-12)
    sampled = eigen_sweep(FIG2, u, gain=np.zeros((4, 8)), dt=0.1)
    np.testing.assert_allclose(sampled.eigenvalues, open_.eigenvalues, atol=1e-9)
    cs = critical_speeds(FIG2, gain=np.zeros((4, 8)), dt=0.1, u_max=2.5)
    assert cs.flutter_speed == pytest.approx(critical_speeds(FIG2).flutter_speed, abs=1e-9)


@pytest.mark.slow
def test_closed_loop_feedback_raises_the_flutter_speed() -> None:
    uf = critical_speeds(FIG2).flutter_speed
    K = _lqr_gain(FIG2, 2 * uf)
    sweep = eigen_sweep(FIG2, [2 * uf], gain=K)
    assert sweep.max_growth_rate[0] < 0
    cs = critical_speeds(FIG2, gain=K, u_max=5)
    assert cs.closed_loop and (cs.critical_speed is None or cs.critical_speed > 2 * uf)
    # scheduled gain: a callable of u
    sched = critical_speeds(FIG2, gain=lambda u: _lqr_gain(FIG2, u), u_max=2.0, n_grid=41)
    assert sched.critical_speed is None or sched.critical_speed > 2 * uf
    # sampled-data loop: a gain designed on the zero-order-hold model (discrete Riccati)
    from flutter_env.model import state_space

    d = state_space(FIG2, 2 * uf).discretize(0.1)
    P = scipy.linalg.solve_discrete_are(d.Ad, d.Bd, 0.1 * np.eye(8), 0.01 * np.eye(4))
    Kd = np.linalg.solve(0.01 * np.eye(4) + d.Bd.T @ P @ d.Bd, d.Bd.T @ P @ d.Ad)
    sampled = eigen_sweep(FIG2, [2 * uf], gain=Kd, dt=0.1)
    z = np.linalg.eigvals(d.Ad - d.Bd @ Kd)
    np.testing.assert_allclose(np.sort_complex(sampled.discrete_eigenvalues[0]), np.sort_complex(z))
    np.testing.assert_allclose(np.sort_complex(sampled.eigenvalues[0]), np.sort_complex(np.log(z) / 0.1))
    assert sampled.max_growth_rate[0] < 0
    # the continuous high-gain design, sampled at dt = 0.1, is not stabilizing: the two differ
    assert eigen_sweep(FIG2, [2 * uf], gain=K, dt=0.1).max_growth_rate[0] > 0


def test_gain_validation() -> None:
    with pytest.raises(InvalidParameterError, match=r"gain K must be \(4, 8\), got \(4, 7\)"):
        eigen_sweep(FIG2, [0.1], gain=np.zeros((4, 7)))
    with pytest.raises(InvalidParameterError, match=r"gain K must be \(2, 8\).* at u = 0.1"):
        eigen_sweep(FIG2, [0.1], gain=lambda u: np.zeros((4, 8)), actuated=("phi1", "theta1"))
    with pytest.raises(InvalidParameterError, match="flow_speeds must be a non-empty 1-D"):
        eigen_sweep(FIG2, [[0.1]])
    with pytest.raises(InvalidParameterError, match="u_max must be > 0"):
        critical_speeds(FIG2, u_max=-1)
    with pytest.raises(InvalidParameterError, match="dt must be > 0"):
        critical_speeds(FIG2, gain=np.zeros((4, 8)), dt=0.0)
    with pytest.raises(ParameterTypeError, match="dt must be a real number"):
        eigen_sweep(FIG2, [0.1], gain=np.zeros((4, 8)), dt="0.1")
    with pytest.raises(InvalidParameterError, match="n_grid must be an integer >= 2"):
        critical_speeds(FIG2, n_grid=1)


def test_stability_map_equals_pointwise_analysis() -> None:
    k1 = np.array([0.05, 0.2, 0.8])
    g1 = np.array([0.3, 1.5])
    smap = stability_map(FIG2, ("k1", k1), ("g1", g1), u_max=3.0)
    assert smap.critical_speed.shape == (2, 3)
    for i, gv in enumerate(g1):
        for j, kv in enumerate(k1):
            cs = critical_speeds(FIG2.replace(k1=kv, g1=gv), u_max=3.0, n_grid=101)
            assert smap.critical_speed[i, j] == pytest.approx(cs.critical_speed, abs=1e-10)
            assert smap.instability[i, j] == cs.instability
    with pytest.raises(TypeError, match="unknown parameter 'kk'"):
        stability_map(FIG2, ("kk", k1), ("g1", g1))
    with pytest.raises(InvalidParameterError, match="g1 must be > 0"):
        stability_map(FIG2, ("k1", k1), ("g1", [0.0, 1.0]))


# ----------------------------------------------------------------------------------------------
# Robust crossing search: relative tolerances, adaptive refinement
# ----------------------------------------------------------------------------------------------

#: fig2's flutter speed with the default lift law (the documented value, to 1e-12).
FIG2_FLUTTER = 0.15175129041344923


def test_preset_flutter_speed_keeps_its_accuracy() -> None:
    cs = critical_speeds(FIG2)
    assert cs.flutter_speed == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    assert flutter_speed(FIG2) == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    assert "flutter speed      u_f   = 0.1517512904\n" in cs.summary()  # what `flutter-env analyze` prints


@pytest.mark.parametrize("n_grid", [201, 2], ids=["default-grid", "two-point-grid"])
def test_fig2_up_to_u_1000_reports_its_flutter_speed(n_grid: int) -> None:
    """The flutter band (0.152 .. 1.27) is narrower than a linear grid step of 5 over 0..1000.

    With ``n_grid = 2`` the grid is just (0, 1000): the refinement alone finds the band.
    """
    cs = critical_speeds(FIG2, u_max=1000, n_grid=n_grid)
    assert cs.instability == "flutter"
    assert cs.flutter_speed == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    assert cs.divergence_speed_numeric == pytest.approx(divergence_speed(FIG2), abs=1e-10)
    assert flutter_speed(FIG2, u_max=1000, n_grid=n_grid) == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    # the sampled loop (zero gain: the open loop through a zero-order hold; its matrix
    # exponential overflows long before u = 1000 with two grid points) and a scheduled gain
    sampled = critical_speeds(FIG2, gain=np.zeros((4, 8)), dt=0.1, u_max=1000 if n_grid > 2 else 20, n_grid=n_grid)
    assert sampled.flutter_speed == pytest.approx(FIG2_FLUTTER, abs=1e-10)
    scheduled = critical_speeds(FIG2, gain=lambda u: np.zeros((4, 8)), u_max=1000, n_grid=n_grid)
    assert scheduled.flutter_speed == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    smap = stability_map(FIG2, ("k1", [0.1, 0.3]), ("g1", [1.0]), u_max=1000, n_grid=n_grid)
    assert smap.flutter_speed[0, 0] == pytest.approx(FIG2_FLUTTER, abs=1e-12)
    other = critical_speeds(FIG2.replace(k1=0.3), u_max=1000, n_grid=n_grid).flutter_speed
    assert smap.flutter_speed[0, 1] == pytest.approx(other, abs=1e-12)


def test_summary_reports_flutter_up_to_u_1000() -> None:
    """``flutter-env analyze --preset fig2 --u-max 1000`` used to print "flutter speed none"."""
    out = critical_speeds(FIG2, u_max=1000).summary()
    assert "flutter speed      u_f   = 0.1517512904\n" in out
    assert "first instability: flutter at u = 0.1517512904" in out


def test_search_at_large_speeds_terminates_with_a_relative_bracket() -> None:
    """chi = 1e-8 moves divergence to u = 28284, where adjacent floats are 3.6e-12 apart.

    An absolute bracket of 1e-12 can never be reached there (the search used to hang).
    """
    weak = get_preset("fig2", chi=1e-8)
    cs = critical_speeds(weak, u_max=1e5)
    expected = divergence_speed(weak)
    assert expected == pytest.approx(28284.27, rel=1e-6)
    assert cs.divergence_speed_numeric == pytest.approx(expected, rel=1e-11)
    assert cs.instability == "divergence" and cs.critical_speed == expected
    assert cs.flutter_speed is None  # no oscillatory eigenvalue ever grows for so weak a flow
    growth = eigen_sweep(weak, np.geomspace(1e-3, 1e5, 2001)).eigenvalues
    assert (growth[np.abs(growth.imag) > 1e-6].real < 0).all()
    # a sign change of det A right at the reported speed
    dets = [np.linalg.det(state_matrix(weak, u)) for u in expected * (1 + np.array([-1e-9, 1e-9]))]
    assert dets[0] > 0 > dets[1]
    assert "first instability: divergence at u = 28284.27124" in cs.summary()


def _step_gain(u_step: float, calls: list[float]):
    """A closed loop (fig2, all four actuated) that flutters exactly from ``u_step`` on: the first mode's
    damping jumps from 0.2 to -0.2 there (``T`` as in ``_modes`` below); records the speeds it is called at."""
    M = mass_matrix(FIG2)

    def gain(u: float) -> np.ndarray:
        calls.append(u)
        d = -0.2 if u >= u_step else 0.2
        T = np.hstack([-np.diag([1.0, 2.0, 3.0, 4.0]), -np.diag([d, 0.2, 0.2, 0.2])])
        return M @ (state_matrix(FIG2, u)[4:] - T)

    return gain


def test_root_search_of_a_flag_flipping_between_adjacent_floats() -> None:
    """The flag flips between 1e5 and the next float: the reported speed brackets it to 1e-12."""
    u0, calls = 1e5, []
    cs = critical_speeds(FIG2, gain=_step_gain(float(np.nextafter(u0, np.inf)), calls), u_max=2e5, n_grid=21)
    assert cs.instability == "flutter"
    assert abs(cs.flutter_speed - u0) <= 1e-12 * u0


def test_root_search_ends_where_no_relative_tolerance_can_be_met() -> None:
    """A crossing at the smallest positive float: the bracket [0, x] never gets narrower than 1e-12 x,
    so the search must end on its step limit (a few hundred steps), with a speed that is 0 to rounding."""
    calls: list[float] = []
    tiny = float(np.nextafter(0.0, 1.0))
    cs = critical_speeds(FIG2, gain=_step_gain(tiny, calls), u_max=1.0, n_grid=11)
    assert cs.instability == "flutter"
    assert 0.0 < cs.flutter_speed < 1e-80
    assert len(calls) < 1500


# A closed loop whose eigenvalues are placed at will: with all four coordinates actuated,
# the gain K(u) = M (A(u)[4:] - T(u)) turns A(u) - B K(u) into [[0, I], T(u)].
BAND = (500.0, 500.001)


def _placed_gain(lower_block):
    M = mass_matrix(FIG2)

    def gain(u: float) -> np.ndarray:
        return M @ (state_matrix(FIG2, u)[4:] - lower_block(u))

    return gain


def _band_shape(u: float, width: float = 5.0) -> float:
    """Smooth dip, negative exactly on BAND, tending to 1 away from it over ``width``."""
    c, w = 0.5 * (BAND[0] + BAND[1]), 0.5 * (BAND[1] - BAND[0])
    return ((u - c) ** 2 - w**2) / ((u - c) ** 2 + width**2)


def _modes(k: list[float], d: list[float]) -> np.ndarray:
    """``T`` for decoupled modes ``s^2 + d_j s + k_j = 0``."""
    return np.hstack([-np.diag(k), -np.diag(d)])


def _flutter_band_gain():
    # Re s = -d/2 for the first mode (|s| = 1): flutter exactly where the damping is negative
    return _placed_gain(lambda u: _modes([1.0, 2.0, 3.0, 4.0], [_band_shape(u), 0.2, 0.2, 0.2]))


def _divergence_band_gain():
    # s^2 + s + k: a real eigenvalue ~ -k crosses zero where the stiffness is negative
    return _placed_gain(lambda u: _modes([0.2 * _band_shape(u), 2.0, 3.0, 4.0], [1.0, 0.2, 0.2, 0.2]))


@pytest.mark.parametrize("kind", ["flutter", "divergence"])
def test_an_unstable_band_1e3_wide_at_u_500_is_found(kind: str) -> None:
    """The band is 1e-3 wide, the grid step near u = 500 about 15: only the refinement finds it."""
    gain = _flutter_band_gain() if kind == "flutter" else _divergence_band_gain()
    # the family is what it claims: unstable inside the band only
    inside = np.mean(BAND)
    probe = eigen_sweep(FIG2, [BAND[0] - 1e-4, inside, BAND[1] + 1e-4, 1.0, 999.0], gain=gain)
    assert probe.max_growth_rate[1] > 0
    assert (np.delete(probe.max_growth_rate, 1) < 0).all()
    growing = probe.eigenvalues[1][probe.eigenvalues[1].real > 0]
    assert growing.size == (2 if kind == "flutter" else 1)
    assert np.all(np.abs(growing.imag) > 0.5) == (kind == "flutter")

    cs = critical_speeds(FIG2, gain=gain, u_max=1000)
    assert cs.instability == kind
    assert cs.critical_speed == pytest.approx(BAND[0], rel=1e-9)
    if kind == "flutter":
        assert cs.flutter_speed == cs.critical_speed and cs.divergence_speed is None
        assert cs.flutter_frequency == pytest.approx(1.0, rel=1e-6)
    else:
        assert cs.divergence_speed == cs.divergence_speed_numeric == cs.critical_speed
        assert cs.flutter_speed is None


def test_exhausted_refinement_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(analysis, "REFINE_MAX_ROUNDS", 1)
    with pytest.warns(RuntimeWarning, match="unresolved after 1 refinement rounds"):
        cs = critical_speeds(FIG2, gain=_flutter_band_gain(), u_max=1000)
    assert cs.flutter_speed is None


def test_neutral_loops_are_not_refined_forever() -> None:
    """Eigenvalues resting on the axis (to rounding) are neutral: no crossing, no endless refinement."""
    undamped = FIG2.replace(chi=0.0, c1=0.0, c2=0.0, d1=0.0, d2=0.0)
    cs = critical_speeds(undamped, u_max=1e5)
    assert cs.flutter_speed is None and cs.divergence_speed_numeric is None
    assert np.abs(eigen_sweep(undamped, [0.0, 1e5]).growth_rate).max() < 1e-12
    # a zero eigenvalue at every speed (a mode without stiffness)
    rigid = critical_speeds(
        FIG2, gain=_placed_gain(lambda u: _modes([0.0, 2.0, 3.0, 4.0], [1.0, 0.2, 0.2, 0.2])), u_max=5
    )
    assert rigid.critical_speed is None


@pytest.mark.parametrize(
    ("gain", "dt"),
    [(None, None), ("fixed", None), ("scheduled", None), ("fixed", 0.1), ("scheduled", 0.1)],
)
def test_eigenvalue_derivatives_match_finite_differences(gain: str | None, dt: float | None) -> None:
    """The perturbation formula ``dz/du = w^H M' v / w^H v`` behind the refinement."""
    K = 0.2 * np.arange(32.0).reshape(4, 8) / 32
    g = {None: None, "fixed": K, "scheduled": lambda u: K * (1 + u**2)}[gain]
    u = np.array([0.0, 0.3, 1.1, 2.4])
    s, ds = eigenvalue_derivatives(FIG3, u, gain=g, dt=dt)
    h = 1e-6
    for i, ui in enumerate(u):
        lo, hi = eigen_sweep(FIG3, [max(ui - h, 0.0), ui + h], gain=g, dt=dt).eigenvalues
        # match each eigenvalue to its neighbours on either side
        step = (
            hi[np.argmin(np.abs(hi[None, :] - s[i][:, None]), axis=1)]
            - lo[np.argmin(np.abs(lo[None, :] - s[i][:, None]), axis=1)]
        )
        fd = step / (ui + h - max(ui - h, 0.0))
        np.testing.assert_allclose(ds[i], fd, rtol=1e-4, atol=1e-5)


def test_sampled_loop_is_the_models_zero_order_hold() -> None:
    """The sampled-data matrices come from ``flutter_env.model.discretize`` (Van Loan)."""
    K = 0.1 * np.ones((2, 8))
    u = np.array([0.0, 0.4, 1.7])
    z = eigen_sweep(FIG2, u, gain=K, actuated=("phi1", "theta2"), dt=0.1).discrete_eigenvalues
    B = input_matrix(FIG2, ("phi1", "theta2"))
    A = state_matrix(FIG2, u)
    Ad, Bd = discretize(A, B, 0.1)
    aug = np.zeros((3, 10, 10))
    aug[:, :8, :8], aug[:, :8, 8:] = A * 0.1, B * 0.1
    E = np.stack([scipy.linalg.expm(X) for X in aug])
    for Phi in (Ad - Bd @ K, E[:, :8, :8] - E[:, :8, 8:] @ K):  # Van Loan's and the augmented expm
        expected = np.linalg.eigvals(Phi)
        for i in range(len(u)):  # each expected eigenvalue is one of the sweep's, to rounding
            assert np.abs(expected[i][:, None] - z[i][None, :]).min(axis=1).max() < 1e-12
    assert np.abs(np.linalg.eigvals(Ad - Bd @ (1.01 * K))[1][:, None] - z[1][None, :]).min(axis=1).max() > 1e-6


def test_flutter_speed_distribution_equals_the_pointwise_analysis() -> None:
    from flutter_env.analysis import flutter_speed_distribution

    spreads = {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}
    dist = flutter_speed_distribution(FIG2, spreads, 12, seed=3, speeds=[0.1, 0.15, 0.2, 0.3])
    assert len({w.k1 for w in dist.params}) == 12
    for i, wing in enumerate(dist.params):
        cs = critical_speeds(wing)
        assert cs.flutter_speed == pytest.approx(dist.flutter_speed[i], rel=1e-9)
        assert cs.divergence_speed == pytest.approx(dist.divergence_speed[i], rel=1e-12)
    # the share of stable draws at a speed is the share whose every eigenvalue has Re s < 0 there
    direct = [
        np.mean([np.linalg.eigvals(state_matrix(w, u)).real.max() < 0 for w in dist.params])
        for u in (0.1, 0.15, 0.2, 0.3)
    ]
    np.testing.assert_allclose(dist.stable_share, direct)
    q = dist.quantiles((0.5,))
    assert q["critical_speed"][0] == np.quantile(dist.critical_speed, 0.5, method="inverted_cdf")


def test_feedback_raises_the_stability_probability() -> None:
    from agents.controllers import LQRController
    from flutter_env.analysis import flutter_speed_distribution
    from flutter_env.plant.config import EnvConfig

    K = LQRController.from_env(EnvConfig(flow_speed=0.3)).K
    kw = {"speeds": [0.3, 0.6], "u_max": 1.0, "n_grid": 21}
    open_loop = flutter_speed_distribution(FIG2, {"k1": 0.2, "c1": 0.5}, 40, seed=1, **kw)
    closed = flutter_speed_distribution(FIG2, {"k1": 0.2, "c1": 0.5}, 40, seed=1, gain=K, dt=0.1, **kw)
    assert open_loop.stable_share[0] < 0.2 and open_loop.stable_share[1] == 0.0
    assert closed.stable_share.min() == 1.0
    assert closed.closed_loop and np.isnan(closed.flutter_speed).all()
    with pytest.raises(ValueError, match="at least one parameter"):
        flutter_speed_distribution(FIG2, {}, 10)
