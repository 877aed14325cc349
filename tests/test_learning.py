"""SAC, TD3, RecurrentPPO, seeds and statistics, workers, tuning, and run folders as transactions."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml

from agents.evaluation import EpisodeBatch, episode_metrics
from agents.learning.commands import build_parser
from agents.learning.config import ALGORITHMS, ZOO_KEYS, algorithm_arguments, load_config
from agents.learning.seeds import parse_seeds, time_to_target
from agents.storage import COMPLETE, IncompleteRunError
from agents.workers import TaskError, run_tasks
from flutter_env import commands

os.environ.setdefault("FLUTTER_ENV_NO_TENSORBOARD", "1")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BASE = {"n_envs": 2, "n_timesteps": 100, "policy": "MlpPolicy"}
FAST = {"progress_bar": False, "eval_episodes": 3, "test_episodes": 3}


def _write(tmp_path: Path, entry: dict[str, Any], name: str = "c.yml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"TwoPlateWing-v0": entry}))
    return path


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = commands.run(build_parser(), argv)
    except SystemExit as exc:  # parser.exit on a usage error
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _params(model: Any) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


# --- configs -------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_shipped_configs_hold_exactly_their_algorithms_arguments(algo: str) -> None:
    path = CONFIGS / ALGORITHMS[algo].config_file
    data = yaml.safe_load(path.read_text())
    allowed = set(ZOO_KEYS) | set(algorithm_arguments(algo)) | {"noise_type", "noise_std"}
    env_entry = data["TwoPlateWing-v0"]
    assert set(env_entry) <= allowed and "env_kwargs" not in env_entry  # rl-zoo3 reads it as it is
    for key in data:
        scenario = key.split("/", 1)[1] if "/" in key else None
        assert load_config(path, scenario=scenario, algo=algo).algo == algo


@pytest.mark.parametrize(
    ("algo", "entry", "pattern"),
    [
        ("ppo", {"tau": 0.01}, r"unknown key\(s\) \['tau'\].*PPO arguments"),
        ("td3", {"n_epochs": 3}, r"unknown key\(s\) \['n_epochs'\].*TD3 arguments"),
        ("sac", {"policy_delay": 2}, r"unknown key\(s\) \['policy_delay'\]"),
        ("ppo", {"noise_type": "normal", "noise_std": 0.1}, r"unknown key\(s\) \['noise_std', 'noise_type'\]"),
        ("ppo", {"batch_size": "sixty"}, "batch_size must be an integer, got 'sixty'"),
        ("ppo", {"n_steps": -5}, "n_steps must be an integer >= 1, got -5"),
        ("ppo", {"gamma": 7}, "gamma must be >= 0 and <= 1, got 7"),
        ("ppo_lstm", {"gae_lambda": -0.1}, "gae_lambda must be >= 0 and <= 1"),
        ("ppo", {"learning_rate": "exp_0.1"}, "learning_rate must be a number > 0 or 'lin_<value>'"),
        ("ppo", {"learning_rate": -1e-3}, "learning_rate must be a number > 0"),
        ("ppo", {"batch_size": 1}, "batch_size must be >= 2"),
        ("sac", {"ent_coef": "auto_x"}, "ent_coef must be a number >= 0, 'auto' or 'auto_<initial>'"),
        ("sac", {"train_freq": [1, "epoch"]}, "train_freq unit must be one of"),
        ("td3", {"gradient_steps": 0}, "gradient_steps must be -1"),
        ("td3", {"tau": 0}, "tau must be > 0"),
        ("td3", {"noise_type": "normal"}, "noise_type 'normal' needs noise_std"),
        ("td3", {"noise_type": "pink", "noise_std": 0.1}, "noise_type must be one of"),
        ("td3", {"action_noise": 0.1}, "action_noise cannot be set in a config file; use rl-zoo's noise_type"),
        ("ppo", {"frame_stack": 0}, "frame_stack must be an integer >= 1"),
        ("ars", {"previous_action": "yes"}, "previous_action must be true or false, got 'yes'"),
    ],
)
def test_config_values_are_checked_for_each_algorithm(
    tmp_path: Path, algo: str, entry: dict[str, Any], pattern: str
) -> None:
    with pytest.raises(ValueError, match=pattern) as info:
        load_config(_write(tmp_path, {**BASE, **entry}), algo=algo)
    assert "\n" not in str(info.value)


def test_previous_action_entries_and_flow_speed_entries_after_frame_stacking() -> None:
    import dataclasses

    from agents.learning.train import previous_action_indices, speed_indices

    config = load_config(None, scenario="sensors", algo="ars")
    assert config.previous_action and config.to_dict()["previous_action"] is True
    assert previous_action_indices(config) == [f * 8 + 4 + j for f in range(8) for j in range(4)]  # [y, a] frames
    assert speed_indices(config) == []
    speed = dataclasses.replace(config, env_kwargs={**config.env_kwargs, "observe_flow_speed": True}, frame_stack=2)
    assert speed_indices(speed) == [4, 13]  # [y (4), u, a (4)] per frame
    assert previous_action_indices(speed) == [5, 6, 7, 8, 14, 15, 16, 17]
    plain = load_config(None, algo="ars")
    assert not plain.previous_action and previous_action_indices(plain) == []
    assert "previous_action" not in plain.to_dict()


def test_a_bad_value_is_one_line_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, {**BASE, "n_steps": -5})
    code, _, err = _cli(["train", "--config", str(path), "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and err.count("\n") == 1 and "n_steps must be an integer >= 1, got -5" in err
    assert "Traceback" not in err
    code, _, err = _cli(["train", "--algo", "sac", "--config", str(path), "--seeds", "0-x"], capsys)
    assert code == 2 and "--seeds takes" in err


def test_yaml_lists_and_integral_floats_become_what_sb3_expects(tmp_path: Path) -> None:
    c = load_config(
        _write(
            tmp_path,
            {**BASE, "train_freq": [1, "episode"], "buffer_size": 1.0e5, "noise_type": "normal", "noise_std": 0.02},
        ),
        algo="td3",
    )
    assert c.model_kwargs()["train_freq"] == (1, "episode")
    assert c.noise_type == "normal" and c.noise_std == 0.02
    assert load_config(_write(tmp_path, {**BASE, "ent_coef": "auto_0.1"}), algo="sac").hyperparams["ent_coef"]


def test_parse_seeds() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3,1,2-3") == [3, 1, 2]
    for bad in ("4-2", "a", "-1", "1-"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


def test_time_to_target_is_the_first_held_out_crossing() -> None:
    curve = [
        {"seconds": 1.0, "best_test_total_cost_ratio": None},
        {"seconds": 2.0, "best_test_total_cost_ratio": 1.2},
        {"seconds": 3.0, "best_test_total_cost_ratio": 1.04},
        {"seconds": 4.0, "best_test_total_cost_ratio": 1.01},
    ]
    assert time_to_target(curve) == 3.0
    assert time_to_target(curve, target=1.0) is None


def test_total_cost_ratio_weighs_episodes_by_their_cost() -> None:
    T, N = 3, 2
    zeros = np.zeros((T, N))
    state_cost = np.array([[1.0, 10.0], [0.0, 0.0], [0.0, 0.0]])
    batch = EpisodeBatch(
        np.full((T + 1, N, 8), 0.01),
        np.zeros((T, N, 4)),
        state_cost,
        zeros,
        np.zeros(N, bool),
        np.full(N, T),
        np.full(N, 0.3),
        0.1,
        0.5,
        np.full(4, 0.2),
        ("phi1", "phi2", "theta1", "theta2"),
    )
    m = episode_metrics(batch, np.array([0.5, 10.0]))
    assert m["cost_ratio_vs_lqr"] == pytest.approx((2.0 + 1.0) / 2)
    assert m["total_cost_ratio"] == pytest.approx(11.0 / 10.5)


# --- policies ------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3"])
@pytest.mark.parametrize("observe_speed", [False, True])
def test_off_policy_equilibrium_actors_apply_zero_torque_at_rest(algo: str, observe_speed: bool) -> None:
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.env_util import make_vec_env

    from agents.learning.policies import EquilibriumSACPolicy, EquilibriumTD3Policy

    kwargs = {"flow_speed": (0.2, 0.5)} if observe_speed else {}
    env = make_vec_env("TwoPlateWing-v0", n_envs=1, env_kwargs=kwargs)
    cls, policy = (SAC, EquilibriumSACPolicy) if algo == "sac" else (TD3, EquilibriumTD3Policy)
    pk: dict[str, Any] = {"net_arch": [16, 16], "action_scale": 20.0}
    if algo == "td3":
        pk["squash"] = "clip"
    model = cls(policy, env, buffer_size=100, policy_kwargs=pk, seed=0)
    rest = np.zeros(9 if observe_speed else 8, dtype=np.float32)
    if observe_speed:
        rest[-1] = 0.4
    np.testing.assert_allclose(model.predict(rest, deterministic=True)[0], 0.0, atol=1e-7)
    moved = rest.copy()
    moved[0] = 0.05
    assert np.abs(model.predict(moved, deterministic=True)[0]).max() > 0
    zero = cls(policy, env, buffer_size=100, policy_kwargs={**pk, "output_init": 0.0}, seed=0)
    np.testing.assert_allclose(zero.predict(moved, deterministic=True)[0], 0.0, atol=1e-7)


def test_frame_stacked_policy_stacks_as_vec_frame_stack() -> None:
    """LearnedPolicy's own stack (used for evaluation) equals SB3's VecFrameStack (used for training)."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env.stacked_observations import StackedObservations

    from agents.learning.policy_io import LearnedPolicy
    from flutter_env.plant.config import EnvConfig

    class Echo:
        def predict(self, obs: np.ndarray, **kwargs: Any) -> tuple[np.ndarray, None]:
            return obs.copy(), None

    policy = LearnedPolicy(Echo(), None, 10.0, 1e-8, EnvConfig(), {}, frame_stack=3)
    ref = StackedObservations(2, 3, spaces.Box(-1, 1, (4,)))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2, 4)).astype(np.float32)
    expected = ref.reset(obs)
    got, memory = policy.predict(obs, None, np.ones(2, bool))
    np.testing.assert_array_equal(got, expected)
    for t in range(6):
        done = np.array([t == 2, False])
        obs = rng.normal(size=(2, 4)).astype(np.float32)
        infos: list[dict[str, Any]] = [{"terminal_observation": obs[i]} if done[i] else {} for i in range(2)]
        expected, _ = ref.update(obs, done, infos)
        got, memory = policy.predict(obs, memory, done)
        np.testing.assert_array_equal(got, expected)


