"""PPO training: config validation, the SB3 VecEnv adapter, run folders, reload, linearization."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.learning.config import ZOO_KEYS, load_config
from agents.learning.policies import EquilibriumMlpPolicy
from agents.learning.policy_io import LearnedPolicy, linearize, load_policy
from agents.learning.vec_env import NativeVecEnv
from agents.learning.wrappers import FailurePenalty, failure_penalty
from flutter_env.plant.config import EnvConfig
from flutter_env.vector_env import TwoPlateWingVectorEnv

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "ppo.yml"


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump(data))
    return path


BASE = {"n_envs": 2, "n_timesteps": 100, "policy": "MlpPolicy"}


@pytest.mark.slow
def test_shipped_config_loads_and_its_env_entry_is_rl_zoo_compatible() -> None:
    config = load_config(CONFIG)
    assert config.policy_class() is EquilibriumMlpPolicy
    raw = yaml.safe_load(CONFIG.read_text())["TwoPlateWing-v0"]
    # rl-zoo3 passes every key that is not one of its own to PPO: they must all be PPO arguments
    ppo_args = {k: v for k, v in raw.items() if k not in ZOO_KEYS}
    assert "env_kwargs" not in raw
    assert isinstance(raw["policy_kwargs"], dict) and isinstance(raw["normalize"], dict)
    env = make_vec_env("TwoPlateWing-v0", n_envs=raw["n_envs"])
    ppo_args = {k: (3e-4 if k == "learning_rate" else v) for k, v in ppo_args.items()}
    PPO(config.policy_class(), env, policy_kwargs=raw["policy_kwargs"], **ppo_args)
    # (every scenario of it loads: test_every_shipped_scenario_loads_and_its_env_is_valid)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "ars", "ppo_lstm"])
def test_every_shipped_scenario_loads_and_its_env_is_valid(algo: str) -> None:
    """Every ``TwoPlateWing-v0/<scenario>`` of a shipped config validates, its env keywords included (a typo in a
    new scenario fails here rather than in the benchmark run that names it)."""
    from agents.configs import config_path
    from agents.learning.config import algorithm, read_yaml

    data = read_yaml(Path(config_path(None, algorithm(algo).config_file)))
    names = [k.split("/", 1)[1] for k in data if k.startswith("TwoPlateWing-v0/")]
    assert names, "no scenario in the shipped config"
    for name in names:
        config = load_config(None, scenario=name, algo=algo)
        EnvConfig(**config.env_kwargs)


@pytest.mark.parametrize(
    ("entry", "pattern"),
    [
        ({**BASE, "bogus": 1}, r"unknown key\(s\) \['bogus'\]"),
        ({**BASE, "n_stpes": 128}, r"unknown key\(s\) \['n_stpes'\]"),
        ({**BASE, "env_kwargs": {"flow_speed": 1}}, "env_kwargs belongs in a scenario"),
        ({**BASE, "normalize": "dict(norm_obs=False)"}, "strings are not evaluated"),
        ({**BASE, "policy_kwargs": "dict(net_arch=[8])"}, "strings are not evaluated"),
        ({**BASE, "learning_rate": "exp_0.1"}, "learning_rate must be a number > 0 or 'lin_<value>'"),
        ({**BASE, "policy": "agents.learning.policies.Nope"}, "cannot be imported"),
        ({**BASE, "env_wrapper": [{"not_a_module.W": {}}]}, "env_wrapper 'not_a_module.W' is outside the names"),
        (
            {**BASE, "env_wrapper": [{"agents.learning.wrappers.Nope": {}}]},
            "env_wrapper 'agents.learning.wrappers.Nope' cannot be imported",
        ),
        ({**BASE, "n_envs": 0}, "n_envs must be an integer >= 1"),
        ({"n_envs": 2, "policy": "MlpPolicy"}, "needs 'n_timesteps'"),
    ],
)
def test_config_errors_name_the_key(tmp_path: Path, entry: dict, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        load_config(_write(tmp_path, {"TwoPlateWing-v0": entry}))


def test_scenarios_merge_over_the_env_entry(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        {
            "TwoPlateWing-v0": {**BASE, "policy_kwargs": {"net_arch": [8], "log_std_init": -3.0}, "gamma": 0.99},
            "TwoPlateWing-v0/fast": {"env_kwargs": {"flow_speed": 1.0}, "policy_kwargs": {"log_std_init": -2.0}},
        },
    )
    c = load_config(path, scenario="fast")
    assert c.env_kwargs == {"flow_speed": 1.0}
    assert c.policy_kwargs == {"net_arch": [8], "log_std_init": -2.0} and c.ppo["gamma"] == 0.99
    with pytest.raises(ValueError, match=r"no scenario 'slow' .* scenarios: \['fast'\]"):
        load_config(path, scenario="slow")
    with pytest.raises(ValueError, match="no entry for env 'Other-v0'"):
        load_config(path, env_id="Other-v0")
    with pytest.raises(ValueError, match="learning_rate"):
        load_config(
            _write(tmp_path, {"TwoPlateWing-v0": BASE, "TwoPlateWing-v0/x": {"learning_rate": True}}), scenario="x"
        )


def test_native_vec_env_equals_dummy_vec_env_of_single_envs() -> None:
    """Same-step autoreset, terminal observations and the failure penalty, against SB3's own stack."""
    kw = {"angle_limit": 0.2, "init_scale": 0.1}
    native = NativeVecEnv(TwoPlateWingVectorEnv(3, max_episode_steps=60, **kw), penalty_per_step=0.05)
    dummy = DummyVecEnv(
        [
            (
                lambda: FailurePenalty(
                    gym.wrappers.TimeLimit(gym.make("TwoPlateWing-v0", max_episode_steps=1000, **kw), 60), per_step=0.05
                )
            )
            for _ in range(3)
        ]
    )
    native.seed(4)
    dummy.seed(4)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    dones = 0
    for _ in range(300):
        a = rng.uniform(-1, 1, (3, 4)).astype(np.float32)
        o1, r1, d1, i1 = native.step(a)
        o2, r2, d2, i2 = dummy.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            dones += 1
            np.testing.assert_array_equal(i1[k]["terminal_observation"], i2[k]["terminal_observation"])
            assert i1[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"]
    assert dones > 3


def test_failure_penalty_counts_the_remaining_time() -> None:
    env = FailurePenalty(gym.make("TwoPlateWing-v0", angle_limit=0.06, max_episode_steps=500), per_step=0.1)
    assert env.max_episode_steps == 500
    env.reset(seed=0, options={"state": [0.059, 0, 0, 0, 0.5, 0, 0, 0]})
    _, reward, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["failure_penalty"] == pytest.approx(0.1 * 499)
    assert reward == pytest.approx(-(info["state_cost"] + info["control_cost"]) - 49.9)
    assert failure_penalty(np.array([3, -1]), 2.0).tolist() == [6.0, 0.0]


def _linear_policy(normalize: bool) -> tuple[LearnedPolicy, np.ndarray, np.ndarray]:
    env = make_vec_env("TwoPlateWing-v0", n_envs=1)
    model = PPO(
        EquilibriumMlpPolicy,
        env,
        n_steps=8,
        batch_size=8,
        policy_kwargs={"net_arch": {"pi": [], "vf": [8]}, "state_scale": 20.0},
    )
    W = np.random.default_rng(0).normal(size=(4, 8))
    with torch.no_grad():
        model.policy.action_net.weight.copy_(torch.as_tensor(W))
        model.policy.action_net.bias.fill_(0.3)  # cancelled by the equilibrium subtraction
    obs_rms = None
    std = np.ones(8)
    if normalize:
        from stable_baselines3.common.running_mean_std import RunningMeanStd

        obs_rms = RunningMeanStd(shape=(8,))
        obs_rms.mean = np.linspace(-0.01, 0.01, 8)
        obs_rms.var = np.linspace(0.5, 2.0, 8) ** 2
        std = np.sqrt(obs_rms.var + 1e-8)
    policy = LearnedPolicy(model, obs_rms, 10.0, 1e-8, EnvConfig(), {"env_kwargs": {}})
    expected = -0.2 * W * 20.0 / std  # K = -max_torque * dmu/dz * scale * dz/dx
    return policy, expected, W


@pytest.mark.parametrize("normalize", [False, True])
def test_linearized_gain_of_a_linear_policy_is_that_gain(normalize: bool) -> None:
    policy, expected, _ = _linear_policy(normalize)
    np.testing.assert_allclose(linearize(policy), expected, rtol=1e-5, atol=1e-7)
    # and the policy applies zero torque at rest despite its bias (when the equilibrium maps to 0)
    if not normalize:
        action, _ = policy.predict(np.zeros(8, dtype=np.float32))
        np.testing.assert_allclose(action, 0.0, atol=1e-7)


@pytest.mark.slow
def test_equilibrium_policy_trains_and_keeps_zero_torque_at_rest() -> None:
    env = make_vec_env("TwoPlateWing-v0", n_envs=2, seed=0)
    model = PPO(
        EquilibriumMlpPolicy,
        env,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        seed=0,
        policy_kwargs={"net_arch": {"pi": [16], "vf": [16]}, "quadratic_value": True},
    )
    model.learn(128)
    action, _ = model.predict(np.zeros(8, dtype=np.float32), deterministic=True)
    np.testing.assert_allclose(action, 0.0, atol=1e-7)
    sampled = make_vec_env("TwoPlateWing-v0", n_envs=1, env_kwargs={"flow_speed": (0.2, 0.5)})
    model = PPO(EquilibriumMlpPolicy, sampled, n_steps=8, batch_size=8)
    rest = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0.4], dtype=np.float32)
    np.testing.assert_allclose(model.predict(rest, deterministic=True)[0], 0.0, atol=1e-7)
    # gSDE: the exploration noise is state-dependent and vanishes at rest too
    sde = PPO(
        EquilibriumMlpPolicy,
        env,
        n_steps=8,
        batch_size=8,
        use_sde=True,
        seed=0,
        policy_kwargs={"net_arch": {"pi": [], "vf": [8]}},
    )
    sde.policy.reset_noise(1)
    np.testing.assert_allclose(sde.predict(np.zeros(8, dtype=np.float32), deterministic=False)[0], 0.0, atol=1e-7)
    away = np.full(8, 0.05, dtype=np.float32)
    assert not np.allclose(sde.predict(away, deterministic=False)[0], sde.predict(away, deterministic=True)[0])


