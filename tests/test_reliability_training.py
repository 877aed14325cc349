"""Issue 30, the training side: configs that run code, resume options, damaged run folders, late checks.

Each test reproduces one finding of a hostile new user and checks the fixed behaviour through the
public functions or the command line (in process where the handler is what matters, as a
subprocess for the signals).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from processes import default_sigint

from agents.learning import commands
from agents.learning.config import load_config
from agents.learning.names import UntrustedNameError, resolve_name
from agents.learning.policy_io import load_policy
from agents.learning.train import resume_conflicts, run_spec, train
from agents.learning.tune import apply_params, remove_stale_work_dirs
from agents.storage import is_complete

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "n_envs": 2,
    "n_timesteps": 128,
    "policy": "MlpPolicy",
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 1,
    "policy_kwargs": {"net_arch": [8]},
    "normalize": {"norm_obs": True, "norm_reward": False},
}
QUICK = {"eval_episodes": 2, "eval_freq": 64, "checkpoint_freq": 0, "test_episodes": 2, "progress_bar": False}


def _config_file(folder: Path, entry: dict[str, Any], name: str = "tiny.yml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump({"TwoPlateWing-v0": entry}), encoding="utf-8")
    return path


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run a learning command in process: (exit status, stdout, stderr)."""
    try:
        status = commands.main(argv)
    except SystemExit as exc:
        status = int(exc.code or 0)
    out = capsys.readouterr()
    return status, out.out, out.err


def _subprocess_env(tmp_path: Path) -> dict[str, str]:
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT),
        TMPDIR=str(tmp_path),
        FLUTTER_ENV_NO_TENSORBOARD="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
    )
    return env