# --- workers -------------------------------------------------------------------------------------
def _square_or_fail(task: dict[str, Any]) -> int:
    if task["x"] == 3:
        raise ValueError("three is not allowed")
    return task["x"] ** 2


def test_a_failed_task_is_named_and_the_others_finish() -> None:
    tasks = [{"name": f"task {x}", "x": x} for x in range(5)]
    results = run_tasks(_square_or_fail, tasks)
    assert [r for r in results if not isinstance(r, TaskError)] == [0, 1, 4, 16]
    err = results[3]
    assert isinstance(err, TaskError) and str(err) == "task 3: ValueError: three is not allowed"
    assert "_square_or_fail" in err.traceback
    with pytest.raises(ValueError, match="workers must be an integer >= 0"):
        run_tasks(_square_or_fail, tasks, workers=-1)


def test_a_missing_ray_names_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ImportError, match=r"flutter-env\[distributed\]"):
        run_tasks(_square_or_fail, [{"x": 1}], workers=2)


# --- run folders -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One complete smoke run (PPO, observations normalized) shared by the run-folder tests."""
    from agents.learning.train import train

    config = load_config(CONFIGS / "ppo.yml", scenario="smoke")
    config.normalize = {"norm_obs": True, "norm_reward": True}
    out = tmp_path_factory.mktemp("runs") / "run"
    train(config, out, seed=1, timesteps=256, eval_freq=128, checkpoint_freq=128, **FAST)
    return out


