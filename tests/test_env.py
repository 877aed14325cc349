"""TwoPlateWing-v0: conventions, physics of a step, reward, termination, errors, rendering."""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from flutter_env.env import TwoPlateWingEnv
from flutter_env.model import state_space
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust

CONFIGS = {
    "default": {},
    "fig3": {"params": "fig3", "flow_speed": 0.25},
    "subset": {"actuated": ("phi1", "theta2"), "max_torque": [0.3, 0.1]},
    "sampled": {"flow_speed": (0.2, 0.8)},
    "one_minus_cosine": {"gust": OneMinusCosineGust(amplitude=(-0.05, 0.05), start=(1.0, 3.0))},
    "dryden": {"gust": {"type": "dryden", "intensity": 0.02, "scale": 4.0}},
    "noise": {"obs_noise": 0.01, "gust": DrydenGust(0.01)},
    "weights": {"Q": np.diag([2, 2, 1, 1, 0.1, 0.1, 0.1, 0.1]), "R": [0.5, 0.2, 0.2, 0.1]},
    "angles": {"observation": "angles", "obs_noise": 0.001},
    "sensors": {"observation": "sensors", "obs_noise": 0.01},
    "actuator": {"actuator": {"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1}, "observe_actuator": True},
    "realistic": {
        "observation": "sensors",
        "obs_noise": 0.01,
        "gust": DrydenGust(0.01),
        "actuator": {"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1},
    },
    "uncertain": {
        "uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5},
        "flow_speed_bias": 0.05,
        "observe_flow_speed": True,
        "faults": {"actuator": "theta1", "kind": "stuck", "at": [1.0, 5.0]},
    },
    "quasi_steady": {"aero": "quasi-steady", "flow_speed": 2.0},
    "fixed_speed_observed": {"observe_flow_speed": True},
    "nonlinear": {"dynamics": "nonlinear", "lift": "stall", "cubic_stiffness": {"g1": 5.0}, "substeps": 2},
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_gymnasium_and_sb3_checkers_pass_without_warnings(name: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make("TwoPlateWing-v0", render_mode="rgb_array", **CONFIGS[name])
        gym_check_env(env.unwrapped)  # also renders every declared mode
        sb3_check_env(gym.make("TwoPlateWing-v0", **CONFIGS[name]), warn=True)
    messages = [str(w.message) for w in caught]
    assert messages == []


@pytest.mark.slow
def test_registration_works_without_import_and_in_subprocess_workers() -> None:
    code = (
        "import gymnasium as gym, numpy as np\n"
        "env = gym.make('flutter_env:TwoPlateWing-v0')\n"
        "assert env.spec.max_episode_steps == 1000\n"
        "assert env.spec.vector_entry_point == 'flutter_env.vector_env:TwoPlateWingVectorEnv'\n"
        "envs = gym.make_vec('flutter_env:TwoPlateWing-v0', num_envs=2, vectorization_mode='async')\n"
        "obs, _ = envs.reset(seed=1)\n"
        "obs, r, te, tr, info = envs.step(np.zeros((2, 4), dtype=np.float32))\n"
        "assert obs.shape == (2, 8) and r.shape == (2,)\n"
        "envs.close()\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_spaces_and_time_limit() -> None:
    env = gym.make("TwoPlateWing-v0")
    assert env.action_space == gym.spaces.Box(-1, 1, (4,), np.float32)
    assert env.observation_space.shape == (8,) and env.observation_space.dtype == np.float32
    assert env.unwrapped.max_episode_steps == 1000
    env.reset(seed=0)
    zero = np.zeros(4, np.float32)
    for k in range(1000):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated
        assert truncated == (k == 999)
    sampled = gym.make("TwoPlateWing-v0", flow_speed=(0.2, 0.6))
    assert sampled.observation_space.shape == (9,)
    obs, info = sampled.reset(seed=3)
    assert 0.2 <= obs[8] <= 0.6 and obs[8] == np.float32(info["flow_speed"])
    assert TwoPlateWingEnv(dt=0.05, episode_length=30).max_episode_steps == 600


def _rollout(env: gym.Env, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    observations, rewards = [obs], []
    for _ in range(steps):
        obs, r, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        observations.append(obs)
        rewards.append(r)
        if terminated or truncated:
            obs, _ = env.reset()
            observations.append(obs)
    return np.array(observations), np.array(rewards)


@pytest.mark.parametrize("name", ["default", "sampled", "noise", "one_minus_cosine"])
def test_same_seed_same_trajectory(name: str) -> None:
    a = _rollout(gym.make("TwoPlateWing-v0", **CONFIGS[name]), 7, 1000)
    b = _rollout(gym.make("TwoPlateWing-v0", **CONFIGS[name]), 7, 1000)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = _rollout(gym.make("TwoPlateWing-v0", **CONFIGS[name]), 8, 50)
    assert not np.array_equal(a[0][:50], c[0][:50])


def test_pickled_env_continues_identically() -> None:
    env = gym.make("TwoPlateWing-v0", obs_noise=0.01, gust=DrydenGust(0.02), flow_speed=(0.2, 0.5))
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(70):
        env.step(rng.uniform(-1, 1, 4))
    clone = pickle.loads(pickle.dumps(env))
    actions = rng.uniform(-1, 1, (300, 4))
    for a in actions:
        o1, r1, te1, tr1, _ = env.step(a)
        o2, r2, te2, tr2, _ = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        if te1 or tr1:
            np.testing.assert_array_equal(env.reset()[0], clone.reset()[0])


def test_one_step_is_the_exact_zero_order_hold() -> None:
    env = TwoPlateWingEnv(actuated=("phi2", "theta1"), max_torque=0.3, flow_speed=0.45, dt=0.2)
    x0 = np.array([0.02, -0.01, 0.03, 0.01, 0.05, -0.02, 0.0, 0.1])
    env.reset(options={"state": x0})
    a = np.array([0.7, -0.4])
    _, _, _, _, info = env.step(a)
    ss = state_space(env.config.params, 0.45, ("phi2", "theta1"))
    aug = np.zeros((10, 10))
    aug[:8, :8], aug[:8, 8:] = ss.A, ss.B
    E = scipy.linalg.expm(aug * 0.2)  # x(dt) for a torque held over the step
    expected = E[:8, :8] @ x0 + E[:8, 8:] @ (0.3 * a)
    np.testing.assert_allclose(info["state"], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(info["torque"], 0.3 * a, atol=1e-15)


def test_reward_is_the_documented_quadratic_cost() -> None:
    rng = np.random.default_rng(2)
    L = rng.normal(size=(8, 8))
    Q = L @ L.T
    R = np.array([[0.3, 0.1], [0.1, 0.2]])
    env = TwoPlateWingEnv(actuated=("phi1", "theta2"), Q=Q, R=R, dt=0.1, max_torque=0.25)
    env.reset(seed=1)
    for _ in range(20):
        x = env.state
        a = rng.uniform(-1.5, 1.5, 2)
        tau = 0.25 * np.clip(a, -1, 1)
        _, reward, _, _, info = env.step(a)
        assert isinstance(reward, float)
        assert info["state_cost"] == pytest.approx(0.1 * x @ Q @ x, rel=1e-12)
        assert info["control_cost"] == pytest.approx(0.1 * tau @ R @ tau, rel=1e-12)
        assert reward == pytest.approx(-(info["state_cost"] + info["control_cost"]), rel=1e-15)


def test_termination_fires_at_the_angle_limit() -> None:
    env = TwoPlateWingEnv(angle_limit=0.1)
    cases = [(0.0999, 0.0, False), (0.0999, 0.5, True), (0.05, -1.5, False), (0.05, -3.0, True)]
    for angle, rate, expected in cases:
        x0 = np.zeros(8)
        x0[2], x0[6] = angle, rate
        env.reset(options={"state": x0})
        _, _, terminated, truncated, info = env.step(np.zeros(4))
        assert type(terminated) is bool and type(truncated) is bool
        assert terminated == expected
        assert terminated == bool(np.abs(info["state"][:4]).max() > 0.1)


def test_open_loop_flutters_and_fails_eventually() -> None:
    env = gym.make("TwoPlateWing-v0", flow_speed=1.0, max_episode_steps=20_000)
    env.reset(seed=0)
    for _ in range(20_000):
        _, _, terminated, truncated, _ = env.step(np.zeros(4))
        if terminated:
            break
    assert terminated and not truncated


def test_observations_are_fresh_float32_and_clipped_to_the_box() -> None:
    env = TwoPlateWingEnv()
    obs0, _ = env.reset(seed=0)
    obs1, *_ = env.step(np.zeros(4))
    assert obs0.dtype == obs1.dtype == np.float32 and not np.shares_memory(obs0, obs1)
    x0 = np.array([0.01, 0, 0, 0, 500.0, 0, 0, 0])
    obs, info = env.reset(options={"state": x0})
    assert obs[4] == 100.0 and info["state"][4] == 500.0
    assert env.observation_space.contains(obs)


def test_obs_noise_statistics() -> None:
    env = TwoPlateWingEnv(obs_noise=0.02)
    env.reset(seed=0)
    err = []
    for _ in range(3000):
        obs, _, _, _, info = env.step(np.zeros(4))
        err.append(obs - info["state"])
    err = np.array(err)
    assert np.abs(err.mean(axis=0)).max() < 0.002
    np.testing.assert_allclose(err.std(axis=0), 0.02, rtol=0.06)


def test_one_minus_cosine_gust_and_dryden_statistics() -> None:
    g = OneMinusCosineGust(amplitude=0.04, start=2.0, length=4.0)
    env = TwoPlateWingEnv(gust=g, init_scale=0.0)
    env.reset(seed=0)
    w = [env.step(np.zeros(4))[4]["gust"] for _ in range(80)]
    t = np.arange(80) * 0.1
    np.testing.assert_allclose(w, OneMinusCosineGust.value(np.array([0.04, 2.0, 4.0]), t), atol=1e-15)
    assert max(w) == pytest.approx(0.04, abs=1e-12) and w[0] == 0.0
    # the gust moves the wing from rest
    assert np.abs(env.state).max() > 1e-4

    # below the flutter speed, so that the open loop stays bounded for the long record
    env = TwoPlateWingEnv(gust=DrydenGust(intensity=0.03, scale=2.0), init_scale=0.0, flow_speed=0.1)
    w = []
    for seed in range(4):
        env.reset(seed=seed)
        w += [env.step(np.zeros(4))[4]["gust"] for _ in range(2000)]
    assert np.std(w) == pytest.approx(0.03, rel=0.15)


def test_init_scale_range_is_log_uniform() -> None:
    env = TwoPlateWingEnv(init_scale=(0.001, 0.1))
    rms = []
    for seed in range(400):
        _, info = env.reset(seed=seed)
        rms.append(np.sqrt(np.mean(info["state"][:4] ** 2)))
    logs = np.log10(rms)
    assert logs.min() < -2.3 and logs.max() > -1.3  # spans both ends of the range
    lo, hi = 0.001, 0.1
    assert env.config.init_scale_rms == pytest.approx(np.sqrt((hi**2 - lo**2) / (2 * np.log(hi / lo))))
    from flutter_env.vector_env import TwoPlateWingVectorEnv  # same draw code, many episodes at once

    states = TwoPlateWingVectorEnv(20_000, init_scale=(lo, hi)).reset(seed=0)[1]["state"]
    np.testing.assert_allclose(np.mean(states[:, :4] ** 2), env.config.init_scale_rms**2, rtol=0.05)
    with pytest.raises(ValueError, match="init_scale low must be > 0"):
        TwoPlateWingEnv(init_scale=(0.0, 0.1))


def test_linear_model_is_what_step_applies() -> None:
    env = TwoPlateWingEnv(flow_speed=(0.2, 0.7), actuated=("theta1",))
    with pytest.raises(gym.error.ResetNeeded):
        env.linear_model()
    env.reset(seed=4)
    lm = env.linear_model()
    d = state_space(env.config.params, env.flow_speed, ("theta1",)).discretize(0.1)
    np.testing.assert_array_equal(lm.discrete.Ad, d.Ad)
    np.testing.assert_array_equal(lm.discrete.Bd, d.Bd)
    assert lm.dt == 0.1 and lm.flow_speed == env.flow_speed
    np.testing.assert_array_equal(lm.Q, np.eye(8))
    np.testing.assert_array_equal(lm.R, 0.1 * np.eye(1))
    x = env.state
    _, _, _, _, info = env.step(np.array([0.5]))
    np.testing.assert_allclose(info["state"], d.Ad @ x + d.Bd[:, 0] * 0.5 * 0.2, atol=1e-15)


@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")
@pytest.mark.parametrize(
    ("kwargs", "error", "pattern"),
    [
        ({"bogus": 1}, TypeError, "bogus"),
        ({"params": "fig9"}, ValueError, "params must be one of"),
        ({"flow_speed": -0.1}, ValueError, "flow_speed must be >= 0"),
        ({"flow_speed": (0.5, 0.2)}, ValueError, "low <= high"),
        ({"flow_speed": (0.1, 0.2, 0.3)}, ValueError, "flow_speed must be a number or a"),
        ({"dt": 0.0}, ValueError, r"dt must be >= 0.0001 and <= 10"),
        ({"episode_length": 0.01}, ValueError, "episode_length must be >= dt"),
        ({"actuated": ()}, ValueError, "actuated must name at least one"),
        ({"actuated": ("phi3",)}, ValueError, "actuated must be a subset"),
        ({"max_torque": 0.0}, ValueError, r"max_torque must be a number in \(0, 1000\]"),
        ({"max_torque": 1e300}, ValueError, r"max_torque must be a number in \(0, 1000\]"),
        ({"max_torque": [0.1, 0.2]}, ValueError, r"one per actuator \(4\)"),
        ({"Q": np.eye(7)}, ValueError, r"Q must be \(8, 8\)"),
        ({"Q": -np.eye(8)}, ValueError, "Q must be positive semidefinite"),
        ({"Q": np.triu(np.ones((8, 8)))}, ValueError, "Q must be symmetric"),
        ({"R": np.zeros((4, 4))}, ValueError, "R must be positive definite"),
        ({"init_scale": -1.0}, ValueError, "init_scale must be >= 0"),
        ({"angle_limit": 0.0}, ValueError, "angle_limit must be > 0"),
        ({"obs_noise": -0.1}, ValueError, "obs_noise must be"),
        ({"gust": "strong"}, ValueError, "gust must be None"),
        ({"gust": {"type": "sine"}}, ValueError, "gust type must be one of"),
        ({"gust": {"type": "dryden", "sigma": 1}}, TypeError, "sigma"),
        ({"gust": {"type": "1-cosine", "length": 0}}, ValueError, "gust length must be > 0"),
        ({"render_mode": "ascii"}, ValueError, "render_mode must be None or one of"),
        ({"observe_flow_speed": "yes"}, ValueError, "observe_flow_speed must be a bool"),
    ],
)
def test_bad_keywords(kwargs: dict, error: type, pattern: str) -> None:
    with pytest.raises(error, match=pattern):
        gym.make("TwoPlateWing-v0", **kwargs)


def test_bad_actions_and_options() -> None:
    env = gym.make("TwoPlateWing-v0")
    with pytest.raises(gym.error.ResetNeeded):
        env.unwrapped.step(np.zeros(4))
    env.reset(seed=0)
    for action, pattern in [
        (np.zeros(3), r"shape \(4,\)"),
        (np.zeros((1, 4)), r"shape \(4,\)"),
        ([np.nan, 0, 0, 0], "finite"),
        (np.array([np.inf, 0, 0, 0]), "finite"),
        (["a", "b", "c", "d"], "numeric"),
    ]:
        with pytest.raises(ValueError, match=pattern):
            env.step(action)
    state = env.unwrapped.state
    env.step([0.1, 0.2, 0.3, 0.4])  # a list is fine
    assert not np.array_equal(state, env.unwrapped.state)
    bad_options = [
        ({"speed": 1}, "unknown reset option"),
        ({"state": np.zeros(7)}, r"shape \(8,\)"),
        ({"state": [np.nan] * 8}, "finite"),
        ({"flow_speed": -1}, ">= 0"),
    ]
    for options, pattern in bad_options:
        with pytest.raises(ValueError, match=pattern):
            env.reset(options=options)


def test_reset_options_set_state_and_speed() -> None:
    env = TwoPlateWingEnv()
    x0 = np.linspace(-0.1, 0.1, 8)
    obs, info = env.reset(seed=0, options={"state": x0, "flow_speed": 0.7})
    np.testing.assert_array_equal(obs, x0.astype(np.float32))
    assert env.flow_speed == 0.7 and info["flow_speed"] == 0.7
    assert env.linear_model().flow_speed == 0.7
    env.reset()
    assert env.flow_speed == 0.3  # options hold for one episode


def test_step_after_termination_warns() -> None:
    env = TwoPlateWingEnv(angle_limit=0.01)
    env.reset(options={"state": [0.009, 0, 0, 0, 1.0, 0, 0, 0]})
    assert env.step(np.zeros(4))[2]
    with pytest.warns(UserWarning, match="after the episode terminated"):
        env.step(np.zeros(4))


def test_render_rgb_array_and_human() -> None:
    env = gym.make("TwoPlateWing-v0", render_mode="rgb_array")
    env.reset(seed=0, options={"state": [0.3, -0.2, 0.4, -0.3, 0, 0, 0, 0]})
    env.step(np.array([1.0, -1.0, 0.5, 0.0]))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 640, 3)
    assert frame.std() > 10  # not a blank picture
    env.close()
    human = gym.make("TwoPlateWing-v0", render_mode="human")  # SDL dummy driver (conftest)
    human.reset(seed=0)
    obs, reward, terminated, truncated, _ = human.step(np.zeros(4))
    assert obs.shape == (8,) and isinstance(reward, float) and reward < 0 and not (terminated or truncated)
    assert human.render() is None  # human mode draws into its window and returns nothing
    human.close()


# ----------------------------------------------------------------------------------------------
# Defects of issue 30 (each reproduced, then fixed)
# ----------------------------------------------------------------------------------------------


def _episode_length(env: Any, vector: bool) -> int:
    env.reset(seed=0)
    for k in range(1, 2000):
        if vector:
            _, _, terminated, truncated, _ = env.step(np.zeros((env.num_envs, 4), np.float32))
            done = bool(terminated.any() or truncated.any())
        else:
            _, _, terminated, truncated, _ = env.step(np.zeros(4, np.float32))
            done = terminated or truncated
        if done:
            return k
    return -1


def test_the_episode_length_asked_for_is_the_one_run() -> None:
    kw = {"episode_length": 20, "init_scale": 0.0}
    single = gym.make("TwoPlateWing-v0", **kw)
    assert _episode_length(single, False) == 200 == single.unwrapped.max_episode_steps
    assert _episode_length(gym.make("TwoPlateWing-v0", init_scale=0.0), False) == 1000  # the registered limit
    assert _episode_length(gym.make("TwoPlateWing-v0", init_scale=0.0, max_episode_steps=30), False) == 30
    with pytest.raises(ValueError, match=r"is 200 steps, but max_episode_steps = 1000.*max_episode_steps=200"):
        gym.make_vec("TwoPlateWing-v0", num_envs=2, vectorization_mode="vector_entry_point", **kw)
    vector = gym.make_vec(
        "TwoPlateWing-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=200, **kw
    )
    assert _episode_length(vector, True) == 200 == vector.max_episode_steps


def test_a_seeded_partial_reset_seeds_only_the_sub_envs_it_resets() -> None:
    from gymnasium.vector import SyncVectorEnv

    from flutter_env.vector_env import TwoPlateWingVectorEnv

    kw = {"init_scale": 0.2, "angle_limit": 0.3}
    ours = TwoPlateWingVectorEnv(2, **kw)
    sync = SyncVectorEnv([lambda: gym.make("TwoPlateWing-v0", **kw) for _ in range(2)])
    for env in (ours, sync):
        env.reset(seed=3)
    mask = {"reset_mask": np.array([True, False])}
    a, _ = ours.reset(seed=7, options=mask)
    b, _ = sync.reset(seed=7, options=mask)
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(300):  # through sub-env 1's next autoresets
        act = rng.uniform(-1, 1, (2, 4)).astype(np.float32)
        a, _, ta, tra, _ = ours.step(act)
        b, *_ = sync.step(act)
        np.testing.assert_array_equal(a, b)
        resets += int(ta[1] or tra[1])
    assert resets >= 1


def test_an_intact_wing_is_never_clipped() -> None:
    env = gym.make("TwoPlateWing-v0", observation="sensors", max_torque=20, dt=0.01)
    env.reset(seed=0)
    obs, _, terminated, _, info = env.step(np.ones(4, np.float32))
    assert not terminated and np.abs(info["state"][:4]).max() < 0.06
    np.testing.assert_allclose(obs, info["sensors"], rtol=1e-6)  # not clipped at +-100 any more
    assert np.abs(obs).max() > 100 and env.observation_space.contains(obs)
    assert (env.observation_space.high > np.abs(obs)).all()
    drawn = gym.make("TwoPlateWing-v0", observation="sensors", uncertainty={"k1": 0.2})
    assert np.isinf(drawn.observation_space.high).all()  # drawn wings: no bound covers every reading


def test_a_complex_action_is_the_same_clear_error_in_both_envs() -> None:
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    env = gym.make("TwoPlateWing-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be a real numeric array of shape \(4,\), got complex128"):
        env.unwrapped.step(np.array([1j, 0, 0, 0]))
    envs = TwoPlateWingVectorEnv(2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must be a real numeric array of shape \(2, 4\), got complex128"):
        envs.step(np.zeros((2, 4)) * 1j)


def test_a_huge_state_of_the_unlinearized_wing_is_clipped_and_terminates() -> None:
    x0 = np.zeros(8)
    x0[0] = 1e154
    for dynamics in ("linear", "nonlinear"):
        env = gym.make("TwoPlateWing-v0", dynamics=dynamics)
        obs, _ = env.reset(seed=0, options={"state": x0})
        assert np.isfinite(obs).all() and np.abs(obs).max() == 100.0
        obs, _, terminated, _, _ = env.step(np.zeros(4, np.float32))
        assert np.isfinite(obs).all() and np.abs(obs).max() == 100.0 and terminated, dynamics


@pytest.mark.parametrize("value", ["", "abc", ["0.1"] * 8, [True] * 8])
def test_reset_options_refuse_strings_and_booleans_in_both_envs(value: object) -> None:
    """``options={"state": ""}`` gave a raw ``ValueError`` from the float conversion, and the vector env
    took ``"0.1"`` as a number: both envs now name the option."""
    from flutter_env.errors import ParameterTypeError
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    env = gym.make("TwoPlateWing-v0")
    with pytest.raises(ParameterTypeError, match=r"options\['state'\] must be"):
        env.reset(seed=0, options={"state": value})
    envs = TwoPlateWingVectorEnv(2)
    with pytest.raises(ParameterTypeError, match=r"options\['state'\] must be"):
        envs.reset(seed=0, options={"state": value})
    with pytest.raises(ParameterTypeError, match=r"options\['flow_speed'\] must be"):
        envs.reset(seed=0, options={"flow_speed": "0.3"})
