"""GRUPolicy: ARS's recurrent policy, its numpy forward pass, its memory in training, saving and deployment."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("sb3_contrib")

from gymnasium import spaces

from agents.learning.config import load_config
from agents.learning.recurrent import GRUPolicy

OBS, ACT = spaces.Box(-np.inf, np.inf, (4,), np.float32), spaces.Box(-1.0, 1.0, (2,), np.float32)


def _policy(seed: int = 0, scale: float = 0.3) -> GRUPolicy:
    torch.manual_seed(seed)
    policy = GRUPolicy(OBS, ACT, hidden=5, state_scale=3.0, action_scale=2.0)
    with torch.no_grad():  # a read-out that acts (the policy starts from the zero one)
        policy.readout.weight.normal_(0.0, scale)
    return policy


def _reference(policy: GRUPolicy, observations: np.ndarray) -> np.ndarray:
    """The module docstring's recurrence in torch, one episode of rows at a time."""
    n = observations.shape[1]
    h = torch.zeros(n, policy.hidden)
    a = torch.zeros(n, 2)
    out = []
    with torch.no_grad():
        for y in observations:
            x = torch.cat([3.0 * torch.as_tensor(y, dtype=torch.float32), 2.0 * a], dim=1)
            gi, gh = x @ policy.gru.weight_ih.T, h @ policy.gru.weight_hh.T
            r, z, n = (slice(k * policy.hidden, (k + 1) * policy.hidden) for k in range(3))
            r_, z_ = torch.sigmoid(gi[:, r] + gh[:, r]), torch.sigmoid(gi[:, z] + gh[:, z] + policy.memory)
            h = (1.0 - z_) * torch.tanh(gi[:, n] + r_ * gh[:, n]) + z_ * h
            a = torch.clamp(policy.readout(torch.cat([h, x], dim=1)), -1.0, 1.0)
            out.append(a.numpy().copy())
    return np.array(out)


def test_the_numpy_forward_pass_is_the_gru_with_its_previous_action() -> None:
    policy = _policy()
    obs = np.random.default_rng(0).normal(0.0, 0.5, (12, 3, 4)).astype(np.float32)
    state, actions = None, []
    for y in obs:
        a, state = policy.predict(y, state, episode_start=None)
        actions.append(a)
    np.testing.assert_allclose(np.array(actions), _reference(policy, obs), atol=2e-6)
    with torch.no_grad():  # SB3's stateless forward: the first step of an episode
        first = torch.clamp(policy(torch.as_tensor(obs[0])), -1.0, 1.0).numpy()
    np.testing.assert_allclose(first, actions[0], atol=2e-6)
    assert np.abs(np.array(actions)).max() > 0.05  # (the read-out acts: the comparison means something)
    # at rest the torque is zero and stays so
    rest, state = policy.predict(np.zeros((2, 4)), None)
    for _ in range(3):
        rest, state = policy.predict(np.zeros((2, 4)), state)
    assert np.array_equal(rest, np.zeros((2, 2)))


def test_the_memory_restarts_where_an_episode_starts() -> None:
    policy = _policy()
    rng = np.random.default_rng(1)
    state = None
    for _ in range(5):
        _, state = policy.predict(rng.normal(0.0, 0.5, (3, 4)), state)
    y = rng.normal(0.0, 0.5, (3, 4))
    a, _ = policy.predict(y, state, episode_start=np.array([False, True, False]))
    fresh, _ = policy.predict(y, None)
    np.testing.assert_allclose(a[1], fresh[1], atol=1e-7)
    assert not np.allclose(a[[0, 2]], fresh[[0, 2]])  # the others remember