@pytest.mark.slow
def test_run_folder_is_complete_and_a_rerun_reuses_it(smoke_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    for name in (
        "run.json",
        "model.zip",
        "best_model.zip",
        "vecnormalize.npz",
        "best_vecnormalize.pkl",
        "config.yml",
        "meta.json",
        "evaluation.json",
        "evaluations.npz",
        "curve.json",
        COMPLETE,
    ):
        assert (smoke_run / name).is_file(), name
    assert not (smoke_run / "checkpoints").exists()  # removed once the run is complete
    assert not list(smoke_run.glob(".*partial"))
    meta = json.loads((smoke_run / "meta.json").read_text())
    evaluation = json.loads((smoke_run / "evaluation.json").read_text())
    assert meta["algo"] == "ppo" and meta["seed"] == 1 and evaluation["total_cost_ratio"] > 0
    policy = load_policy(smoke_run)
    assert policy.obs_rms is not None
    # the same config and seed again: reused, not retrained
    config = load_config(CONFIGS / "ppo.yml", scenario="smoke")
    config.normalize = {"norm_obs": True, "norm_reward": True}
    stamp = (smoke_run / "model.zip").stat().st_mtime_ns
    again = train(config, smoke_run, seed=1, timesteps=256, eval_freq=128, checkpoint_freq=128, **FAST)
    assert again.reused and again.evaluation == evaluation
    assert (smoke_run / "model.zip").stat().st_mtime_ns == stamp
    # another seed into the same folder: refused, naming the difference
    with pytest.raises(ValueError, match=r"complete run of another configuration \(seed: 1 there, 2 now\)"):
        train(config, smoke_run, seed=2, timesteps=256, eval_freq=128, **FAST)


@pytest.mark.slow
def test_missing_normalization_fails_loudly(smoke_run: Path, tmp_path: Path) -> None:
    import shutil

    from agents.learning.policy_io import load_policy

    broken = tmp_path / "broken"
    shutil.copytree(smoke_run, broken)
    for name in ("best_vecnormalize.npz", "best_vecnormalize.pkl"):
        (broken / name).unlink()
    with pytest.raises(ValueError, match=r"normalizes observations .* best_vecnormalize.npz is missing"):
        load_policy(broken)


@pytest.mark.slow
def test_an_incomplete_run_is_named_by_every_command(
    smoke_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    partial = tmp_path / "partial"
    shutil.copytree(smoke_run, partial)
    (partial / COMPLETE).unlink()
    with pytest.raises(IncompleteRunError, match=r"incomplete run folder .*flutter-env train --resume --out"):
        load_policy(partial)
    code, _, err = _cli(["inspect", str(partial)], capsys)
    assert code == 2 and "is an incomplete run folder" in err
    config = load_config(CONFIGS / "ppo.yml", scenario="smoke")
    config.normalize = {"norm_obs": True, "norm_reward": True}
    with pytest.raises(IncompleteRunError, match="continue it with `flutter-env train --resume"):
        train(config, partial, seed=1, timesteps=256, eval_freq=128, **FAST)


def _interrupt_at(steps: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= steps:
                raise KeyboardInterrupt
            return True

    return Interrupt()


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "total", "stop", "every"), [("ppo", 768, 600, 256), ("td3", 240, 150, 40)])
def test_resume_after_an_interruption_ends_with_the_same_model(
    tmp_path: Path, algo: str, total: int, stop: int, every: int
) -> None:
    from agents.learning.config import ALGORITHMS
    from agents.learning.policy_io import load_model
    from agents.learning.train import TrainingInterrupted, train

    config = load_config(None, scenario="smoke", algo=algo)
    kwargs = {"seed": 5, "timesteps": total, "eval_freq": every, "checkpoint_freq": every, **FAST}
    straight = train(config, tmp_path / "straight", **kwargs)
    with pytest.raises(
        TrainingInterrupted,
        match=r"kept the checkpoint at \d+ timesteps .*`flutter-env train "
        r"--resume --out",
    ) as info:
        train(config, tmp_path / "cut", callbacks=[_interrupt_at(stop)], **kwargs)
    assert isinstance(info.value, KeyboardInterrupt) and 0 < info.value.checkpoint <= stop
    resumed = train(config, tmp_path / "cut", resume=True, **kwargs)
    assert resumed.resumed_from == info.value.checkpoint
    cls = ALGORITHMS[algo].cls()
    a, b = load_model(cls, tmp_path / "straight" / "model.zip"), load_model(cls, tmp_path / "cut" / "model.zip")
    for key, value in _params(a).items():
        assert torch.equal(value, _params(b)[key]), key
    drop = ("train_seconds",)
    assert {k: v for k, v in resumed.evaluation.items() if k not in drop} == {
        k: v for k, v in straight.evaluation.items() if k not in drop
    }
    assert [e["eval_cost"] for e in resumed.curve] == [e["eval_cost"] for e in straight.curve]


def test_an_interrupted_train_command_says_how_to_resume_and_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import agents.learning.train as train_module

    def interrupted(config: Any, out: Any, **kwargs: Any) -> Any:
        raise train_module.TrainingInterrupted(Path(out), 300, 256)

    monkeypatch.setattr(train_module, "train", interrupted)
    code, _, err = _cli(["train", "--scenario", "smoke", "--out", str(tmp_path / "r")], capsys)
    assert code == 130
    assert "interrupted at 300 timesteps; kept the checkpoint at 256" in err
    assert f"flutter-env train --resume --out {tmp_path / 'r'}" in err


@pytest.mark.slow
def test_seeds_on_two_ray_workers_equal_the_sequential_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "train",
        "--scenario",
        "smoke",
        "--seeds",
        "0-1",
        "--eval-freq",
        "256",
        "--eval-episodes",
        "3",
        "--test-episodes",
        "10",
        "--checkpoint-freq",
        "0",
    ]
    code, out, _ = _cli([*args, "--out", str(tmp_path / "seq")], capsys)
    assert code == 0 and "IQM sum J / sum J_ref" in out
    code, out, _ = _cli([*args, "--out", str(tmp_path / "ray"), "--workers", "2"], capsys)
    assert code == 0 and "local Ray with 2 workers" in out
    seq = json.loads((tmp_path / "seq" / "aggregate.json").read_text())["groups"]["ppo-smoke"]
    ray = json.loads((tmp_path / "ray" / "aggregate.json").read_text())["groups"]["ppo-smoke"]
    assert [s["total_cost_ratio"] for s in seq["per_seed"]] == [s["total_cost_ratio"] for s in ray["per_seed"]]
    assert seq["total_cost_ratio"] == ray["total_cost_ratio"] and seq["cost_ratio"] == ray["cost_ratio"]
    for name in ("aggregate.md", "profile.png", "curves.png"):
        assert (tmp_path / "ray" / name).is_file(), name
    # a second run of the same command reuses every seed
    code, out, _ = _cli([*args, "--out", str(tmp_path / "seq")], capsys)
    assert code == 0 and out.count(": reused,") == 2