@pytest.fixture(autouse=True)
def _no_tensorboard(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLUTTER_ENV_NO_TENSORBOARD", "1")


# --- 1. configuration files run code -------------------------------------------------------------------
def test_a_config_naming_a_shell_command_runs_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "PWNED"
    evil = _config_file(tmp_path, {**TINY, "env_wrapper": [{"pydoc.pipepager": {"cmd": f"touch {marker}"}}]})
    zen = _config_file(tmp_path, {**TINY, "env_wrapper": [{"this.s": {}}]}, "zen.yml")
    assert "this" not in sys.modules
    with pytest.raises(UntrustedNameError, match=r"env_wrapper 'pydoc.pipepager' is outside .* --trust-config"):
        load_config(evil)
    status, out, err = _cli(["train", "--config", str(zen), "--out", str(tmp_path / "ev"), "--no-progress"], capsys)
    assert status == 2 and out == ""
    assert "env_wrapper 'this.s' is outside the names a config may use without trust" in err
    assert "nothing was imported" in err and "--trust-config" in err and len(err.strip().splitlines()) == 1
    assert "this" not in sys.modules and "Beautiful is better than ugly" not in out + err  # the Zen never printed
    assert not marker.exists() and not (tmp_path / "ev").exists()


@pytest.mark.parametrize(
    ("key", "value", "pattern"),
    [
        ("policy", "subprocess.Popen", "policy 'subprocess.Popen' is outside"),
        ("policy", "agents.__main__.X", r"policy 'agents.__main__.X' is outside"),  # private: not imported
        ("env_wrapper", [{"agents.learning.train.Path": {}}], "is not a Gymnasium wrapper class"),  # re-export
        ("env_wrapper", [{"agents.learning.train.train": {}}], "is not a Gymnasium wrapper class .* a function"),
        (
            "policy_kwargs",
            {"activation_fn": "torch.nn.functional.relu"},
            "is not a torch.nn module class .* a function",
        ),
        ("policy_kwargs", {"activation_fn": "os.system"}, "policy_kwargs.activation_fn 'os.system' is outside"),
        (
            "policy_kwargs",
            {"features_extractor_kwargs": {"net_fn": "builtins.eval"}},
            "policy_kwargs.features_extractor_kwargs.net_fn 'builtins.eval' is outside",
        ),
        ("policy_kwargs", {"optimizer_class": "torch.nn.Tanh"}, "optimizer_class 'torch.nn.Tanh' is outside"),
    ],
)
def test_names_outside_the_allow_list_are_refused(tmp_path: Path, key: str, value: Any, pattern: str) -> None:
    with pytest.raises(UntrustedNameError, match=pattern):
        load_config(_config_file(tmp_path, {**TINY, key: value}))
    assert "agents.__main__" not in sys.modules  # a private module is refused before its import (it runs the CLI)


def test_nothing_is_imported_before_every_name_is_checked(tmp_path: Path) -> None:
    """A refused name is found before an allowed earlier one is imported (whose import would fail first)."""
    entry = {**TINY, "policy": "agents.learning.no_such_module.Policy", "env_wrapper": [{"this.s": {}}]}
    with pytest.raises(UntrustedNameError, match=r"'this\.s'"):
        load_config(_config_file(tmp_path, entry))
    assert "this" not in sys.modules
    with pytest.raises(ValueError, match=r"policy 'agents\.learning\.no_such_module\.Policy' cannot be imported"):
        load_config(_config_file(tmp_path, {**entry, "env_wrapper": []}))


def test_the_allow_list_admits_the_libraries_classes(tmp_path: Path) -> None:
    import gymnasium as gym
    import torch

    entry = {
        **TINY,
        "policy": "stable_baselines3.common.policies.ActorCriticPolicy",
        "policy_kwargs": {
            "net_arch": [8],
            "activation_fn": "torch.nn.Tanh",
            "optimizer_class": "torch.optim.AdamW",
            "features_extractor_class": "agents.learning.policies.ScaledObservation",
        },
        "env_wrapper": [
            {"gymnasium.wrappers.ClipAction": {}},
            "stable_baselines3.common.monitor.Monitor",
            {"agents.learning.wrappers.FailurePenalty": {"per_step": 0.1}},
        ],
    }
    config = load_config(_config_file(tmp_path, entry))
    kwargs = config.resolved_policy_kwargs()
    assert kwargs["activation_fn"] is torch.nn.Tanh and kwargs["optimizer_class"] is torch.optim.AdamW
    assert resolve_name("gymnasium.wrappers.ClipAction", "env_wrapper", "env_wrapper") is gym.wrappers.ClipAction
    for algo in ("ppo", "sac", "td3", "ppo_lstm", "ars"):  # the shipped configs need no trust
        assert load_config(None, algo=algo).trust_config is False


def test_trust_config_opts_in_and_is_kept_by_derived_configs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from agents.learning.train import make_training_env

    (tmp_path / "my_wrappers.py").write_text(
        "import gymnasium as gym\n"
        "class Tagged(gym.Wrapper):\n"
        "    def __init__(self, env, tag):\n"
        "        super().__init__(env)\n"
        "        self.tag = tag\n",
        encoding="utf-8",
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    path = _config_file(tmp_path, {**TINY, "env_wrapper": [{"my_wrappers.Tagged": {"tag": 7}}]})
    with pytest.raises(UntrustedNameError, match=r"my_wrappers\.Tagged"):
        load_config(path)
    assert "my_wrappers" not in sys.modules
    config = load_config(path, trust_config=True)
    assert config.trust_config and "trust_config" not in config.to_dict()  # not part of the run
    env = make_training_env(config, seed=0, vec_env="dummy")
    assert env.get_attr("tag") == [7, 7]
    env.close()
    assert apply_params(config, {"gamma": 0.98}).trust_config  # tune's trial configs keep the opt-in


def test_a_benchmark_learning_config_is_checked_too(tmp_path: Path) -> None:
    from agents.benchmark.config import load_benchmark

    evil = _config_file(tmp_path, {**TINY, "env_wrapper": [{"this.s": {}}]}, "ppo.yml")
    bench = tmp_path / "bench.yml"
    bench.write_text(
        yaml.safe_dump(
            {
                "tracks": {"ideal": {"env": {}}},
                "sets": {
                    "tiny": {
                        "tracks": ["ideal"],
                        "controllers": ["ppo"],
                        "learning": {"ppo": {"config": str(evil)}},
                        "grid": {"speed_factors": [1.0], "max_torques": [0.2], "init_scales": [0.05]},
                    }
                },
            }
        )
    )
    with pytest.raises(
        ValueError,
        match=r"sets\.tiny\.learning\.ppo: .* env_wrapper 'this\.s' is outside .* "
        r"--trust-config",
    ):
        load_benchmark(bench, "tiny")
    assert "this" not in sys.modules


# --- 2. resume ignored the options ---------------------------------------------------------------------
def _incomplete_run(folder: Path, config_file: Path, **overrides: Any) -> dict[str, Any]:
    """An interrupted run before its first checkpoint: its run.json as train writes it."""
    spec = run_spec(load_config(config_file), seed=0, timesteps=128, vec_env="native", eval_episodes=2, eval_freq=64)
    spec.update(overrides)
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"spec": spec}), encoding="utf-8")
    return spec


