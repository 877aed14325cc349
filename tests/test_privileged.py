"""The privileged critic: the true state reaches the critic in training, never the actor, the saved policy or the
evaluation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

from agents.learning.config import load_config
from agents.learning.train import make_training_env

FAST = {"progress_bar": False, "eval_episodes": 2, "test_episodes": 2, "eval_freq": 256, "checkpoint_freq": 0}


def _config():  # type: ignore[no-untyped-def]
    config = load_config(None, scenario="sensors-privileged", algo="ppo")
    return dataclasses.replace(
        config,
        n_envs=4,
        hyperparams={**config.hyperparams, "n_steps": 32, "batch_size": 64, "n_epochs": 1},
        policy_kwargs={**config.policy_kwargs, "net_arch": {"pi": [8], "vf": [8]}},
    )


def test_the_training_observation_carries_the_true_state_after_the_history() -> None:
    from agents.learning.privileged import VecPrivileged

    env = make_training_env(_config(), 0)  # VecNormalize (rewards only) over VecPrivileged
    assert isinstance(env.venv, VecPrivileged)
    native = env.venv.native
    obs = env.reset()
    assert obs.shape == (4, 8 * 4 + 8 * 4 + 9)
    np.testing.assert_allclose(obs[:, 64:72], native.last_info["state"], rtol=1e-6)
    for _ in range(3):
        obs, _, _, _ = env.step(np.zeros((4, 4), dtype=np.float32))
        np.testing.assert_allclose(obs[:, 64:72], native.last_info["state"], rtol=1e-6)
        np.testing.assert_allclose(obs[:, 72], native.last_info["flow_speed"], rtol=1e-6)


@pytest.mark.slow
def test_the_deployed_policy_never_sees_the_privileged_part(tmp_path: Path) -> None:
    from agents.evaluation import TEST_SEED, rollout
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    config = _config()
    train(config, tmp_path / "run", seed=0, timesteps=512, **FAST)
    policy = load_policy(tmp_path / "run")
    net = policy.model.policy
    # the saved model's actor: its actions are the same whatever the privileged entries hold, its critic's are not
    obs = torch.as_tensor(np.random.default_rng(0).normal(0, 0.05, (16, 73)).astype(np.float32))
    other = obs.clone()
    other[:, 64:] = torch.as_tensor(np.random.default_rng(1).normal(0, 1.0, (16, 9)).astype(np.float32))
    with torch.no_grad():
        a, b = (net.get_distribution(x).get_actions(deterministic=True) for x in (obs, other))
        assert torch.equal(a, b)
        assert not torch.equal(net.predict_values(obs), net.predict_values(other))
    # the deployed policy takes the env's observation (4 readings) and nothing else, as the evaluation gives it
    calls = []

    class Spy:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
            calls.append(np.shape(observation))
            return policy.predict(observation, state, episode_start, deterministic)

    batch = rollout(
        Spy(), episodes=3, seed=TEST_SEED, env_kwargs=config.env_kwargs, max_steps=20, check_free_motion=False
    )
    assert set(calls) == {(3, 4)} and np.isfinite(batch.cost).all()
    import json

    evaluation = json.loads((tmp_path / "run" / "evaluation.json").read_text())  # scored through the same path
    assert evaluation["reference"] == "LQG" and evaluation["episodes"] == 2


def test_the_native_env_is_required() -> None:
    with pytest.raises(ValueError, match="privileged: true needs the native vector env"):
        make_training_env(_config(), 0, vec_env="dummy")


def _off_policy_config(algo: str):  # type: ignore[no-untyped-def]
    config = load_config(None, scenario="sensors-privileged", algo=algo)
    return dataclasses.replace(
        config,
        n_envs=4,
        hyperparams={**config.hyperparams, "batch_size": 32, "gradient_steps": 1, "learning_starts": 16},
        policy_kwargs={**config.policy_kwargs, "net_arch": {"pi": [], "qf": [8]}},
    )


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_the_off_policy_actor_never_sees_the_privileged_part_and_its_critics_do(tmp_path: Path, algo: str) -> None:
    from agents.evaluation import TEST_SEED, rollout
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    config = _off_policy_config(algo)
    train(config, tmp_path / "run", seed=0, timesteps=256, **{**FAST, "test_episodes": 0})
    policy = load_policy(tmp_path / "run")
    net = policy.model.policy
    obs = torch.as_tensor(np.random.default_rng(0).normal(0, 0.05, (16, 73)).astype(np.float32))
    other = obs.clone()
    other[:, 64:] = torch.as_tensor(np.random.default_rng(1).normal(0, 1.0, (16, 9)).astype(np.float32))
    actions = torch.as_tensor(np.random.default_rng(2).uniform(-0.1, 0.1, (16, 4)).astype(np.float32))
    with torch.no_grad():
        a, b = (net.predict(x.numpy(), deterministic=True)[0] for x in (obs, other))
        assert np.array_equal(a, b) and np.abs(a).max() > 0  # (the actor acts: trained, not the zero policy)
        assert not torch.equal(net.critic(obs, actions)[0], net.critic(other, actions)[0])
    calls = []

    class Spy:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
            calls.append(np.shape(observation))
            return policy.predict(observation, state, episode_start, deterministic)

    batch = rollout(
        Spy(), episodes=3, seed=TEST_SEED, env_kwargs=config.env_kwargs, max_steps=20, check_free_motion=False
    )
    assert set(calls) == {(3, 4)} and np.isfinite(batch.cost).all()


def test_a_policy_whose_actor_would_see_the_privileged_part_is_refused(tmp_path: Path) -> None:
    from agents.learning.train import train

    config = dataclasses.replace(_off_policy_config("sac"), policy="agents.learning.policies.EquilibriumSACPolicy")
    with pytest.raises(ValueError, match="privileged: true needs a policy whose actor ignores"):
        train(config, tmp_path / "run", seed=0, timesteps=64, **FAST)