@pytest.mark.slow
def test_a_sweep_without_test_episodes_reports_its_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # (the progress line once formatted the missing held-out ratios and crashed after the first run)
    code, out, _ = _cli(
        [
            "train",
            "--scenario",
            "smoke",
            "--seeds",
            "0-1",
            "--eval-freq",
            "256",
            "--eval-episodes",
            "3",
            "--test-episodes",
            "0",
            "--checkpoint-freq",
            "0",
            "--out",
            str(tmp_path),
        ],
        capsys,
    )
    assert code == 0
    assert out.count("no held-out test (--test-episodes 0)") == 2
    assert "| ppo-smoke (no held-out test) | 2 | n/a [n/a, n/a] |" in out
    per_seed = json.loads((tmp_path / "aggregate.json").read_text())["groups"]["ppo-smoke"]["per_seed"]
    assert [s["seed"] for s in per_seed] == [0, 1] and all(s["total_cost_ratio"] is None for s in per_seed)


@pytest.mark.slow
def test_recurrent_and_sac_smoke_runs_reload_and_act(tmp_path: Path) -> None:
    from agents.evaluation import rollout
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train

    config = load_config(None, scenario="smoke", algo="ppo_lstm")
    config.env_kwargs.update(observation="sensors", obs_noise=0.01)
    result = train(config, tmp_path / "lstm", seed=0, timesteps=256, eval_freq=256, **FAST)
    assert result.evaluation["reference"] == "LQG"
    policy = load_policy(tmp_path / "lstm")
    assert policy.recurrent and policy.stateful
    a = rollout(policy, episodes=2, seed=7, env_kwargs=config.env_kwargs, max_steps=20, check_free_motion=False)
    b = rollout(
        load_policy(tmp_path / "lstm"),
        episodes=2,
        seed=7,
        env_kwargs=config.env_kwargs,
        max_steps=20,
        check_free_motion=False,
    )
    np.testing.assert_array_equal(a.states, b.states)
    config = load_config(None, scenario="smoke", algo="sac")
    config.frame_stack = 2
    train(config, tmp_path / "sac", seed=0, timesteps=200, eval_freq=100, **FAST)
    assert load_policy(tmp_path / "sac").frame_stack == 2


