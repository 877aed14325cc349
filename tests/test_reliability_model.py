"""Issue 30's defects of the model layer: wing draws that ran out of candidates, keyword types, LCO
diagrams of diverging wings."""

from __future__ import annotations

import numpy as np
import pytest

from flutter_env.env import TwoPlateWingEnv
from flutter_env.errors import InvalidParameterError
from flutter_env.params import WingParams, get_preset, valid_wings
from flutter_env.uncertainty import (
    CANDIDATES,
    MIN_VALID_SHARE,
    draw_param_table,
    parse_uncertainty,
    valid_share,
)
from flutter_env.vector_env import TwoPlateWingVectorEnv

XI = WingParams.names().index("xi")


def _is_valid(table: np.ndarray) -> np.ndarray:
    return valid_wings({n: table[:, j] for j, n in enumerate(WingParams.names())})


# ----------------------------------------------------------------------------------------------
# Wing draws: redrawn until valid, deterministically
# ----------------------------------------------------------------------------------------------


def test_a_row_without_a_valid_candidate_is_redrawn_from_its_own_uniforms() -> None:
    """All 8 candidates off the chord (xi = 0.125 f > a = 0.25 for f > 2): the row still gets a valid
    wing, the same alone as in any batch, and another row another wing."""
    nominal = get_preset("fig2")
    spreads = parse_uncertainty({"xi": [0.5, 2.5]})
    U = np.random.default_rng(3).random((6, CANDIDATES))
    U[:4] = 0.8 + 0.2 * U[:4]  # f = 0.5 + 2 U >= 2.1 for every candidate of rows 0..3
    table = draw_param_table(nominal, spreads, U)
    assert _is_valid(table).all()
    assert np.all(table[:, XI] <= nominal.a)
    for row in range(4):
        alone = draw_param_table(nominal, spreads, U[row : row + 1])
        np.testing.assert_array_equal(alone[0], table[row])
        shuffled = draw_param_table(nominal, spreads, U[::-1])
        np.testing.assert_array_equal(shuffled[len(U) - 1 - row], table[row])
    assert len(set(table[:4, XI].tolist())) == 4
    # rows with a valid candidate keep the first one (no redraw)
    f = 0.5 + 2.0 * U[4:]
    first = np.argmax(f <= 2.0, axis=1)
    np.testing.assert_allclose(table[4:, XI], nominal.xi * f[np.arange(2), first], rtol=1e-15)


def test_resets_that_ran_out_of_candidates_fly_a_valid_wing() -> None:
    """Issue 30: ``{"xi": 1.5}`` raised at ``reset(seed=17605)``, ``{"xi": [1.4, 3.4]}`` at seeds 6, 8,
    14, 45 ("none of 8 draws was a valid wing"). Now every reset flies a valid wing, and the vector
    env's sub-env ``i`` seeded ``seed + i`` flies the single env's."""
    env = TwoPlateWingEnv(uncertainty={"xi": 1.5})
    _, info = env.reset(seed=17605)
    print(f"reset(seed=17605) with xi spread 1.5: xi = {info['params'].xi:.6g}")
    assert 0 < info["params"].xi <= info["params"].a
    kw = {"uncertainty": {"xi": [1.4, 3.4]}}
    single = TwoPlateWingEnv(**kw)
    wings = {s: single.reset(seed=s)[1]["params"] for s in (5, 6, 7, 8, 14, 45)}
    assert all(0.175 <= w.xi <= 0.25 for w in wings.values())
    envs = TwoPlateWingVectorEnv(4, **kw)
    _, vinfo = envs.reset(seed=5)  # sub-envs 1 and 3: seeds 6 and 8
    assert list(vinfo["params"]) == [wings[5], wings[6], wings[7], wings[8]]


@pytest.mark.slow
def test_many_vector_episodes_of_a_wide_spread_never_fail() -> None:
    """``{"xi": 1.5}`` (68 % valid): 256 one-step episodes at every other step, 80 steps (about 10,000
    episodes; the former draws raised at step 63), every autoreset a valid wing."""
    envs = TwoPlateWingVectorEnv(256, uncertainty={"xi": 1.5}, episode_length=0.1)
    envs.reset(seed=1)
    n = 0
    for _ in range(80):
        *_, info = envs.step(np.zeros((256, 4)))
        if "params" in info:
            xi = np.array([p.xi for p, m in zip(info["params"], info["_params"], strict=True) if m])
            n += xi.size
            assert np.all((xi > 0) & (xi <= 0.25))
    assert n >= 256 * 39  # autoresets every other step at least


def test_construction_refuses_spreads_with_few_valid_wings() -> None:
    """The valid share is estimated at construction; below MIN_VALID_SHARE the error names the
    spreads and the share."""
    nominal = get_preset("fig2")
    assert valid_share(nominal, parse_uncertainty({"xi": [1.4, 3.4]})) == pytest.approx(0.3, abs=0.02)
    assert valid_share(nominal, parse_uncertainty({"xi": 1.5})) == pytest.approx(0.68, abs=0.02)
    with pytest.raises(
        InvalidParameterError,
        match=r"uncertainty spreads \{'xi': \[2\.5, 3\.0\]\} are too wide: "
        r"an estimated 0\.0% .* at least 5% are needed",
    ):
        TwoPlateWingEnv(uncertainty={"xi": [2.5, 3.0]})
    share = valid_share(nominal, parse_uncertainty({"xi": [1.95, 4.0]}))  # (2 - 1.95) / 2.05 = 2.4 %
    assert 0 < share < MIN_VALID_SHARE
    with pytest.raises(InvalidParameterError, match=rf"an estimated {share:.1%}"):
        TwoPlateWingVectorEnv(2, uncertainty={"xi": [1.95, 4.0]})
    TwoPlateWingEnv(uncertainty={"xi": [1.9, 3.9]})  # 5 %: accepted


# ----------------------------------------------------------------------------------------------
# LCO diagrams of a diverging wing
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_lco_of_a_huge_softening_spring_reports_divergence_not_nan(tmp_path, capsys) -> None:
    """Issue 30: ``lco --cubic-stiffness g1=-1e9`` printed nan amplitudes and "no hysteresis: the sweeps
    agree". The spring moment vanishes at |e| = 3.2e-5 rad: the runs diverge, and the report says so."""
    import warnings

    from flutter_env.commands import main
    from flutter_env.lco import lco_diagram

    d = lco_diagram(get_preset("fig2"), [0.25, 0.38], cubic_stiffness={"g1": -1e9}, t_end=50.0)
    assert d.diverged() == [0.25, 0.38]
    assert d.verdict().startswith("no limit cycle: every run diverged")
    assert "softening spring moment vanishes at |e| = 3.16e-05 rad (g1)" in d.verdict()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (the plot of all-diverged runs warned of a collapsed layout)
        code = main(
            [
                "lco",
                "--cubic-stiffness",
                "g1=-1e9",
                "--t-end",
                "50",
                "--n-speeds",
                "2",
                "--speed-range",
                "1.6",
                "2.5",
                "--out",
                str(tmp_path),
            ]
        )
    out = capsys.readouterr().out
    print(out)
    assert code == 0
    assert "nan" not in out and "the sweeps agree" not in out
    assert out.count("diverged") >= 6 and "no limit cycle: every run diverged" in out