def test_resume_refuses_options_that_disagree_with_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config_file = _config_file(tmp_path, TINY)
    _incomplete_run(tmp_path / "Z", config_file)
    status, out, err = _cli(
        [
            "train",
            "--resume",
            "--out",
            str(tmp_path / "Z"),
            "--algo",
            "sac",
            "--timesteps",
            "999",
            "--seed",
            "3",
            "--env-kwargs",
            "flow_speed=0.5",
        ],
        capsys,
    )
    assert status == 2 and "resuming" not in out
    for part in (
        "--algo sac (the run's is ppo)",
        "--seed 3 (the run's is 0)",
        "--timesteps 999 (the run's is 128)",
        "--env-kwargs flow_speed=0.5 (the run's is 0.3, the default)",
    ):
        assert part in err
    other = _config_file(tmp_path, {**TINY, "n_steps": 32}, "other.yml")
    status, _, err = _cli(["train", "--resume", "--out", str(tmp_path / "Z"), "--config", str(other)], capsys)
    assert status == 2 and "n_steps: 64 in the run, 32 in the given config" in err


def test_resume_accepts_options_equal_to_the_run(tmp_path: Path) -> None:
    config_file = _config_file(tmp_path, TINY)
    spec = _incomplete_run(tmp_path / "Z", config_file)
    same = {
        "--algo": "ppo",
        "--seed": 0,
        "--timesteps": 128,
        "--vec-env": "native",
        "--eval-episodes": 2,
        "--env-kwargs": {"flow_speed": 0.3},
    }
    assert resume_conflicts(spec, same, load_config(config_file)) == []
    assert resume_conflicts(spec, {"--seed": None, "--algo": None}) == []  # not given: the run's own


# --- 3. damaged run folders, bad options: one line, never a traceback ---------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A complete run of 10 requested timesteps (PPO trains one rollout of 2 x 64), normalized observations."""
    folder = tmp_path_factory.mktemp("tiny")
    config_file = _config_file(folder, TINY)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLUTTER_ENV_NO_TENSORBOARD", "1")
        result = train(load_config(config_file), folder / "run", seed=0, timesteps=10, **QUICK)
    assert result.timesteps == 128 and result.requested_timesteps == 10
    return folder / "run", config_file


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