@pytest.mark.slow
def test_tune_shares_a_study_through_its_storage_and_writes_a_trainable_config(tmp_path: Path) -> None:
    from agents.learning.tune import tune

    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    kwargs = {
        "storage": storage,
        "scenario": "smoke",
        "timesteps": 128,
        "n_evaluations": 2,
        "eval_episodes": 2,
        "n_startup_trials": 1,
        "out": tmp_path / "best.yml",
        "log": lambda _: None,
    }
    first = tune("td3", trials=2, sampler_seed=0, **kwargs)
    second = tune("td3", trials=1, sampler_seed=1, **kwargs)  # another process would do the same
    assert first.study_name == second.study_name == "td3-TwoPlateWing-v0-smoke"
    assert second.n_trials == 3
    config = load_config(tmp_path / "best.yml", algo="td3")
    assert config.hyperparams["learning_rate"] == pytest.approx(second.best_params["learning_rate"])
    assert "flutter-env train --algo td3 --config" in (tmp_path / "best.yml").read_text()


@pytest.mark.slow
def test_fast_ppo_makes_exactly_sb3s_updates() -> None:
    from stable_baselines3 import PPO

    from agents.learning.algorithms import FastPPO
    from agents.learning.train import make_training_env

    config = load_config(None, scenario="smoke")
    models = []
    for cls in (PPO, FastPPO):
        env = make_training_env(config, 0)
        model = cls(
            config.policy_class(),
            env,
            policy_kwargs=config.resolved_policy_kwargs(),
            seed=0,
            device="cpu",
            **config.model_kwargs(),
        )
        model.learn(3 * config.n_envs * model.n_steps)
        models.append(_params(model))
    for key, value in models[0].items():
        assert torch.equal(value, models[1][key]), key


