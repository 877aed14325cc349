"""The history input: its layout, its episode starts, and the same input in training, the ARS rollout and deployment."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.learning.config import load_config
from agents.learning.memory import History, HistorySpec, HistoryVectorEnv
from flutter_env.vector_env import TwoPlateWingVectorEnv

SENSORS = {"observation": "sensors", "obs_noise": 0.01}


def test_the_jth_reading_is_that_of_j_steps_ago_and_the_start_is_zeros() -> None:
    h = History(HistorySpec(3, 2), n=2, obs_dim=2, n_act=1)
    y = [np.full((2, 2), float(k)) + np.array([[0.0, 0.5]]) for k in range(1, 5)]
    a = [np.full((2, 1), -0.1 * k) for k in range(1, 4)]
    h.start(y[0])
    np.testing.assert_array_equal(h.features[0], [1.0, 1.5, 0, 0, 0, 0, 0, 0])
    for k in range(3):
        h.act(a[k])
        h.observe(y[k + 1])
    # [y_k, y_{k-1}, y_{k-2}, a_{k-1}, a_{k-2}]
    np.testing.assert_allclose(h.features[1], [4.0, 4.5, 3.0, 3.5, 2.0, 2.5, -0.3, -0.2], rtol=1e-6)
    h.start(y[0] * 0 + 7.0, np.array([False, True]))  # a new episode in row 1 only
    np.testing.assert_array_equal(h.features[1], [7.0, 7.0, 0, 0, 0, 0, 0, 0])
    assert h.features[0, 0] == 4.0
    h.act(np.array([[5.0], [-5.0]]))  # the env applies the clipped action: the history holds it
    assert h.features[0, 6] == 1.0 and h.features[1, 6] == -1.0


def test_the_clock_counts_the_steps_since_each_rows_episode_started() -> None:
    spec = HistorySpec.parse({"readings": 2, "actions": 1, "clock": True})
    assert spec is not None and spec.size(2, 1) == 6 and spec.clock_index(2, 1) == 5
    assert HistorySpec.parse(spec.to_dict()) == spec and "clock" not in HistorySpec(2, 1).to_dict()
    h = History(spec, n=2, obs_dim=2, n_act=1)
    h.start(np.ones((2, 2)))
    for k in range(1, 4):
        h.act(np.zeros((2, 1)))
        h.observe(np.full((2, 2), float(k)))
    np.testing.assert_array_equal(h.features[:, -1], [3, 3])
    np.testing.assert_array_equal(h.features[0, :5], [3, 3, 2, 2, 0])  # the readings and action as without it
    h.start(np.zeros((2, 2)), np.array([False, True]))
    h.act(np.zeros((2, 1)))
    h.observe(np.zeros((2, 2)))
    np.testing.assert_array_equal(h.features[:, -1], [4, 1])
    with pytest.raises(ValueError, match="history clock must be true or false"):
        HistorySpec(2, 1, clock=1)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        ({"readings": 0}, "readings must be an integer in 1..256"),
        ({"readings": 2, "actions": -1}, "actions must be an integer in 0"),
        ({"actions": 2}, "history needs 'readings'"),
        ({"readings": 2, "frames": 3}, r"unknown key\(s\) \['frames'\]"),
        ("8", "history must be a mapping"),
    ],
)
def test_bad_history_names_itself(value: Any, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        HistorySpec.parse(value)


def test_the_config_key_is_checked_and_kept() -> None:
    base = load_config(None, scenario="smoke", algo="ars")
    assert base.history is None
    config = load_config(None, scenario="sensors-dagger", algo="ars")
    assert config.history == {"readings": 8, "actions": 8}
    assert config.to_dict()["history"] == {"readings": 8, "actions": 8}
    with pytest.raises(ValueError, match="history replaces frame_stack and previous_action"):
        type(config).from_dict({**config.to_dict(), "frame_stack": 4})


def test_vec_history_follows_the_native_env_across_episode_ends() -> None:
    from agents.learning.train import make_training_env

    config = dataclasses.replace(
        load_config(None, scenario="smoke", algo="ars"), env_kwargs=SENSORS, history={"readings": 3, "actions": 2}
    )
    env = make_training_env(config, 0)  # smoke: 8 envs, episodes of 50 steps
    assert env.observation_space.shape == (3 * 4 + 2 * 4,)
    rng = np.random.default_rng(0)
    obs = env.reset()
    readings, actions = [obs[:, :4].copy()], []
    ended = 0
    for _ in range(60):
        a = rng.uniform(-0.02, 0.02, (env.num_envs, 4)).astype(np.float32)
        new, _, done, infos = env.step(a)
        actions.append(a)
        for i in np.flatnonzero(done):  # the terminal history ends the episode: its own last readings and actions
            last = infos[i]["terminal_observation"]
            np.testing.assert_array_equal(last[4:8], readings[-1][i])
            np.testing.assert_array_equal(last[12:16], a[i])
            np.testing.assert_array_equal(last[16:20], actions[-2][i])
            np.testing.assert_array_equal(new[i, 4:], 0.0)  # the next episode starts from zeros
            ended += 1
        live = ~done
        np.testing.assert_array_equal(new[live, 4:8], readings[-1][live])
        np.testing.assert_array_equal(new[live, 12:16], a[live])
        readings.append(new[:, :4].copy())
    assert ended == env.num_envs  # every sub-environment ended its 50-step episode once


def test_the_native_wrapper_restarts_a_row_on_its_autoreset_step() -> None:
    base = TwoPlateWingVectorEnv(3, max_episode_steps=4, **SENSORS)
    env = HistoryVectorEnv(base, {"readings": 2, "actions": 1})
    obs, _ = env.reset(seed=[1, 2, 3])
    assert obs.shape == (3, 12) and env.single_observation_space.shape == (12,)
    previous = obs
    for t in range(6):
        a = np.full((3, 4), 0.01 * (t + 1), dtype=np.float32)
        obs, _, _, truncated, _ = env.step(a)
        if t == 4:  # the step after the episode's end returns the reset observation: a new history
            np.testing.assert_array_equal(obs[:, 4:], 0.0)
        else:
            np.testing.assert_array_equal(obs[:, 4:8], previous[:, :4])
            np.testing.assert_allclose(obs[:, 8:], 0.01 * (t + 1), rtol=1e-6)
        assert truncated.all() == (t == 3)
        previous = obs


def test_the_learned_policy_rebuilds_the_training_input() -> None:
    """The saved policy flown through LearnedPolicy (the evaluation's path) sees what VecHistory gave in training:
    the same actions for the same readings, step by step, across a new episode."""
    import torch

    from agents.learning.ars import BatchedARS, ScaledLinearPolicy
    from agents.learning.policy_io import LearnedPolicy
    from agents.learning.train import make_training_env
    from flutter_env.plant.config import EnvConfig

    config = dataclasses.replace(
        load_config(None, scenario="smoke", algo="ars"), env_kwargs=SENSORS, history={"readings": 3, "actions": 2}
    )
    env = make_training_env(config, 0)
    model = BatchedARS(ScaledLinearPolicy, env, seed=0, **config.model_kwargs())
    rng = np.random.default_rng(2)
    model.policy.load_from_vector(rng.normal(0, 0.01, model.n_params).astype(np.float32))
    policy = LearnedPolicy(model, None, 10.0, 1e-8, EnvConfig(**SENSORS), config.to_dict(), history=HistorySpec(3, 2))
    obs = env.reset()
    raw = obs[:, :4]
    memory, start = None, np.ones(env.num_envs, dtype=bool)
    for _ in range(55):
        mine, memory = policy.predict(raw, state=memory, episode_start=start)
        with torch.no_grad():
            theirs = np.clip(model.policy(torch.as_tensor(obs)).numpy(), -1, 1)
        np.testing.assert_allclose(mine, theirs, rtol=1e-6, atol=1e-8)
        obs, _, done, _ = env.step(mine)
        raw, start = obs[:, :4], done