@pytest.mark.slow
def test_the_run_records_the_timesteps_it_trained(tiny_run: tuple[Path, Path]) -> None:
    run, _ = tiny_run
    meta = json.loads((run / "meta.json").read_text())
    assert (meta["timesteps"], meta["requested_timesteps"]) == (128, 10)
    assert json.loads((run / "COMPLETE.json").read_text())["timesteps"] == 128


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "damage", "pattern"),
    [
        ("best_model.zip", _truncate, r"best_model.zip is damaged \(not a readable zip file"),
        ("best_vecnormalize.npz", _truncate, r"best_vecnormalize.npz is damaged"),
        ("config.yml", lambda p: p.write_text("{bad: [", encoding="utf-8"), r"config.yml is damaged \(not valid YAML"),
    ],
)
def test_inspect_names_a_damaged_file(
    tiny_run: tuple[Path, Path],
    tmp_path: Path,
    name: str,
    damage: Any,
    pattern: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    run = _copy(tiny_run[0], tmp_path)
    damage(run / name)
    status, _, err = _cli(["inspect", str(run)], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert f"flutter-env inspect: error: {run / name}" in err and "remove" in err and "train again" in err
    with pytest.raises(ValueError, match=pattern):
        load_policy(run)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "pattern"),
    [
        ("model.zip", r"model.zip is damaged \(not a readable zip file"),
        ("best_model.zip", r"best_model.zip is damaged"),
        ("meta.json", r"meta.json is damaged \(not valid JSON"),
        ("evaluation.json", r"evaluation.json is damaged"),
        ("run.json", r"run.json is damaged \(not valid JSON"),
    ],
)
def test_a_damaged_complete_run_is_not_reused(
    tiny_run: tuple[Path, Path], tmp_path: Path, name: str, pattern: str
) -> None:
    run = _copy(tiny_run[0], tmp_path)
    config = load_config(tiny_run[1])
    assert train(config, run, seed=0, timesteps=10, **QUICK).reused  # intact: reused
    if name.endswith(".zip"):
        _truncate(run / name)
    else:
        (run / name).write_text("{bad", encoding="utf-8")
    with pytest.raises(ValueError, match=pattern):
        train(config, run, seed=0, timesteps=10, **QUICK)


@pytest.mark.slow
def test_replace_retrains_a_damaged_run(
    tiny_run: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import tempfile

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    run = _copy(tiny_run[0], tmp_path)
    _truncate(run / "model.zip")
    result = train(load_config(tiny_run[1]), run, seed=0, timesteps=10, replace=True, **QUICK)
    assert not result.reused and is_complete(run) and load_policy(run, "final") is not None
    assert not list(scratch.glob("SB3-*"))  # SB3's default logger left an empty folder in /tmp per training


@pytest.mark.parametrize("command", ["train", "tune"])
def test_unknown_env_kwargs_are_one_line(tmp_path: Path, command: str, capsys: pytest.CaptureFixture[str]) -> None:
    extra = ["--trials", "1"] if command == "tune" else ["--out", str(tmp_path / "r")]
    status, _, err = _cli(
        [command, "--config", str(_config_file(tmp_path, TINY)), "--env-kwargs", "bogus=1", *extra], capsys
    )
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert f"flutter-env {command}: error: --env-kwargs: unknown env keyword(s) ['bogus']; known: [" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("storage", "pattern"),
    [
        ("notaurl", "--storage 'notaurl' is not a usable Optuna storage (Could not parse SQLAlchemy URL"),
        (
            "sqlite:///{tmp}/missing/tune.db",
            "--storage 'sqlite:///{tmp}/missing/tune.db': the folder {tmp}/missing does "
            "not exist; create it or give another path",
        ),
    ],
)
def test_tune_storage_errors_are_one_line(
    tmp_path: Path, storage: str, pattern: str, capsys: pytest.CaptureFixture[str]
) -> None:
    storage, pattern = storage.format(tmp=tmp_path), pattern.format(tmp=tmp_path)
    status, _, err = _cli(
        ["tune", "--config", str(_config_file(tmp_path, TINY)), "--trials", "1", "--storage", storage], capsys
    )
    assert status == 2 and len(err.strip().splitlines()) == 1 and pattern in err