def test_atomic_writes_get_the_permissions_of_a_plain_open(tmp_path: Path) -> None:
    import os
    import stat

    from agents.storage import write_text

    mask = os.umask(0o022)
    try:
        write_text(tmp_path / "a.md", "x")
        (tmp_path / "plain.md").write_text("x")
    finally:
        os.umask(mask)
    mode = stat.S_IMODE((tmp_path / "a.md").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "plain.md").stat().st_mode) == 0o644


def test_iqm_is_rliables_aggregate_iqm_bit_for_bit_and_its_interval_is_reproducible() -> None:
    import warnings

    from rliable import library as rly
    from rliable import metrics

    from agents.learning.seeds import iqm, iqm_interval

    rng = np.random.default_rng(4)
    for runs in (1, 2, 3, 4, 5, 8, 13):
        for tasks in (1, 3):
            x = rng.standard_normal((runs, tasks)) * 7.0 + 1.0
            assert iqm(x) == metrics.aggregate_iqm(x)
    x = rng.standard_normal((5, 2))
    np.random.seed(1)  # noqa: NPY002  (rliable draws from numpy's global generator)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = rly.get_interval_estimates(
            {"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=300, random_state=np.random.RandomState(1)
        )
    np.random.seed(99)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    assert iqm_interval(x, reps=300, seed=1) == (point["x"][0], interval["x"][0, 0], interval["x"][1, 0])
    assert iqm_interval(x, reps=300, seed=1) == iqm_interval(x, reps=300, seed=1)  # reproducible
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002  (left as it was)
    with pytest.raises(ValueError, match="at least one score"):
        iqm([])
