"""Train Stable-Baselines3 PPO flutter suppressors from a config (``flutter-env train``).

A run folder holds everything needed to use and reproduce the run::

    model.zip              final model            best_model.zip      best by evaluation
    vecnormalize.pkl       final normalization    best_vecnormalize.pkl  (if normalized)
    checkpoints/           periodic checkpoints   evaluations.npz     EvalCallback's log
    config.yml             resolved config        meta.json           seed, command, versions, times
    evaluation.json        matched-episode scores of the best model against LQR (the targets)

Training never sees the LQR gain: the controller learns from rewards only. The
LQR appears after training, as the yardstick of ``evaluation.json``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.evaluation import EVAL_SEED
from agents.learning.config import TrainConfig, resolve_class
from flutter_env.errors import InvalidParameterError, require

__all__ = ["TrainResult", "make_eval_env", "make_training_env", "package_versions", "train"]
_NATIVE_WRAPPERS = ("gymnasium.wrappers.TimeLimit", "gymnasium.wrappers.time_limit.TimeLimit",
                    "agents.learning.wrappers.FailurePenalty")  # fmt: skip


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages a run depends on."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("flutter-env", "numpy", "scipy", "gymnasium", "control", "stable-baselines3", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _native_options(config: TrainConfig) -> tuple[int | None, dict[str, Any] | None]:
    """(max_episode_steps, FailurePenalty arguments or None) from the wrappers, for the native vector env."""
    steps: int | None = None
    penalty: dict[str, Any] | None = None
    for name, kwargs in config.env_wrapper:
        if name not in _NATIVE_WRAPPERS:
            raise InvalidParameterError(
                f"env_wrapper {name!r} cannot be applied to the native vector env (it supports TimeLimit and "
                f"FailurePenalty); train with vec_env='dummy' or 'subproc'")
        allowed = {"max_episode_steps"} if name.endswith("TimeLimit") else {"per_step", "max_episode_steps"}
        unknown = set(kwargs) - allowed
        if unknown:
            raise InvalidParameterError(f"{name.rsplit('.', 1)[-1]}: unknown argument(s) {sorted(unknown)}")
        if name.endswith("TimeLimit"):
            steps = int(kwargs["max_episode_steps"])
        else:
            penalty = dict(kwargs)
    if penalty is not None and "max_episode_steps" in penalty and penalty["max_episode_steps"] != steps:
        raise InvalidParameterError(
            f"FailurePenalty max_episode_steps = {penalty['max_episode_steps']} differs from the training "
            f"episode length {steps}; the native vector env counts the remaining steps of its own episodes")
    return steps, penalty


def _apply_wrappers(wrappers: Sequence[tuple[str, dict[str, Any]]]) -> Any:
    def wrap(env: Any) -> Any:
        for name, kwargs in wrappers:
            env = resolve_class(name, "env_wrapper")(env, **kwargs)
        return env

    return wrap


def make_training_env(config: TrainConfig, seed: int, vec_env: str = "native") -> Any:
    """The (normalized) SB3 VecEnv of ``n_envs`` training environments, seeded ``seed + i``."""
    require("stable_baselines3", "train")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

    from agents.learning.vec_env import NativeVecEnv
    from agents.learning.wrappers import default_penalty_per_step
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    if vec_env == "native":
        steps, penalty = _native_options(config)
        venv = TwoPlateWingVectorEnv(config.n_envs, max_episode_steps=steps, **config.env_kwargs)
        per_step = None
        if penalty is not None:
            per_step = penalty.get("per_step")
            per_step = default_penalty_per_step(venv) if per_step is None else float(per_step)
        env: Any = VecMonitor(NativeVecEnv(venv, penalty_per_step=per_step))
    elif vec_env in ("dummy", "subproc"):
        import flutter_env  # noqa: F401  (registers the id in this process)

        cls = DummyVecEnv if vec_env == "dummy" else SubprocVecEnv
        env = make_vec_env(config.env_id, n_envs=config.n_envs, seed=seed, env_kwargs=config.env_kwargs,
                           wrapper_class=_apply_wrappers(config.env_wrapper), vec_env_cls=cls)  # fmt: skip
    else:
        raise InvalidParameterError(f"vec_env must be 'native', 'dummy' or 'subproc', got {vec_env!r}")
    env.seed(seed)
    if config.normalize is not None:
        env = VecNormalize(env, gamma=float(config.ppo.get("gamma", 0.99)), **config.normalize)
    return env


def make_eval_env(config: TrainConfig, episodes: int, normalize_like: Any = None) -> Any:
    """Full-length evaluation episodes with the env's own reward (no training wrappers)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.learning.vec_env import NativeVecEnv
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    # the same episodes at every evaluation: checkpoints are compared on matched initial states
    env: Any = VecMonitor(NativeVecEnv(TwoPlateWingVectorEnv(episodes, **config.env_kwargs), fixed_seed=EVAL_SEED))
    if config.normalize is not None:
        kwargs = {k: v for k, v in config.normalize.items() if k not in ("norm_reward", "training")}
        env = VecNormalize(env, training=False, norm_reward=False, **kwargs)
    return env


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` produced."""

    run_dir: Path
    wall_time: float
    timesteps: int
    evaluation: dict[str, Any] | None


def _write_yaml(path: Path, data: Any) -> None:
    import yaml

    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def train(
    config: TrainConfig,
    out: str | Path,
    *,
    seed: int = 0,
    timesteps: int | None = None,
    vec_env: str = "native",
    eval_episodes: int = 50,
    eval_freq: int = 50_000,
    checkpoint_freq: int = 250_000,
    progress_bar: bool = True,
    verbose: int = 0,
    test_episodes: int = 50,
    command: Sequence[str] | None = None,
) -> TrainResult:
    """Train PPO on ``config`` into the run folder ``out`` (created; must not hold a run already).

    Parameters
    ----------
    config:
        From :func:`agents.config.load_config`.
    out:
        Run folder.
    seed:
        Seeds PPO, torch and the training environments (``seed + i``).
    timesteps:
        Overrides ``n_timesteps``.
    vec_env:
        ``"native"`` (the batched numpy env; fastest), ``"dummy"`` or ``"subproc"``
        (SB3's ``make_vec_env`` with the config's ``env_wrapper``).
    eval_episodes, eval_freq:
        ``EvalCallback``: episodes on a separate env, every ``eval_freq`` steps; the same
        seeded episodes each time (seeds ``EVAL_SEED + i``), disjoint from the test episodes.
    checkpoint_freq:
        Steps between checkpoints.
    test_episodes:
        Matched episodes for ``evaluation.json`` (0 skips it).
    """
    require("stable_baselines3", "train")
    require("torch", "train")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)  # small MLPs: more threads only oversubscribe the cores
    run_dir = Path(out)
    if (run_dir / "model.zip").exists():
        raise InvalidParameterError(f"{run_dir} already holds a run (model.zip); choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    total = int(timesteps) if timesteps is not None else config.n_timesteps
    if total < 1:
        raise InvalidParameterError(f"timesteps must be >= 1, got {total}")
    set_random_seed(seed)
    env = make_training_env(config, seed, vec_env)
    eval_env = make_eval_env(config, eval_episodes)

    class SaveNormalization(BaseCallback):
        def _on_step(self) -> bool:
            vn = self.model.get_vec_normalize_env()
            if vn is not None:
                vn.save(str(run_dir / "best_vecnormalize.pkl"))
            return True

    tensorboard = None
    if os.environ.get("FLUTTER_ENV_NO_TENSORBOARD") is None:
        import importlib.util

        if importlib.util.find_spec("tensorboard") is not None:
            tensorboard = str(run_dir / "tensorboard")
    model = PPO(config.policy_class(), env, policy_kwargs=config.resolved_policy_kwargs(), seed=seed,
                verbose=verbose, device="cpu", tensorboard_log=tensorboard, **config.ppo_kwargs())  # fmt: skip
    per_call = max(config.n_envs, 1)
    callbacks = [
        EvalCallback(eval_env, n_eval_episodes=eval_episodes, eval_freq=max(eval_freq // per_call, 1),
                     best_model_save_path=str(run_dir), log_path=str(run_dir), deterministic=True,
                     callback_on_new_best=SaveNormalization(), verbose=0),
        CheckpointCallback(save_freq=max(checkpoint_freq // per_call, 1), save_path=str(run_dir / "checkpoints"),
                           name_prefix="model", save_vecnormalize=config.normalize is not None),
    ]
    start = time.perf_counter()
    model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=progress_bar)
    wall = time.perf_counter() - start
    model.save(str(run_dir / "model.zip"))
    if isinstance(env, VecNormalize):
        env.save(str(run_dir / "vecnormalize.pkl"))
    if not (run_dir / "best_model.zip").exists():  # no evaluation ran (very short training)
        model.save(str(run_dir / "best_model.zip"))
        if isinstance(env, VecNormalize):
            env.save(str(run_dir / "best_vecnormalize.pkl"))
    env.close()
    eval_env.close()
    _write_yaml(run_dir / "config.yml", config.to_dict())
    meta = {
        "seed": seed,
        "timesteps": total,
        "vec_env": vec_env,
        "train_seconds": wall,
        "command": list(command) if command is not None else list(sys.argv),
        "versions": package_versions(),
        "eval_seed": EVAL_SEED,
        "eval_episodes": eval_episodes,
    }
    (run_dir / "meta.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
    evaluation = None
    if test_episodes:
        from agents.learning.policy_io import evaluate_run

        evaluation = evaluate_run(run_dir, episodes=test_episodes)
        (run_dir / "evaluation.json").write_text(json.dumps(evaluation, indent=2), encoding="utf-8")
    return TrainResult(run_dir, wall, total, evaluation)