@pytest.mark.slow
def test_sigint_during_tune_is_one_true_line(tmp_path: Path) -> None:
    config = _config_file(tmp_path, {**TINY, "n_timesteps": 10_000_000})
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agents",
            "tune",
            "--config",
            str(config),
            "--trials",
            "3",
            "--storage",
            storage,
            "--eval-episodes",
            "1",
            "--out",
            str(tmp_path / "best.yml"),
        ],
        env=_subprocess_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,  # (the tuning must see the SIGINT below)
    )
    try:
        deadline = time.monotonic() + 120
        while not any(tmp_path.glob("flutter-tune-*/trial-0/run.json")) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)  # (a cold numba cache under load: its compile delays the interrupt)
    finally:  # (a tuning of 10M steps a trial left running would hold a core after a failure)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" not in err
    assert (
        f"tuning interrupted: the study 'ppo-TwoPlateWing-v0' keeps its 0 finished trial(s) in {storage} "
        "(the interrupted one is recorded as failed)"
    ) in err
    assert not list(tmp_path.glob("flutter-tune-*"))  # its trial folder removed


# --- 4. a late check left a folder that could be neither resumed nor reused --------------------------------------
@pytest.mark.slow
def test_a_wrapper_the_native_env_cannot_apply_fails_before_anything_is_written(tmp_path: Path) -> None:
    clip = load_config(_config_file(tmp_path, {**TINY, "env_wrapper": [{"gymnasium.wrappers.ClipAction": {}}]}))
    with pytest.raises(
        ValueError,
        match=r"env_wrapper 'gymnasium.wrappers.ClipAction' cannot be applied to the "
        r"native vector env",
    ):
        train(clip, tmp_path / "run", seed=0, timesteps=10, **QUICK)
    assert not (tmp_path / "run").exists()
    # SB3's own check (ClipAction unbounds the action space) is one line too, and leaves nothing behind
    with pytest.raises(ValueError, match="Continuous action space must have a finite lower and upper bound"):
        train(clip, tmp_path / "run", seed=0, timesteps=10, vec_env="dummy", **QUICK)
    assert not (tmp_path / "run").exists()
    stats = load_config(
        _config_file(tmp_path, {**TINY, "env_wrapper": ["gymnasium.wrappers.RecordEpisodeStatistics"]}, "stats.yml")
    )
    with pytest.raises(ValueError, match="cannot be applied to the native vector env"):
        train(stats, tmp_path / "run", seed=0, timesteps=10, **QUICK)
    result = train(stats, tmp_path / "run", seed=0, timesteps=10, vec_env="dummy", **{**QUICK, "test_episodes": 0})
    assert is_complete(result.run_dir) and not result.reused


def test_subproc_with_checkpoints_is_refused_before_training(tmp_path: Path) -> None:
    config = load_config(_config_file(tmp_path, TINY))
    with pytest.raises(ValueError, match="vec_env='subproc' cannot be checkpointed"):
        train(config, tmp_path / "run", timesteps=10, vec_env="subproc", checkpoint_freq=64, progress_bar=False)
    assert not (tmp_path / "run").exists()


# --- 5. smaller ---------------------------------------------------------------------------------------------
def test_stale_tune_folders_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"flutter-tune-{dead.pid}-abcd1234"
    alive = tmp_path / f"flutter-tune-{os.getppid()}-abcd1234"
    mine = tmp_path / f"flutter-tune-{os.getpid()}-abcd1234"
    other = tmp_path / "flutter-tune-notapid"
    for folder in (stale, alive, mine, other):
        (folder / "trial-0").mkdir(parents=True)
    assert remove_stale_work_dirs(tmp_path) == [stale]
    assert not stale.exists() and alive.exists() and mine.exists() and other.exists()


def test_inspect_of_a_folder_that_is_not_a_run_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notes.txt").write_text("x", encoding="utf-8")
    status, _, err = _cli(["inspect", str(tmp_path)], capsys)
    assert status == 2 and f"{tmp_path} is not a run folder of flutter-env train" in err
    assert "--resume" not in err