def test_a_batched_rollout_flies_each_candidate_as_itself() -> None:
    policy = _policy()
    rng = np.random.default_rng(2)
    vectors = rng.normal(0.0, 0.3, (3, sum(p.numel() for p in policy.parameters())))
    candidate = np.array([0, 0, 1, 1, 2, 2])
    obs = rng.normal(0.0, 0.5, (6, 6, 4))
    state = policy.batched_gains(vectors, candidate)
    batched = np.array([policy.batched_actions(state, y) for y in obs])
    for c in range(3):
        policy.load_from_vector(vectors[c].astype(np.float32))
        rows = candidate == c
        np.testing.assert_allclose(batched[:, rows], _reference(policy, obs[:, rows]), atol=1e-5)


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="hidden"):
        GRUPolicy(OBS, ACT, hidden=0)
    with pytest.raises(ValueError, match="state_scale"):
        GRUPolicy(OBS, ACT, state_scale=-1.0)


def _config():  # type: ignore[no-untyped-def]
    config = load_config(None, scenario="sensors-gru", algo="ars")
    return dataclasses.replace(
        config,
        n_envs=8,
        hyperparams={**config.hyperparams, "n_delta": 2, "n_eval_episodes": 2},
        env_wrapper=[("gymnasium.wrappers.TimeLimit", {"max_episode_steps": 40})],
        env_kwargs={**config.env_kwargs, "observe_flow_speed": True},  # (as the benchmark's tracks observe)
    )


def test_a_trained_gru_is_saved_and_acts_with_its_memory(tmp_path: Path) -> None:
    from agents.evaluation import TEST_SEED, rollout
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    config = _config()
    result = train(
        config, tmp_path / "run", seed=0, timesteps=2000, progress_bar=False, eval_episodes=2, test_episodes=0
    )
    assert result.timesteps >= 2000
    policy = load_policy(tmp_path / "run", "final")
    assert policy.stateful and isinstance(policy.model.policy, GRUPolicy)
    # the search moved the read-out off the zero policy: the deployed policy acts, and with memory
    y = np.random.default_rng(3).normal(0.0, 0.3, (6, 5)).astype(np.float32)
    a, state = policy.predict(y[:3], None, episode_start=np.ones(3, dtype=bool))
    b, _ = policy.predict(y[3:], state, episode_start=np.zeros(3, dtype=bool))
    c, _ = policy.predict(y[3:], None, episode_start=np.ones(3, dtype=bool))
    assert np.abs(a).max() > 0 and not np.allclose(b, c)
    # the saved parameters are the trained model's
    from agents.learning.ars import BatchedARS

    saved = BatchedARS.load(str(tmp_path / "run" / "model.zip"), device="cpu").policy
    np.testing.assert_array_equal(
        torch.nn.utils.parameters_to_vector(saved.parameters()).detach().numpy(),
        torch.nn.utils.parameters_to_vector(policy.model.policy.parameters()).detach().numpy(),
    )
    # the benchmark names it by its scenario and flies the run's policy as any learned controller
    from agents.benchmark.config import load_benchmark
    from agents.benchmark.controllers import learned

    path = tmp_path / "b.yml"
    path.write_text(
        "tracks: {s: {env: {observation: sensors, obs_noise: 0.01}}}\nsets: {q: {tracks: [s], controllers: [ars], "
        "learning: {ars: {tracks: {s: {scenario: sensors-gru}}}}, "
        "grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}"
    )
    bset = load_benchmark(path, "q")
    assert bset.learning_spec("ars", "s") == {"scenario": "sensors-gru"}
    (track,) = bset.tracks
    sc = track.scenarios()[0]
    controller = learned(tmp_path / "run", track, sc)
    batch = rollout(controller, episodes=2, seed=TEST_SEED, env_kwargs=track.env_kwargs(sc), max_steps=20)
    assert np.isfinite(batch.cost).all()


def test_the_gru_keeps_its_own_memory_and_takes_no_history_input(tmp_path: Path) -> None:
    from agents.learning.train import train

    config = dataclasses.replace(_config(), history={"readings": 2, "actions": 2})
    with pytest.raises(ValueError, match="GRUPolicy keeps its own memory"):
        train(config, tmp_path / "run", seed=0, timesteps=100, progress_bar=False, eval_episodes=0, test_episodes=0)
    assert not (tmp_path / "run").exists()
