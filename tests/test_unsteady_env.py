"""The environments with unsteady lift (``aero="unsteady"``): the lag states in the plant, its observations and its
linear model (the vector env's equivalence runs are in ``tests/test_vector_env.py``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from agents.controllers import HinfController, LQGController, LQRController, MPCController
from flutter_env.analysis import flutter_speed
from flutter_env.env import TwoPlateWingEnv
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.model import LAG_NAMES, N_STATE, STATE_NAMES, state_space
from flutter_env.params import UnsteadyLift, get_preset
from flutter_env.plant.config import EnvConfig
from flutter_env.vector_env import TwoPlateWingVectorEnv

ACCEL_AND_GAUGES = [
    {"type": "accel", "plate": 2, "x": 0.25, "y": 1.0},
    {"type": "angle", "dof": "theta1"},
    {"type": "rate", "dof": "phi2"},
]


def _open_loop(env: TwoPlateWingEnv, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states ``info["state"]`` of an episode under ``actions``, and the first one."""
    _, info = env.reset(seed=3)
    x0 = info["state"]
    states = [env.step(a)[4]["state"] for a in actions]
    return x0, np.array(states)


@pytest.mark.parametrize(
    "kw",
    [
        {"flow_speed": 0.25, "unsteady": {"b1": 0.2, "downwash_x": 0.1}},
        {"flow_speed": (0.1, 0.4), "uncertainty": {"k1": 0.2, "a": 0.1}, "observation": "sensors"},
    ],
)
def test_open_loop_trajectory_is_the_models_exact_hold(kw: dict) -> None:
    """Every step is the zero-order hold of the 12-state model (of the episode's wing and speed) to 1e-12."""
    env = TwoPlateWingEnv(aero="unsteady", actuated=("phi1", "theta2"), max_torque=0.1, init_scale=0.1, **kw)
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 2))
    _, info = env.reset(seed=3)
    params = info.get("params", env.config.params)
    d = state_space(params, info["flow_speed"], ("phi1", "theta2")).discretize(env.config.dt)
    x = info["state"]
    assert x.shape == (12,) and not x[N_STATE:].any()  # the wake at rest at the start
    for a in actions:
        x = d.Ad @ x + d.Bd @ (0.1 * a)
        got = env.step(a)[4]["state"]
        np.testing.assert_allclose(got, x, rtol=0, atol=1e-12)
    assert np.abs(x[N_STATE:]).max() > 1e-3  # the lag states moved


def test_state_observation_is_the_full_twelve_state_vector() -> None:
    env = TwoPlateWingEnv(aero="unsteady", flow_speed=0.3, init_scale=0.1)
    assert env.observation_space.shape == (12,)
    assert env.config.channel_names == STATE_NAMES + LAG_NAMES
    model = env.linear_model()
    assert model.state_names == STATE_NAMES + LAG_NAMES and model.n_states == 12
    np.testing.assert_array_equal(model.C, np.eye(12))
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(obs, info["state"].astype(np.float32))
    assert TwoPlateWingEnv(aero="unsteady", observation="angles").observation_space.shape == (4,)


def test_sensors_see_the_lift_through_accelerations_not_the_lag_states() -> None:
    env = TwoPlateWingEnv(aero="unsteady", flow_speed=0.3, observation="sensors", sensors=ACCEL_AND_GAUGES)
    C = env.linear_model().C
    lag = slice(N_STATE, N_STATE + 4)
    assert np.abs(C[0, lag]).min() > 0  # the lag states' lift accelerates the plate
    assert not C[1:, lag].any()  # a strain gauge and a rate gyro read the structure only
    assert env.observation_space.shape == (3,)
    ctl = env.linear_model().to_control()  # (then the torques held over a step, which accelerometers read)
    assert list(ctl.state_labels[N_STATE : N_STATE + 4]) == list(LAG_NAMES)


def test_reset_states_of_eight_numbers_start_the_wake_at_rest() -> None:
    env = TwoPlateWingEnv(aero="unsteady", flow_speed=0.3)
    x8 = np.linspace(-0.1, 0.1, 8)
    np.testing.assert_array_equal(env.reset(options={"state": x8})[1]["state"], np.r_[x8, np.zeros(4)])
    x12 = np.linspace(-0.1, 0.1, 12)
    np.testing.assert_array_equal(env.reset(options={"state": x12})[1]["state"], x12)
    with pytest.raises(InvalidParameterError, match=r"options\['state'\] must have shape \(12,\) or \(8,\)"):
        env.reset(options={"state": np.zeros(5)})
    venv = TwoPlateWingVectorEnv(2, aero="unsteady", flow_speed=0.3)
    _, info = venv.reset(options={"state": np.stack([x8, -x8])})
    np.testing.assert_array_equal(info["state"], [np.r_[x8, np.zeros(4)], np.r_[-x8, np.zeros(4)]])


