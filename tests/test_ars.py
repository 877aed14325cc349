"""BatchedARS: one batched rollout of all candidates on common episodes, Adam steps, averaged iterates."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("sb3_contrib")

from agents.learning.ars import SEED_FLOOR, BatchedARS, ScaledLinearPolicy
from agents.learning.config import load_config
from agents.learning.train import make_training_env
from flutter_env.vector_env import TwoPlateWingVectorEnv

FAST = {"progress_bar": False, "eval_episodes": 3, "test_episodes": 3}


def _model(**overrides: Any) -> BatchedARS:
    config = load_config(None, scenario="smoke", algo="ars")
    kwargs = {**config.model_kwargs(), **overrides}
    return BatchedARS(
        ScaledLinearPolicy, make_training_env(config, 0), seed=3, policy_kwargs={"state_scale": 20.0}, **kwargs
    )


def _callback(model: BatchedARS) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Nothing(BaseCallback):
        def _on_step(self) -> bool:
            return True

    from stable_baselines3.common.logger import configure

    cb = Nothing()
    cb.init_callback(model)
    model.set_logger(configure(None, []))
    model.ep_info_buffer, model.ep_success_buffer = [], []  # type: ignore[assignment]
    return cb


def test_the_batched_rollout_is_each_candidate_flown_alone_on_the_same_episodes() -> None:
    model = _model()
    rng = np.random.default_rng(0)
    candidates = rng.normal(0.0, 0.05, (model.pop_size, model.n_params))
    seeds = [SEED_FLOOR + 11, SEED_FLOOR + 12]
    returns = model.candidate_returns(candidates, seeds, _callback(model))
    T = model.env.get_attr("max_episode_steps")[0]
    for c in range(model.pop_size):  # candidate c alone, through the policy's own torch forward
        model.policy.load_from_vector(candidates[c].astype(np.float32))
        env = TwoPlateWingVectorEnv(len(seeds), max_episode_steps=T)
        obs, _ = env.reset(seed=seeds)
        total, alive = np.zeros(len(seeds)), np.ones(len(seeds), dtype=bool)
        for t in range(T):
            action, _ = model.policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total[alive] += reward[alive]
            total[alive & terminated] -= 0.1 * (T - t - 1)  # the smoke config's FailurePenalty
            alive &= ~(terminated | truncated)
        np.testing.assert_allclose(returns[c], total.mean(), rtol=1e-5)
    # the same parameters on the same episodes: the same return, whatever the candidate's slot
    same = model.candidate_returns(np.repeat(candidates[:1], model.pop_size, axis=0), seeds, _callback(model))
    assert np.all(same == same[0])


def test_first_update_is_one_adam_step_from_zero_averaged_into_the_policy() -> None:
    def flown(m: BatchedARS) -> np.ndarray:
        return torch.nn.utils.parameters_to_vector(m.policy.parameters()).detach().numpy().astype(np.float64)

    model = _model(learning_rate=0.05, averaging=0.9, step_decay=0.5)
    assert not flown(model).any()  # the zero policy
    model.learn(total_timesteps=1)  # one iteration (an iteration is at least one step of every candidate)
    first = flown(model)
    # Adam's first step is learning_rate * sign(direction) for every parameter; the policy is 10 % of the iterate
    np.testing.assert_allclose(np.abs(first), 0.1 * 0.05, rtol=1e-3)  # (Adam's eps: 1e-8 against |g|)
    model.learn(total_timesteps=1, reset_num_timesteps=False)  # the next: around the iterate, the step decayed
    iterate_1, iterate_2 = first / 0.1, (flown(model) - 0.9 * first) / 0.1
    step = np.abs(iterate_2 - iterate_1)
    assert step.max() <= 0.05 / 1.5 * (1 + 1e-4) and not np.allclose(step, step[0])


@pytest.mark.parametrize(
    ("entry", "pattern"),
    [
        ({"n_envs": 6}, r"n_envs must be 2 n_delta n_eval_episodes = 2 x 2 x 2 = 8 .*got 6"),
        ({"n_delta": 0}, "n_delta must be an integer >= 1"),
    ],
)
def test_the_sub_environment_count_is_checked_when_the_config_loads(
    tmp_path: Path, entry: dict[str, Any], pattern: str
) -> None:
    data = yaml.safe_load((Path(__file__).parents[1] / "configs" / "ars.yml").read_text())
    path = tmp_path / "c.yml"
    path.write_text(
        yaml.safe_dump(
            {
                "TwoPlateWing-v0": {
                    **data["TwoPlateWing-v0/smoke"],
                    "policy": "agents.learning.ars.ScaledLinearPolicy",
                    **entry,
                }
            }
        )
    )
    with pytest.raises(ValueError, match=pattern):
        load_config(path, algo="ars")


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"averaging": 1.0}, r"averaging must be >= 0 and < 1, got 1"),
        ({"step_decay": -1}, "step_decay must be >= 0, got -1"),
    ],
)
def test_bad_arguments_name_themselves(kwargs: dict[str, Any], pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        _model(**kwargs)


@pytest.mark.slow
def test_a_resumed_ars_run_ends_with_the_same_policy(tmp_path: Path) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.learning.policy_io import load_model
    from agents.learning.train import TrainingInterrupted, train

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps >= 1200:
                raise KeyboardInterrupt
            return True

    config = load_config(None, scenario="smoke", algo="ars")
    kwargs = {"seed": 4, "timesteps": 2000, "eval_freq": 400, "checkpoint_freq": 400, **FAST}
    straight = train(config, tmp_path / "straight", **kwargs)
    with pytest.raises(TrainingInterrupted):
        train(config, tmp_path / "cut", callbacks=[Interrupt()], **kwargs)
    resumed = train(config, tmp_path / "cut", resume=True, **kwargs)
    assert resumed.resumed_from is not None and resumed.resumed_from > 0
    a = load_model(BatchedARS, tmp_path / "straight" / "model.zip")
    b = load_model(BatchedARS, tmp_path / "cut" / "model.zip")
    for key, value in a.policy.state_dict().items():
        assert torch.equal(value, b.policy.state_dict()[key]), key
    assert [e["eval_cost"] for e in resumed.curve] == [e["eval_cost"] for e in straight.curve]
    # its gain at rest (flutter-env inspect) is the linear policy's own: tau = max_torque * W (20 x)
    from agents.learning.policy_io import linearize, load_policy

    policy = load_policy(tmp_path / "cut", which="final")
    W = b.policy.action_net[0].weight.detach().numpy().astype(float)
    assert np.abs(W).max() > 0
    np.testing.assert_allclose(
        linearize(policy), -policy.env_config.max_torque[:, None] * 20.0 * W, rtol=1e-5, atol=1e-7
    )


def test_normalized_observations_are_refused() -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    config = load_config(None, scenario="smoke", algo="ars")
    env = VecNormalize(make_training_env(config, 0), norm_obs=True, norm_reward=False)
    model = BatchedARS(ScaledLinearPolicy, env, seed=0, **config.model_kwargs())
    with pytest.raises(ValueError, match="BatchedARS flies the raw observation"):
        model.learn(total_timesteps=1)


def _sensor_config(stack: int = 3) -> Any:
    import dataclasses

    config = load_config(None, scenario="smoke", algo="ars")
    return dataclasses.replace(
        config, env_kwargs={"observation": "sensors", "obs_noise": 0.01}, frame_stack=stack, previous_action=True
    )


def test_stacked_observations_with_previous_actions_are_the_wrappers_and_the_learned_policys() -> None:
    """The batched rollout's observations (the last readings and own actions) are those of SB3's
    VecPreviousAction + VecFrameStack, and the run's policy flown alone through LearnedPolicy (the
    evaluation path) gets the batched rollout's returns on the same episodes."""
    from stable_baselines3.common.vec_env import VecFrameStack

    from agents.learning.policy_io import LearnedPolicy
    from agents.learning.vec_env import VecPreviousAction
    from flutter_env.plant.config import EnvConfig

    config = _sensor_config()
    env = make_training_env(config, 0)
    assert isinstance(env, VecFrameStack) and isinstance(env.venv, VecPreviousAction)
    assert env.observation_space.shape == (3 * (4 + 4),)
    rng = np.random.default_rng(1)
    obs = env.reset()  # frames [readings, previous action], the newest last, zeros before the start
    frames = [
        np.zeros((env.num_envs, 8), np.float32),
        np.zeros((env.num_envs, 8), np.float32),
        np.concatenate([obs[:, -8:-4], np.zeros((env.num_envs, 4), np.float32)], axis=1),
    ]
    np.testing.assert_array_equal(np.concatenate(frames, axis=1), obs)
    for _ in range(6):  # (no episode ends in these steps)
        a = rng.uniform(-1.2, 1.2, (env.num_envs, 4)).astype(np.float32)
        obs, _, done, _ = env.step(a)
        assert not done.any()
        frames = [*frames[1:], np.concatenate([obs[:, -8:-4], np.clip(a, -1, 1)], axis=1)]
        np.testing.assert_array_equal(np.concatenate(frames, axis=1), obs)

    model = BatchedARS(ScaledLinearPolicy, env, seed=3, policy_kwargs={"state_scale": 4.5}, **config.model_kwargs())
    candidates = rng.normal(0.0, 0.02, (model.pop_size, model.n_params))
    seeds = [SEED_FLOOR + 21, SEED_FLOOR + 22]
    returns = model.candidate_returns(candidates, seeds, _callback(model))
    T = env.get_attr("max_episode_steps")[0]
    for c in range(model.pop_size):
        model.policy.load_from_vector(candidates[c].astype(np.float32))
        policy = LearnedPolicy(
            model,
            None,
            10.0,
            1e-8,
            EnvConfig(**config.env_kwargs),
            config.to_dict(),
            frame_stack=3,
            previous_action=True,
        )
        venv = TwoPlateWingVectorEnv(len(seeds), max_episode_steps=T, **config.env_kwargs)
        obs, _ = venv.reset(seed=seeds)
        total, alive, memory, start = np.zeros(len(seeds)), np.ones(len(seeds), dtype=bool), None, True
        for t in range(T):
            action, memory = policy.predict(obs, state=memory, episode_start=np.full(len(seeds), start))
            start = False
            obs, reward, terminated, truncated, _ = venv.step(action)
            total[alive] += reward[alive]
            total[alive & terminated] -= 0.1 * (T - t - 1)
            alive &= ~(terminated | truncated)
        np.testing.assert_allclose(returns[c], total.mean(), rtol=1e-5)
