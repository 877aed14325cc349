"""The unlinearized dynamics with unsteady lift (``dynamics="nonlinear"``, ``aero="unsteady"``): the lag states of
Wagner's function driven by each plate's quasi-steady lift of the unlinearized model.

Held to independent builds: the linear 12-state model (:func:`flutter_env.model.state_space`) as the linearization
at rest and as the small-amplitude limit of the environments, the quasi-steady unlinearized model where the wake
is settled (lag states at the quasi-steady downwash) and as the lags become instantaneous.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from flutter_env.errors import InvalidParameterError
from flutter_env.lco import lco_diagram
from flutter_env.model import N_STATE, state_space
from flutter_env.nonlinear import NonlinearModel
from flutter_env.params import UnsteadyLift, get_preset
from flutter_env.plant.config import EnvConfig

#: Lag constants other than Jones', with a downwash point off the torsion axis (its pitch-rate term).
ODD_LAG = UnsteadyLift(A1=0.2, b1=0.07, A2=0.3, b2=0.45, downwash_x=0.1)


@pytest.mark.parametrize("lag", [UnsteadyLift(), ODD_LAG], ids=["jones", "odd"])
@pytest.mark.parametrize("preset", ["fig2", "fig3"])
def test_linearization_at_rest_is_the_linear_unsteady_model(preset: str, lag: UnsteadyLift) -> None:
    """Complex-step Jacobians of the 12-state rhs at rest equal A, B, G of the linear unsteady model to 1e-9,
    for either lift curve and with cubic springs (which vanish to first order)."""
    p = get_preset(preset, aero="unsteady", unsteady=lag)
    for u in (0.0, 0.4, 2.5):
        ss = state_space(p, u)
        assert ss.A.shape == (12, 12)
        for lift in ("linear", "stall"):
            lin = NonlinearModel(p, lift=lift, stall_angle=0.15, cubic_stiffness={"g1": 3.0}).linearize(u)
            for name in ("A", "B", "G"):
                want = getattr(ss, name)
                np.testing.assert_allclose(
                    getattr(lin, name), want, rtol=0, atol=1e-9 * max(1.0, np.abs(want).max()), err_msg=f"{name} {lift}"
                )


def _quasi_steady_lift(p, x: np.ndarray, u: float, w: float, lift: str, alpha_s: float) -> np.ndarray:
    """``u^2 f(alpha_i)`` of both plates, ``alpha_i = theta_i + (z_i' - w)/u`` at the torsion axis (written here
    from the model page, not from the generated code)."""
    phi1, phi2, th1, th2, dphi1, dphi2 = x[:6]
    zd = np.array([p.gamma1 * math.cos(phi1) * dphi1, math.cos(phi1) * dphi1 + p.gamma2 * math.cos(phi2) * dphi2])
    alpha = np.array([th1, th2]) + (zd - w) / u
    f = alpha if lift == "linear" else alpha_s * np.tanh(alpha / alpha_s)
    return u * u * f


@pytest.mark.parametrize("lift", ["linear", "stall"])
def test_a_settled_wake_gives_the_quasi_steady_unlinearized_model(lift: str) -> None:
    """With every lag state at its plate's quasi-steady downwash ``lq_i / u`` the lift is the quasi-steady one: the
    structural rows equal the quasi-steady unlinearized model's at large angles, and the lag rows vanish; away from
    it the lag rows are ``2 b_j / (a + b) (lq_i - u zeta_ij)``."""
    rng = np.random.default_rng(5)
    un = get_preset("fig3", aero="unsteady", unsteady=UnsteadyLift(b1=0.07, b2=0.45))
    qs = un.replace(aero="quasi-steady")
    kw = {"lift": lift, "stall_angle": 0.2, "freeplay": {"theta1": 0.02}}
    m_un, m_qs = NonlinearModel(un, **kw), NonlinearModel(qs, **kw)
    for _ in range(5):
        x = rng.uniform(-0.6, 0.6, 8)
        tau, w, u = rng.normal(scale=0.1, size=4), float(rng.normal(scale=0.05)), float(rng.uniform(0.2, 2.0))
        lq = _quasi_steady_lift(un, x, u, w, lift, 0.2)
        settled = np.concatenate([x, np.repeat(lq / u, 2)])
        d_un = m_un.rhs(settled[None], tau, w, u)[0]
        np.testing.assert_allclose(d_un[:N_STATE], m_qs.rhs(x[None], tau, w, u)[0], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(d_un[N_STATE:], 0.0, atol=1e-13)
        zeta = rng.normal(scale=0.3, size=4)
        d = m_un.rhs(np.concatenate([x, zeta])[None], tau, w, u)[0]
        rates = 2.0 / (un.a + un.b) * np.array([0.07, 0.45, 0.07, 0.45])
        np.testing.assert_allclose(d[N_STATE:], rates * (np.repeat(lq, 2) - u * zeta), rtol=1e-12, atol=1e-13)
        assert np.abs(d[:N_STATE] - d_un[:N_STATE]).max() > 1e-3  # the lag states load the structure


def test_batch_scalar_and_exponential_steps_agree() -> None:
    """RK4 over arrays, over floats (the reference) and the exponential step of the envs give one trajectory."""
    rng = np.random.default_rng(2)
    model = NonlinearModel(get_preset("fig2", aero="unsteady", unsteady=ODD_LAG), lift="stall", stall_angle=0.1)
    x = np.concatenate([rng.uniform(-0.3, 0.3, (3, 8)), rng.normal(scale=0.1, size=(3, 4))], axis=1)
    tau, w, u = rng.normal(scale=0.05, size=(3, 4)), rng.normal(scale=0.02, size=3), 1.2
    batch = model.step(x, tau, w, u, dt=0.1, substeps=4)
    for i in range(3):
        scalar = model.step_scalar(x[i], tau[i], float(w[i]), u, dt=0.1, substeps=4)
        np.testing.assert_allclose(batch[i], scalar, rtol=1e-12, atol=1e-14)
    fine = model.step(x, tau, w, u, dt=0.1, substeps=64)
    np.testing.assert_allclose(model.step_exponential(x, tau, w, u, dt=0.1, substeps=4), fine, atol=1e-7)
    assert np.abs(fine - x).max() > 1e-2


def test_model_arguments_are_checked() -> None:
    p = get_preset("fig2", aero="unsteady")
    assert NonlinearModel(p).n_state == 12 and NonlinearModel(p.replace(aero="paper")).n_state == 8
    with pytest.raises(InvalidParameterError, match=r"unsteady\.apparent_mass=True is not supported"):
        NonlinearModel(p.replace(unsteady=UnsteadyLift(apparent_mass=True)))
    with pytest.raises(InvalidParameterError, match=r"all have aero='unsteady' or none"):
        NonlinearModel([p, p.replace(aero="quasi-steady")])
    with pytest.raises(InvalidParameterError, match=r"x must have shape \(N, 12\)"):
        NonlinearModel(p).rhs(np.zeros((1, 8)))


# ----------------------------------------------------------------------------------------------
# The environments
# ----------------------------------------------------------------------------------------------


def _states(env: gym.Env, x0: np.ndarray, actions: np.ndarray | int) -> np.ndarray:
    """``info["state"]`` after each of ``actions`` (a number: that many zero actions) from ``x0``."""
    env.reset(seed=0, options={"state": x0})
    if isinstance(actions, int):
        actions = np.zeros((actions, *env.action_space.shape), dtype=np.float32)
    return np.array([env.step(a)[4]["state"] for a in actions])


def test_small_motions_follow_the_linear_unsteady_env() -> None:
    """From 1e-4 rad, under torques of 1e-4, 50 steps of the unlinearized env (stalling lift curve, whose slope at
    zero is the linear one) equal the linear one's (exact hold of the 12-state model) to 1e-4 of the motion (the
    cubic terms are ~1e-6 of it)."""
    kw = {"aero": "unsteady", "flow_speed": 2.5, "max_torque": 1e-4, "unsteady": {"downwash_x": 0.1}}
    nl = gym.make("TwoPlateWing-v0", dynamics="nonlinear", lift="stall", stall_angle=0.1, **kw)
    lin = gym.make("TwoPlateWing-v0", dynamics="linear", **kw)
    x0 = 1e-4 * np.array([1.0, -1.0, 0.5, -0.5, 0.0, 0.0, 0.0, 0.0])
    actions = np.random.default_rng(0).uniform(-1, 1, (50, nl.action_space.shape[0])).astype(np.float32)
    got, want = _states(nl, x0, actions), _states(lin, x0, actions)
    assert got.shape == (50, 12)
    scale = np.abs(want).max()
    assert np.abs(got - want).max() <= 1e-4 * scale
    assert np.abs(want[:, N_STATE:]).max() > 1e-2 * scale  # the lag states are part of the motion


def test_fast_lags_tend_to_the_quasi_steady_unlinearized_env() -> None:
    """As the lag rates grow (phi -> 1 at once) the stalled unsteady trajectory tends to the quasi-steady one:
    the difference falls about as 1/b."""
    common = {"dynamics": "nonlinear", "lift": "stall", "stall_angle": 0.1, "flow_speed": 1.5, "substeps": 2}
    x0 = np.array([0.3, -0.2, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0])
    actions = 60
    qs = _states(gym.make("TwoPlateWing-v0", aero="quasi-steady", **common), x0, actions)
    err = []
    for b in (5.0, 50.0):
        env = gym.make("TwoPlateWing-v0", aero="unsteady", unsteady={"b1": b, "b2": b}, **common)
        err.append(np.abs(_states(env, x0, actions)[:, :N_STATE] - qs).max())
    assert err[1] < err[0] / 5 and err[1] < 0.01 * np.abs(qs).max(), err


def test_env_has_the_lag_states_and_sensors_see_the_structure() -> None:
    """The refusal is gone: a 12-entry state whose lag states start at zero; angle and rate sensors read the
    structure (no sensor reads a lag state)."""
    cfg = EnvConfig(dynamics="nonlinear", aero="unsteady")
    assert cfg.n_x == 12
    sensors = [{"type": "angle", "dof": "theta2"}, {"type": "rate", "dof": "phi1"}]
    env = gym.make(
        "TwoPlateWing-v0", dynamics="nonlinear", aero="unsteady", observation="sensors", sensors=sensors, flow_speed=2.0
    )
    obs, info = env.reset(seed=1)
    assert info["state"].shape == (12,) and not info["state"][N_STATE:].any()
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
    x = info["state"]
    np.testing.assert_allclose(obs, [x[3], x[4]], rtol=1e-6)
    assert np.abs(x[N_STATE:]).max() > 0
    with pytest.raises(InvalidParameterError, match=r"unsteady\.apparent_mass=True is not supported"):
        EnvConfig(dynamics="nonlinear", aero="unsteady", unsteady={"apparent_mass": True})


# ----------------------------------------------------------------------------------------------
# Limit cycles
# ----------------------------------------------------------------------------------------------


def test_lco_diagram_takes_the_lag_states() -> None:
    """Below the unsteady flutter speed a stalled motion decays from both starts; the lag states start at rest."""
    p = get_preset("fig2", aero="unsteady")
    d = lco_diagram(p, [1.5], lift="stall", stall_angle=0.1, amplitudes=(0.05, 0.3), t_end=150.0, dt=0.25)
    assert d.settings["params"]["aero"] == "unsteady"
    assert np.all(d.amplitude[0] < 0.01 * d.initial_amplitudes) and np.all(d.growth < 0.8)
    assert not d.up.failed.any() and not d.down.failed.any() and not d.on_cycle().any()