def test_env_kwargs_read_exponent_floats_as_numbers() -> None:
    """``--env-kwargs obs_noise=1e-3``: PyYAML (YAML 1.1) reads ``1e-3`` as a string, which EnvConfig
    then refuses; the command line reads YAML 1.2's floats."""
    from agents.learning.commands import parse_env_kwargs
    from flutter_env.plant.config import EnvConfig

    kw = parse_env_kwargs(["obs_noise=1e-3", "max_torque=2E-1", "flow_speed=[0.2, 9e-1]", "params=fig3", "dt=0.1"])
    assert kw == {"obs_noise": 1e-3, "max_torque": 0.2, "flow_speed": [0.2, 0.9], "params": "fig3", "dt": 0.1}
    assert parse_env_kwargs(["aero=1e"]) == {"aero": "1e"}  # not a number: stays a string
    assert EnvConfig(**{k: v for k, v in kw.items() if k != "params"}).obs_noise is not None


def test_wrapper_arguments_that_are_strings_need_trust(tmp_path: Path) -> None:
    """An allowed wrapper still acts on its arguments: SB3's Monitor(filename=...) wrote a file anywhere
    the config said. Strings among a wrapper's arguments need --trust-config; numbers do not."""
    from agents.learning.config import load_config
    from agents.learning.names import UntrustedNameError

    target = tmp_path / "elsewhere" / "evil"
    head = "TwoPlateWing-v0:\n  n_envs: 2\n  n_timesteps: 64\n  policy: MlpPolicy\n  env_wrapper:\n"
    cfg = tmp_path / "mon.yml"
    cfg.write_text(
        head + f"    - stable_baselines3.common.monitor.Monitor: {{filename: {target}}}\n"
        "    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 10}\n"
    )
    with pytest.raises(UntrustedNameError, match=r"env_wrapper stable_baselines3.common.monitor.Monitor: the argu"):
        load_config(cfg, algo="ppo")
    assert not target.parent.exists()
    assert load_config(cfg, algo="ppo", trust_config=True).env_wrapper[0][1] == {"filename": str(target)}
    numbers = tmp_path / "ok.yml"
    numbers.write_text(head + "    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 10}\n")
    wrappers = load_config(numbers, algo="ppo").env_wrapper
    assert wrappers == [("gymnasium.wrappers.TimeLimit", {"max_episode_steps": 10})]


def test_config_files_read_exponent_floats_as_numbers(tmp_path: Path) -> None:
    """``learning_rate: 1e-3`` in a config file (as rl-zoo's files write it) was a string, refused."""
    from agents.learning.config import load_config

    cfg = tmp_path / "lr.yml"
    cfg.write_text(
        "TwoPlateWing-v0:\n  n_envs: 2\n  n_timesteps: 64\n  policy: MlpPolicy\n  learning_rate: 3e-4\n"
        "TwoPlateWing-v0/noisy:\n  env_kwargs: {obs_noise: 1e-3}\n"
    )
    config = load_config(cfg, scenario="noisy", algo="ppo")
    assert config.hyperparams["learning_rate"] == 3e-4 and config.env_kwargs == {"obs_noise": 1e-3}


@pytest.mark.parametrize("key", ["a.b_kwargs", "1"])
def test_policy_kwargs_keys_must_be_keyword_names(tmp_path: Path, key: str) -> None:
    """A dotted or numeric policy_kwargs key gave a bare KeyError or AttributeError later."""
    from agents.learning.config import load_config
    from flutter_env.errors import InvalidParameterError

    cfg = tmp_path / "k.yml"
    body = "{c_class: torch.nn.ReLU}" if key.endswith("_kwargs") else "torch.nn.ReLU"
    cfg.write_text(
        f"TwoPlateWing-v0:\n  n_envs: 2\n  n_timesteps: 64\n  policy: MlpPolicy\n  policy_kwargs: {{{key}: {body}}}\n"
    )
    with pytest.raises(InvalidParameterError, match=r"policy_kwargs keys must be keyword names"):
        load_config(cfg, algo="ppo")