def test_unsteady_settings_are_a_keyword_checked_by_name() -> None:
    cfg = EnvConfig(aero="unsteady", unsteady={"b2": 0.5})
    assert cfg.params.unsteady == UnsteadyLift(b2=0.5) and cfg.unsteady == cfg.params.unsteady
    assert EnvConfig(**cfg.to_kwargs()).params == cfg.params
    assert cfg.replace(dt=0.05).unsteady == cfg.unsteady
    assert EnvConfig(aero="unsteady", unsteady={"b2": 0.5}, observation="angles").replace(aero="paper").n_x == 8
    own = get_preset("fig2", aero="unsteady").replace(unsteady=UnsteadyLift(A1=0.2))
    assert EnvConfig(params=own).unsteady.A1 == 0.2
    with pytest.raises(InvalidParameterError, match=r"unsteady\.b1 must be > 0"):
        EnvConfig(aero="unsteady", unsteady={"b1": 0.0})
    with pytest.raises(InvalidParameterError, match=r"unsteady\.A1 \+ unsteady\.A2"):
        EnvConfig(aero="unsteady", unsteady={"A1": 0.6, "A2": 0.6})
    with pytest.raises(InvalidParameterError, match=r"unsteady\.downwash_x"):
        EnvConfig(aero="unsteady", unsteady={"downwash_x": 2.0})
    with pytest.raises(TypeError):
        EnvConfig(aero="unsteady", unsteady={"b3": 1.0})
    with pytest.raises(ParameterTypeError, match="unsteady must be None, an UnsteadyLift or a mapping"):
        EnvConfig(aero="unsteady", unsteady=0.3)
    with pytest.raises(InvalidParameterError, match=r"unsteady acts only with aero='unsteady'"):
        EnvConfig(unsteady={"b1": 0.1})


# ----------------------------------------------------------------------------------------------
# The classical designs on the 12-state plant, above the unsteady flutter speed
# ----------------------------------------------------------------------------------------------


def _above_flutter(**kw: Any) -> gym.Env:
    """fig2 with unsteady lift at twice its flutter speed (above its divergence speed too: that warning)."""
    u = 2.0 * flutter_speed(get_preset("fig2", aero="unsteady"), u_max=10.0)
    with pytest.warns(UserWarning, match="divergence speed"):
        return gym.make("TwoPlateWing-v0", aero="unsteady", flow_speed=u, **kw)


def _closed_loop_radius(controller: Any, model: Any) -> float:
    """Spectral radius of the plant's linear model in feedback with an output-feedback design."""
    fb = controller.state_space()
    A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
    top = np.hstack([A + B @ fb.D @ C, B @ fb.C])
    return float(np.abs(np.linalg.eigvals(np.vstack([top, np.hstack([fb.B @ C, fb.A])]))).max())


def test_lqr_on_the_full_augmented_state_is_optimal_through_the_steps() -> None:
    env = _above_flutter(max_torque=1e3, episode_length=40.0)
    lqr = LQRController.from_env(env)
    assert lqr.K.shape == (4, 12) and np.abs(lqr.K[:, N_STATE:]).max() > 0  # the lag states are fed back
    assert np.abs(lqr.closed_loop_eigenvalues).max() < 1.0
    assert np.abs(np.linalg.eigvals(env.unwrapped.linear_model().discrete.Ad)).max() > 1.0
    obs, info = env.reset(seed=2)
    x0, cost, done = info["state"], 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(lqr.predict(obs)[0])
        cost -= reward
        done = terminated or truncated
    assert not terminated and cost == pytest.approx(lqr.cost(x0), rel=1e-3)


def test_output_feedback_designs_estimate_the_lag_states_and_stabilize() -> None:
    """LQG, MPC and H-infinity from four accelerometers: stable closed loops on the 12-state model; without
    noise the filter's estimate of the lag states (which no sensor reads) converges to the true ones."""
    env = _above_flutter(observation="sensors", max_torque=10.0, episode_length=30.0)
    model = env.unwrapped.linear_model()
    lqg, hinf = LQGController.from_env(env), HinfController.from_env(env)
    assert _closed_loop_radius(lqg, model) < 1.0 and np.abs(hinf.closed_loop_eigenvalues).max() < 1.0
    lag = [lqg.estimate_names.index(name) for name in LAG_NAMES]
    for controller in (lqg, MPCController.from_env(env)):
        obs, info = env.reset(seed=1)
        errors, done = [], False
        while not done:
            obs, _, terminated, truncated, info = env.step(controller.predict(obs)[0])
            errors.append(np.abs(controller.estimate[lag] - info["state"][N_STATE:]).max())
            done = terminated or truncated
        assert not terminated
        assert errors[-1] < 0.1 * max(errors) and max(errors) > 1e-2  # (the filter is slow: 0.993 a step)
