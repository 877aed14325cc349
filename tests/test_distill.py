"""Expert distillation: behaviour cloning recovers a linear expert, DAgger aggregates the expert's labels of the
student's own states, and a run's policy starts as the cloned expert."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.learning.distill import (
    DISTILL_SEED,
    DistillConfig,
    LinearStudent,
    behaviour_cloning,
    collect,
    dagger,
    fit_linear,
    make_expert,
)
from agents.learning.memory import History, HistorySpec

SENSORS = {"observation": "sensors", "obs_noise": 0.01}


class ReadingsExpert:
    """A known linear expert of the last 3 readings (no memory of its actions): ``clip(G [y_k, y_k-1, y_k-2])``."""

    def __init__(self, G: np.ndarray) -> None:
        self.G = G
        self.history: History | None = None

    def reset(self) -> None:
        self.history = None

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        if self.history is None or self.history.n != len(obs):
            self.history = History(HistorySpec(3, 0), len(obs), obs.shape[1], 4)
            self.history.start(obs)
        else:
            self.history.observe(obs)
            start = np.asarray(episode_start, dtype=bool)
            if start.any():
                self.history.start(obs, start)
        return self.act(self.history.features), state

    def act(self, features: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(features[:, : self.G.shape[1]], dtype=np.float64) @ self.G.T, -1, 1).astype(
            np.float32
        )


def _expert() -> ReadingsExpert:
    return ReadingsExpert(np.random.default_rng(0).normal(0.0, 0.05, (4, 12)))


def test_a_filtering_experts_labels_of_a_students_flight_are_those_of_the_expert_watching_it() -> None:
    """DAgger's LQG labels the student's episodes from a filter that is told the torques the plant got:
    the same labels as an LQG that watches the student fly (predict, then applied(the student's action))."""
    from agents.controllers import LQGController
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    kw = {**SENSORS, "flow_speed": 0.2}
    spec, N, T = HistorySpec(2, 1), 4, 30
    push = np.full(4, 0.3, dtype=np.float32)  # a student that pushes, far from what the LQG would do

    data, _ = collect(
        make_expert("lqg", kw), kw, spec, episodes=N, steps=T, student=lambda f: np.tile(push, (len(f), 1)), beta=0.0
    )
    env = TwoPlateWingVectorEnv(N, max_episode_steps=T, **kw)
    obs, _ = env.reset(seed=[DISTILL_SEED + i for i in range(N)])
    watching, blind = LQGController.from_env(env), LQGController.from_env(env)
    labels, blind_labels = [], []
    for t in range(T):
        labels.append(watching.predict(obs, episode_start=np.full(N, t == 0))[0])
        blind_labels.append(blind.predict(obs, episode_start=np.full(N, t == 0))[0])
        watching.applied(np.tile(push, (N, 1)))
        obs, *_ = env.step(np.tile(push, (N, 1)))
    want = np.concatenate(labels)
    assert data.labels.shape == want.shape  # no episode ends within the 30 steps
    np.testing.assert_allclose(data.labels, want, atol=1e-6)
    assert np.abs(np.concatenate(blind_labels) - want).max() > 1e-3  # a filter not told would label otherwise


def test_the_wing_teacher_flies_each_drawn_wing_better_than_the_nominal_design() -> None:
    """The privileged teacher (``lqg-transient-wing``) designs on each episode's own drawn wing: on the same
    episodes of widely drawn wings its mean cost is below the nominal transient LQG's, and each row's labels are
    those of the LQG designed on that row's wing."""
    from agents.controllers import LQGController
    from flutter_env.plant.config import EnvConfig
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    kw = {**SENSORS, "flow_speed": 0.45, "uncertainty": {"k1": 0.3, "g1": 0.3, "c1": 0.5}}
    spec, N, T = HistorySpec(1, 0), 6, 200
    _, nominal = collect(make_expert("lqg-transient", kw), kw, spec, episodes=N, steps=T)
    data, teacher = collect(make_expert("lqg-transient-wing", kw), kw, spec, episodes=N, steps=T)
    assert teacher["expert_cost"] < nominal["expert_cost"]
    env = TwoPlateWingVectorEnv(N, max_episode_steps=T, **kw)
    obs, info = env.reset(seed=[DISTILL_SEED + i for i in range(N)])
    base = EnvConfig(**kw).replace(uncertainty=None)
    own = LQGController.from_env(base.replace(params=info["params"][2]), 0.45, transient=True)
    first = own.predict(obs[2:3], episode_start=np.ones(1, dtype=bool))[0]
    np.testing.assert_allclose(data.labels[2], np.ravel(first), atol=1e-6)  # row 2's first label: its own design


def test_an_lqg_experts_allowance_is_its_filters() -> None:
    """``force_noise`` reaches the expert's filter: on the exact plant a smaller allowance is a different, and
    (the transient filter's only error being the measurement noise) cheaper, expert on the same episodes."""
    kw = {**SENSORS, "flow_speed": 0.3}
    spec = HistorySpec(1, 0)
    _, robust = collect(make_expert("lqg-transient", kw), kw, spec, episodes=8, steps=300)
    _, tuned = collect(make_expert("lqg-transient", kw, force_noise=2e-4), kw, spec, episodes=8, steps=300)
    assert tuned["expert_cost"] < 0.9 * robust["expert_cost"]
    with pytest.raises(ValueError, match="force_noise is the allowance of an LQG expert"):
        make_expert("hinf", kw, force_noise=1e-3)


@pytest.mark.slow
def test_behaviour_cloning_recovers_a_known_linear_expert() -> None:
    expert = _expert()
    spec = HistorySpec(3, 2)  # the student also sees two actions, which the expert does not use
    student, data = behaviour_cloning(expert, SENSORS, spec, episodes=16, steps=60, ridge=0.0)
    assert len(data) == 16 * 60 and data.features.shape[1] == spec.size(4, 4)
    np.testing.assert_allclose(student.W[:, :12], expert.G, atol=2e-4)
    np.testing.assert_allclose(student.W[:, 12:], 0.0, atol=2e-4)


def test_dagger_aggregates_the_experts_labels_of_the_students_own_states() -> None:
    expert = _expert()
    spec = HistorySpec(3, 1)
    rounds: list[LinearStudent] = []

    def fit(data: Any) -> LinearStudent:
        s = fit_linear(data)
        s.W *= 0.5  # a poor student, so that its states differ from the expert's
        rounds.append(s)
        return s

    student, data, log = dagger(expert, SENSORS, spec, iterations=2, episodes=8, steps=40, beta=0.0, fit=fit)
    assert [e["iteration"] for e in log] == [0, 1, 2] and [e["rows"] for e in log] == [320, 640, 960]
    np.testing.assert_array_equal(np.bincount(data.iteration), [320, 320, 320])
    bc, _ = collect(expert, SENSORS, spec, episodes=8, steps=40)  # iteration 0 is behaviour cloning's data
    np.testing.assert_array_equal(data.features[:320], bc.features)
    # every row is labelled by the expert on the history the student flew (its actions in the inputs)
    np.testing.assert_allclose(data.labels, expert.act(data.features), atol=1e-6)
    later = data.features[data.iteration == 2]
    assert np.abs(later[:, 12:]).max() > 0
    # the round-2 episodes were flown by round 1's student (rows step by step, 8 episodes each)
    np.testing.assert_allclose(later[8:, 12:], rounds[1].act(later[:-8]), atol=1e-6)
    assert student is rounds[-1] and np.isfinite(log[1]["student_cost"]) and np.isnan(log[0]["student_cost"])


@pytest.mark.slow
def test_the_lqg_is_cloned_into_a_history_linear_policy_nearly_exactly() -> None:
    expert = make_expert("lqg", SENSORS)
    student, data = behaviour_cloning(expert, SENSORS, HistorySpec(8, 8), episodes=16, steps=200)
    err = np.sqrt(np.mean((student.act(data.features) - data.labels) ** 2))
    assert err < 1e-6 * np.sqrt(np.mean(data.labels**2))


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        ({"expert": "pid"}, "distill expert must be one of"),
        ({"iterations": -1}, "iterations must be an integer >= 0"),
        ({"beta": 2}, r"beta must be in \[0, 1\]"),
        ({"teacher": "lqg"}, r"unknown key\(s\) \['teacher'\]"),
        ({"expert": "hinf", "force_noise": 1e-4}, "distill force_noise is the allowance of an LQG expert"),
        ({"expert": "lqg-transient", "force_noise": -1.0}, r"distill force_noise must be >= 0"),
    ],
)
def test_bad_distill_settings_name_themselves(value: dict[str, Any], pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        DistillConfig.parse(value)


@pytest.mark.slow
def test_a_distilled_policy_starts_as_the_expert() -> None:
    """The config's ``distill`` (what training runs before the RL steps): the ARS policy then acts, through the
    deployed path (LearnedPolicy with the history input), as the LQG on held-out episodes."""
    import dataclasses

    from agents.evaluation import evaluate_against_lqr
    from agents.learning.ars import BatchedARS, ScaledLinearPolicy
    from agents.learning.config import load_config
    from agents.learning.distill import initialize
    from agents.learning.policy_io import LearnedPolicy
    from agents.learning.train import make_training_env
    from flutter_env.plant.config import EnvConfig

    config = load_config(None, scenario="sensors-dagger", algo="ars")
    config = dataclasses.replace(
        config,
        n_envs=8,
        hyperparams={**config.hyperparams, "n_delta": 2, "n_eval_episodes": 2},
        distill={"expert": "lqg", "iterations": 1, "episodes": 32, "steps": 200},
    )
    model = BatchedARS(
        ScaledLinearPolicy,
        make_training_env(config, 0),
        seed=0,
        policy_kwargs={"state_scale": 4.5, "action_indices": list(range(32, 64)), "speed_indices": []},
        **config.model_kwargs(),
    )
    log = initialize(model, config, seed=0)
    assert [e["iteration"] for e in log] == [0, 1] and log[-1]["rms_error"] < 1e-6
    policy = LearnedPolicy(model, None, 10.0, 1e-8, EnvConfig(**SENSORS), config.to_dict(), history=HistorySpec(8, 8))
    out = evaluate_against_lqr(policy, SENSORS, episodes=20)
    assert out["reference"] == "LQG" and abs(out["total_cost_ratio"] - 1.0) < 1e-3


@pytest.mark.slow
def test_the_lqg_is_distilled_into_a_linear_ppo_actor_with_a_privileged_critic() -> None:
    import dataclasses

    from agents.evaluation import evaluate_against_lqr
    from agents.learning.algorithms import FastPPO
    from agents.learning.config import load_config
    from agents.learning.distill import initialize
    from agents.learning.policy_io import LearnedPolicy
    from agents.learning.train import make_training_env
    from flutter_env.plant.config import EnvConfig

    config = load_config(None, scenario="sensors-dagger", algo="ppo")
    config = dataclasses.replace(config, n_envs=8, distill={**(config.distill or {}), "episodes": 32, "iterations": 1})
    policy_class = config.policy_class()
    kwargs = {**config.resolved_policy_kwargs(), "speed_indices": [], "privileged_dim": 9}
    model = FastPPO(
        policy_class, make_training_env(config, 0), device="cpu", n_steps=64, batch_size=64, policy_kwargs=kwargs
    )
    initialize(model, config, seed=0)
    policy = LearnedPolicy(
        model, None, 10.0, 1e-8, EnvConfig(**SENSORS), config.to_dict(), history=HistorySpec(8, 8), privileged=9
    )
    assert abs(evaluate_against_lqr(policy, SENSORS, episodes=10)["total_cost_ratio"] - 1.0) < 1e-3