@pytest.mark.slow
def test_train_cli_smoke_run_folder_and_reload(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    cli = [sys.executable, "-m", "agents.learning.commands"]
    proc = subprocess.run(
        [
            *cli,
            "train",
            "--config",
            str(CONFIG),
            "--scenario",
            "smoke",
            "--seed",
            "3",
            "--out",
            str(out),
            "--no-progress",
            "--test-episodes",
            "3",
            "--eval-freq",
            "256",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "J / J_ref" in proc.stdout and "sum J ratio" in proc.stdout
    for name in (
        "model.zip",
        "best_model.zip",
        "vecnormalize.pkl",
        "best_vecnormalize.npz",
        "config.yml",
        "meta.json",
        "evaluation.json",
        "evaluations.npz",
        "run.json",
        "COMPLETE.json",
    ):
        assert (out / name).exists(), name
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["timesteps"] == 512 and "--scenario" in meta["command"]
    assert meta["versions"]["stable-baselines3"] != "not installed"
    resolved = yaml.safe_load((out / "config.yml").read_text())
    assert resolved["n_envs"] == 4 and resolved["policy_kwargs"]["net_arch"] == {"pi": [8], "vf": [8]}
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["episodes"] == 3 and "cost_ratio" in evaluation and "total_cost_ratio" in evaluation
    # reload: identical deterministic actions, twice
    obs = np.random.default_rng(0).normal(0, 0.05, (5, 8)).astype(np.float32)
    a1 = load_policy(out, "final").predict(obs)[0]
    a2 = load_policy(out, "final").predict(obs)[0]
    model = PPO.load(out / "model.zip")
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(a1, model.predict(obs, deterministic=True)[0])
    # inspect works on the run and its JSON parses
    report = subprocess.run(
        [*cli, "inspect", str(out), "--json"], capture_output=True, text=True, check=True, timeout=300
    )
    data = json.loads(report.stdout)
    assert np.array(data["K_pi"]).shape == (4, 8) and "gain_distance" in data
    # the same run again is reused; a different one into the same folder is refused (in-process: the same handler)
    from agents.learning.commands import main

    assert (
        main(
            [
                "train",
                "--config",
                str(CONFIG),
                "--scenario",
                "smoke",
                "--seed",
                "3",
                "--out",
                str(out),
                "--no-progress",
                "--test-episodes",
                "3",
                "--eval-freq",
                "256",
            ]
        )
        == 0
    )
    assert "reused, not retrained" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        main(["train", "--scenario", "smoke", "--out", str(out), "--no-progress"])
    assert info.value.code == 2
    assert (
        "holds a complete run of another configuration (eval_freq: 256 there, 50000 now; seed: 3 there, 0 now)"
        in capsys.readouterr().err
    )


def test_native_path_rejects_wrappers_it_cannot_honour() -> None:
    from agents.learning.train import validate_training

    config = load_config(CONFIG)
    validate_training(config, "native", 0)  # TimeLimit 300 and FailurePenalty: both honoured
    config.env_wrapper = [
        ("gymnasium.wrappers.TimeLimit", {"max_episode_steps": 300}),
        ("agents.learning.wrappers.FailurePenalty", {"max_episode_steps": 1000}),
    ]
    with pytest.raises(ValueError, match="differs from the training episode length 300"):
        validate_training(config, "native", 0)
    validate_training(config, "dummy", 0)  # Gymnasium's own wrappers apply them as given
    config.env_wrapper = [("gymnasium.wrappers.RecordEpisodeStatistics", {})]
    with pytest.raises(ValueError, match="cannot be applied to the native vector env"):
        validate_training(config, "native", 0)


@pytest.mark.slow
def test_train_with_sb3_make_vec_env_path(tmp_path: Path) -> None:
    from agents.learning.train import train

    config = load_config(CONFIG, scenario="smoke")
    result = train(
        config,
        tmp_path / "dummy",
        seed=1,
        timesteps=256,
        vec_env="dummy",
        progress_bar=False,
        eval_episodes=2,
        eval_freq=128,
        test_episodes=0,
    )
    assert (result.run_dir / "model.zip").exists()
    with pytest.raises(ValueError, match="vec_env must be"):
        train(config, tmp_path / "x", vec_env="ray", progress_bar=False)
