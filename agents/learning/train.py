"""Train PPO, SAC, TD3 or RecurrentPPO flutter suppressors from a config into a run folder (``flutter-env train``).

A run folder holds everything needed to use and reproduce the run::

    run.json               what the run is (config, seed, timesteps, evaluation settings), written first
    model.zip              final model            best_model.zip          best by evaluation
    vecnormalize.npz/.pkl  final normalization    best_vecnormalize.*     (if normalized)
    config.yml             resolved config        meta.json               seed, command, versions, times
    evaluations.npz        the selection log      curve.json              cost ratio against wall time
    evaluation.json        held-out matched-episode scores of the best model against the LQR (the targets)
    COMPLETE.json          the completion marker, written last (agents.storage)
    checkpoints/           while training: the last checkpoints, from which ``--resume`` continues

A run folder is a transaction: every file is written to a temporary sibling and renamed
into place, and the marker comes last, so a folder without it is an interrupted (or
still running) run, and every command that meets one says so. ``run.json`` is written
only once the configuration is validated and the environments and the model are built,
so a configuration that cannot train leaves no folder behind. Training the same
configuration and seed into a complete folder reuses it (after checking that none of
its files is damaged); a different configuration is refused. An interrupted run (``KeyboardInterrupt``, SIGINT) raises
:class:`TrainingInterrupted` naming what was kept; ``train(..., resume=True)`` continues
it from its last checkpoint.

**Resume is exact**: checkpoints are taken between a learning update and the next data
collection, and hold the model with its optimizers, the training environments' full
state (the native vector env's generators and episodes, the normalization statistics,
the monitor), the replay buffer (SAC, TD3), the torch, numpy and Python generators and
the evaluation log; a resumed run ends with the same final model, bit for bit, as the
uninterrupted run of the same seed (``tests/test_learning.py``). The exceptions, where
Stable-Baselines3 redraws noise on restart: SAC with ``use_sde`` (its exploration
matrix is redrawn at the first resumed rollout) and Ornstein-Uhlenbeck action noise
(reset to zero); ``vec_env="subproc"`` cannot be checkpointed.

Training never sees the LQR gain: the controller learns from rewards only. The LQR
appears after training, as the yardstick of ``evaluation.json``, and in the logs, where
the cost of each evaluation is divided by the LQR's on the same episodes.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import pickle
import platform
import random
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation import EVAL_SEED, TEST_SEED
from agents.learning.config import TrainConfig, load_config
from agents.learning.names import resolve_name
from agents.storage import (
    IncompleteRunError,
    is_complete,
    mark_complete,
    replacing,
    write_bytes,
    write_json,
    write_text,
)
from flutter_env.errors import InvalidParameterError, require

__all__ = [
    "TrainResult",
    "TrainingInterrupted",
    "check_env_kwargs",
    "make_eval_env",
    "make_training_env",
    "package_versions",
    "previous_action_indices",
    "resume_conflicts",
    "run_spec",
    "speed_indices",
    "train",
    "train_run",
    "validate_training",
]
_NATIVE_WRAPPERS = (
    "gymnasium.wrappers.TimeLimit",
    "gymnasium.wrappers.time_limit.TimeLimit",
    "agents.learning.wrappers.FailurePenalty",
)
#: Checkpoint folders kept while training (the newest is the one ``--resume`` uses).
KEEP_CHECKPOINTS = 2
RESUME = "flutter-env train --resume --out {run}"


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages a run depends on."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("flutter-env", "numpy", "scipy", "gymnasium", "control", "stable-baselines3", "sb3-contrib", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out


# --- environments -----------------------------------------------------------------------------------
def check_env_kwargs(env_kwargs: Mapping[str, Any], where: str = "env_kwargs", *, keys_only: bool = False) -> Any:
    """The :class:`~flutter_env.plant.config.EnvConfig` of ``env_kwargs``; an unknown keyword is an
    ``InvalidParameterError`` naming ``where`` and the known ones (not ``EnvConfig``'s ``TypeError``).

    ``keys_only``: check the names alone (keywords that complete a config's, whose values are
    checked together with it); returns ``None``."""
    import inspect

    from flutter_env.plant.config import EnvConfig

    known = list(inspect.signature(EnvConfig).parameters)
    unknown = sorted(str(k) for k in env_kwargs if k not in known)
    if unknown:
        raise InvalidParameterError(f"{where}: unknown env keyword(s) {unknown}; known: {known}")
    if keys_only:
        return None
    try:
        return EnvConfig(**env_kwargs)
    except ValueError as exc:  # InvalidParameterError and ParameterTypeError, naming the keyword
        raise type(exc)(f"{where}: {exc}") from None


def validate_training(config: TrainConfig, vec_env: str, checkpoint_freq: int) -> None:
    """Every check that needs no environment built, before a run folder is written to.

    The env keywords; the wrappers the native vector env cannot apply (and their arguments); a
    subprocess vector env with checkpoints (its environments' state cannot be saved).
    """
    if vec_env not in ("native", "dummy", "subproc"):
        raise InvalidParameterError(f"vec_env must be 'native', 'dummy' or 'subproc', got {vec_env!r}")
    check_env_kwargs(config.env_kwargs)
    if vec_env == "native":
        _native_options(config)
    if vec_env == "subproc" and checkpoint_freq:
        raise InvalidParameterError(
            "vec_env='subproc' cannot be checkpointed (its environments' state stays in the "
            "worker processes): use 'native' or 'dummy', or checkpoint_freq=0 "
            "(--checkpoint-freq 0)"
        )


def _native_options(config: TrainConfig) -> tuple[int | None, dict[str, Any] | None]:
    """(max_episode_steps, FailurePenalty arguments or None) from the wrappers, for the native vector env."""
    steps: int | None = None
    penalty: dict[str, Any] | None = None
    for name, kwargs in config.env_wrapper:
        if name not in _NATIVE_WRAPPERS:
            raise InvalidParameterError(
                f"env_wrapper {name!r} cannot be applied to the native vector env (it supports TimeLimit and "
                f"FailurePenalty); train with vec_env='dummy' or 'subproc'"
            )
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
            f"episode length {steps}; the native vector env counts the remaining steps of its own episodes"
        )
    return steps, penalty


def _apply_wrappers(wrappers: Sequence[tuple[str, dict[str, Any]]], trust: bool = False) -> Any:
    def wrap(env: Any) -> Any:
        for name, kwargs in wrappers:
            cls = resolve_name(name, "env_wrapper", "env_wrapper", trust=trust)
            try:
                env = cls(env, **kwargs)
            except TypeError as exc:  # arguments it does not take
                raise InvalidParameterError(f"env_wrapper {name}: {exc}") from None
        return env

    return wrap


def make_training_env(config: TrainConfig, seed: int, vec_env: str = "native") -> Any:
    """The (frame-stacked, normalized) SB3 VecEnv of ``n_envs`` training environments, seeded ``seed + i``."""
    require("stable_baselines3", "train")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecMonitor, VecNormalize

    from agents.learning.vec_env import NativeVecEnv, VecPreviousAction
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
        wrap = _apply_wrappers(config.env_wrapper, config.trust_config)
        env = make_vec_env(
            config.env_id,
            n_envs=config.n_envs,
            seed=seed,
            env_kwargs=config.env_kwargs,
            wrapper_class=wrap,
            vec_env_cls=cls,
        )
    else:
        raise InvalidParameterError(f"vec_env must be 'native', 'dummy' or 'subproc', got {vec_env!r}")
    env.seed(seed)
    if config.history is not None:
        from agents.learning.vec_env import VecHistory

        env = VecHistory(env, config.history)
    if config.previous_action:
        env = VecPreviousAction(env)
    if config.frame_stack is not None and config.frame_stack > 1:
        # inside the normalization (rl-zoo3 stacks outside it): SAC and TD3 store VecNormalize's original
        # observations in their replay buffer, which must be the stacked ones
        env = VecFrameStack(env, config.frame_stack)
    if config.privileged:  # the true state for the critic, after the actor's input
        from agents.learning.privileged import VecPrivileged

        env = VecPrivileged(env)
    if config.normalize is not None:
        env = VecNormalize(env, gamma=float(config.hyperparams.get("gamma", 0.99)), **config.normalize)
    return env


def make_eval_env(config: TrainConfig, episodes: int, normalize_like: Any = None) -> Any:
    """Full-length evaluation episodes with the env's own reward (no training wrappers), as an SB3 VecEnv."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.learning.vec_env import NativeVecEnv
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    # the same episodes at every evaluation: checkpoints are compared on matched initial states
    env: Any = VecMonitor(NativeVecEnv(TwoPlateWingVectorEnv(episodes, **config.env_kwargs), fixed_seed=EVAL_SEED))
    if config.normalize is not None:
        kwargs = {k: v for k, v in config.normalize.items() if k not in ("norm_reward", "training")}
        env = VecNormalize(env, training=False, norm_reward=False, **kwargs)
    return env


def speed_indices(config: TrainConfig) -> list[int]:
    """The observation entries that are the flow speed, after frame stacking (the policies keep them at rest)."""
    from flutter_env.plant.config import EnvConfig

    env = EnvConfig(**config.env_kwargs)
    if not env.observe_flow_speed:
        return []
    if config.history is not None:
        from agents.learning.memory import HistorySpec

        return HistorySpec(**config.history).reading_indices(env.obs_dim, env.obs_dim - 1)
    k = config.frame_stack or 1
    frame = env.obs_dim + (env.n_act if config.previous_action else 0)  # (the previous action after u)
    return [i * frame + env.obs_dim - 1 for i in range(k)]


def previous_action_indices(config: TrainConfig) -> list[int]:
    """The observation entries that are the policy's own previous actions (``previous_action``), after
    frame stacking: the last ``n_act`` entries of every frame."""
    from flutter_env.plant.config import EnvConfig

    if config.history is not None:
        from agents.learning.memory import HistorySpec

        env = EnvConfig(**config.env_kwargs)
        return HistorySpec(**config.history).action_indices(env.obs_dim, env.n_act)
    if not config.previous_action:
        return []
    env = EnvConfig(**config.env_kwargs)
    frame = env.obs_dim + env.n_act
    return [i * frame + env.obs_dim + j for i in range(config.frame_stack or 1) for j in range(env.n_act)]


def _policy_kwargs(config: TrainConfig, policy_class: Any) -> dict[str, Any]:
    """The config's policy keywords, with ``speed_indices`` (and ``action_indices``) for the policies and
    extractors that take them."""
    import inspect

    from agents.learning.policies import ScaledObservation

    kwargs = config.resolved_policy_kwargs()
    parameters = inspect.signature(policy_class.__init__).parameters if isinstance(policy_class, type) else {}
    if config.privileged and "privileged_dim" not in parameters:  # its actor would see the true state
        raise InvalidParameterError(
            f"privileged: true needs a policy whose actor ignores the privileged part: "
            f"agents.learning.privileged.PrivilegedCriticPolicy (ppo), PrivilegedSACPolicy (sac) or "
            f"PrivilegedTD3Policy (td3); got {config.policy}"
        )
    if "privileged_dim" in parameters and config.privileged:
        from agents.learning.privileged import privileged_dim
        from flutter_env.plant.config import EnvConfig

        kwargs.setdefault("privileged_dim", privileged_dim(EnvConfig(**config.env_kwargs)))
    if "action_indices" in parameters:
        kwargs.setdefault("action_indices", previous_action_indices(config))
    if "speed_indices" in parameters:
        kwargs.setdefault("speed_indices", speed_indices(config))
    elif kwargs.get("features_extractor_class") is ScaledObservation:
        extractor = dict(kwargs.get("features_extractor_kwargs") or {})
        extractor.setdefault("speed_indices", speed_indices(config))
        kwargs["features_extractor_kwargs"] = extractor
    if config.schedule is not None:
        kwargs.update(_schedule_kwargs(config, parameters))
    return kwargs


def _schedule_kwargs(config: TrainConfig, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """The policy keywords of the config's ``schedule``: its basis over the training env's speed range and the
    observation entry of the newest observed speed (and, with time knots, of the history's clock)."""
    from agents.learning.memory import HistorySpec
    from agents.learning.schedule import Schedule
    from flutter_env.plant.config import EnvConfig

    if "schedule" not in parameters:
        raise InvalidParameterError("schedule needs agents.learning.ars.ScaledLinearPolicy as the policy")
    env = EnvConfig(**config.env_kwargs)
    spec = Schedule.parse(config.schedule)
    assert spec is not None
    out: dict[str, Any] = {}
    if spec.scheduled_on_speed:
        where = speed_indices(config)
        if not where:
            raise InvalidParameterError("schedule needs the flow speed in the observation (observe_flow_speed)")
        lo, hi = env.flow_speed
        spec = spec.with_range(lo, hi)
        out["schedule_index"] = where[0] if config.history is not None else where[-1]  # (history: newest first)
    if spec.time is not None:
        history = HistorySpec.parse(config.history)
        if history is None or not history.clock:
            raise InvalidParameterError(
                "schedule time needs the step count in the history: history: {readings, actions, clock: true}"
            )
        out["time_index"] = history.clock_index(env.obs_dim, env.n_act)
    return {"schedule": spec.to_dict(), **out}


def _privileged_dim(config: TrainConfig) -> int:
    """Entries of the training observation that only the critic sees (``privileged``; 0 without)."""
    if not config.privileged:
        return 0
    from agents.learning.privileged import privileged_dim
    from flutter_env.plant.config import EnvConfig

    return privileged_dim(EnvConfig(**config.env_kwargs))


def _action_noise(config: TrainConfig, n_actions: int) -> Any:
    if config.noise_type is None:
        return None
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    cls = NormalActionNoise if config.noise_type == "normal" else OrnsteinUhlenbeckActionNoise
    return cls(mean=np.zeros(n_actions), sigma=float(config.noise_std) * np.ones(n_actions))


# --- results -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` produced (or found: ``reused``)."""

    run_dir: Path
    wall_time: float
    timesteps: int
    evaluation: dict[str, Any] | None
    reused: bool = False
    resumed_from: int | None = None
    curve: list[dict[str, Any]] = field(default_factory=list, repr=False)
    requested_timesteps: int | None = None  # what was asked (``timesteps``: what was trained, whole rollouts)


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by ``KeyboardInterrupt`` (SIGINT); the message says what was kept and how to resume."""

    def __init__(self, run_dir: Path, timesteps: int, checkpoint: int | None) -> None:
        self.run_dir = Path(run_dir)
        self.timesteps = int(timesteps)
        self.checkpoint = checkpoint
        kept = (
            f"the checkpoint at {checkpoint} timesteps in {self.run_dir / 'checkpoints'}"
            if checkpoint
            else f"no checkpoint yet (the run restarts from the beginning) in {self.run_dir}"
        )
        super().__init__(
            f"training interrupted at {self.timesteps} timesteps; kept {kept}; resume with "
            f"`{RESUME.format(run=self.run_dir)}`"
        )


def run_spec(
    config: TrainConfig, seed: int, timesteps: int, vec_env: str, eval_episodes: int, eval_freq: int
) -> dict[str, Any]:
    """Everything that determines a run's models (as plain data): equal specs train equal models."""
    return json.loads(
        json.dumps(
            {
                "config": config.to_dict(),
                "seed": int(seed),
                "timesteps": int(timesteps),
                "vec_env": vec_env,
                "eval_episodes": int(eval_episodes),
                "eval_freq": int(eval_freq),
                "eval_seed": EVAL_SEED,
            }
        )
    )


def _differences(
    a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "", labels: tuple[str, str] = ("there", "now")
) -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += _differences(va, vb, f"{prefix}{key}.", labels)
        elif va != vb:
            out.append(f"{prefix}{key}: {va!r} {labels[0]}, {vb!r} {labels[1]}")
    return out


def _stored_spec(run_dir: Path) -> dict[str, Any] | None:
    from agents.learning.policy_io import read_json

    path = run_dir / "run.json"
    if not path.is_file():
        return None
    data = read_json(path, hint=f"remove {run_dir} and train again")
    if not isinstance(data, Mapping) or not isinstance(data.get("spec"), Mapping):
        raise InvalidParameterError(f"{path} holds no run spec; remove {run_dir} and train again")
    return dict(data["spec"])


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(value))


def resume_conflicts(spec: Mapping[str, Any], given: Mapping[str, Any], config: TrainConfig | None = None) -> list[str]:
    """The options given to resume a run that disagree with the run's :func:`run_spec`, one line each.

    ``given`` maps option names (``"--algo"``, ``"--seed"``, ``"--timesteps"``, ``"--vec-env"``,
    ``"--eval-episodes"``, ``"--eval-freq"``, ``"--env"``, ``"--scenario"``) to their values, ``None``
    for not given; ``"--env-kwargs"`` to a mapping (each keyword must equal the run's, or the default
    where the run has none). ``config`` is the configuration the given ``--config``/``--scenario``
    select: it must equal the run's but for env keywords the run got from the command line.
    Options equal to the run's are no conflict.
    """
    import inspect

    from flutter_env.plant.config import EnvConfig

    recorded = dict(spec.get("config") or {})
    run_values = {
        "--algo": recorded.get("algo", "ppo"),
        "--seed": spec.get("seed"),
        "--timesteps": spec.get("timesteps"),
        "--vec-env": spec.get("vec_env"),
        "--eval-episodes": spec.get("eval_episodes"),
        "--eval-freq": spec.get("eval_freq"),
        "--env": recorded.get("env_id"),
        "--scenario": recorded.get("scenario"),
    }
    out = [
        f"{option} {value} (the run's is {run_values[option]})"
        for option, value in given.items()
        if option in run_values and value is not None and _plain(value) != run_values[option]
    ]
    env = dict(recorded.get("env_kwargs") or {})
    defaults = {k: p.default for k, p in inspect.signature(EnvConfig).parameters.items()}
    for key, value in dict(given.get("--env-kwargs") or {}).items():
        theirs = env[key] if key in env else _plain(defaults.get(key))
        if _plain(value) != theirs:
            where = "" if key in env else ", the default"
            out.append(f"--env-kwargs {key}={json.dumps(_plain(value))} (the run's is {json.dumps(theirs)}{where})")
    if config is not None:
        mine = config.to_dict()
        mine["env_kwargs"] = {**env, **mine.get("env_kwargs", {})}  # keywords the run took from --env-kwargs
        diff = _differences(recorded, _plain(mine), labels=("in the run", "in the given config"))
        if diff:
            out.append(f"--config/--scenario select another configuration ({'; '.join(diff[:4])})")
    return out


# --- checkpoints ---------------------------------------------------------------------------------
def _layers(env: Any) -> list[Any]:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    out = [env]
    while isinstance(out[-1], VecEnvWrapper):
        out.append(out[-1].venv)
    return out


def _env_state(env: Any) -> list[dict[str, Any]]:
    """The state of every layer of a VecEnv stack (wrappers without their inner env; the base whole)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnvWrapper

    state = []
    for layer in _layers(env):
        if isinstance(layer, SubprocVecEnv):
            raise InvalidParameterError("vec_env='subproc' cannot be checkpointed; use 'native' or 'dummy'")
        skip = ("venv", "class_attributes") if isinstance(layer, VecEnvWrapper) else ()
        state.append({k: v for k, v in layer.__dict__.items() if k not in skip})
    return copy.deepcopy(state)


def _restore_env(env: Any, state: list[dict[str, Any]]) -> None:
    layers = _layers(env)
    if len(layers) != len(state):
        raise InvalidParameterError("the checkpoint's environment stack differs from this run's")
    for layer, saved in zip(layers, state, strict=True):
        layer.__dict__.update(saved)


def _rng_state() -> dict[str, Any]:
    import torch

    # SB3 draws minibatches, replay samples and action noise from numpy's legacy global generator
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "python": random.getstate(),
    }


def _restore_rng(state: Mapping[str, Any]) -> None:
    import torch

    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])


def _latest_checkpoint(run_dir: Path) -> Path | None:
    from agents.learning.policy_io import read_json

    pointer = run_dir / "checkpoints" / "latest.json"
    if not pointer.is_file():
        return None
    latest = read_json(pointer, hint=f"remove {run_dir / 'checkpoints'} to restart the run from the beginning")
    path = run_dir / "checkpoints" / str(latest.get("dir") if isinstance(latest, Mapping) else "")
    return path if (path / "state.pkl").is_file() else None


# --- the run ------------------------------------------------------------------------------------------
class _Run:
    """The evaluations, best model, learning curve and checkpoints of one training (a callback's state)."""

    def __init__(
        self,
        run_dir: Path,
        config: TrainConfig,
        eval_episodes: int,
        eval_freq: int,
        checkpoint_freq: int,
        curve_episodes: int,
        on_evaluation: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        from agents.evaluation import reference_controller, rollout

        self.run_dir = run_dir
        self.config = config
        self.eval_episodes = int(eval_episodes)
        self.eval_freq = int(eval_freq)
        self.checkpoint_freq = int(checkpoint_freq)
        self.curve_episodes = int(curve_episodes)
        self.on_evaluation = on_evaluation
        self.env_kwargs = dict(config.env_kwargs)
        # the yardstick's costs on the same episodes, for the logged ratios only (never seen by the learner)
        _, ref = reference_controller(self.env_kwargs)
        self.ref_eval = (
            rollout(
                ref, episodes=self.eval_episodes, seed=EVAL_SEED, env_kwargs=self.env_kwargs, check_free_motion=False
            ).cost
            if self.eval_episodes
            else None
        )
        self.ref_test = (
            rollout(
                ref, episodes=self.curve_episodes, seed=TEST_SEED, env_kwargs=self.env_kwargs, check_free_motion=False
            ).cost
            if self.curve_episodes
            else None
        )
        self.state: dict[str, Any] = {
            "next_eval": self.eval_freq,
            "next_checkpoint": self.checkpoint_freq,
            "best_cost": np.inf,
            "best_timesteps": None,
            "best_test_ratio": None,
            "evaluations": [],
            "clock": 0.0,
            "held_out_seconds": 0.0,
            "checkpoint": None,
        }
        self.segment_start = time.perf_counter()
        self.clock_base = 0.0
        self.held_out_segment = 0.0
        self.rollout_end_torch: Any = None

    def clock(self) -> float:
        """Training seconds so far (resumed segments added), without the held-out curve evaluations."""
        return self.clock_base + time.perf_counter() - self.segment_start - self.held_out_segment

    def policy(self, model: Any) -> Any:
        from agents.learning.memory import HistorySpec
        from agents.learning.policy_io import LearnedPolicy, ObsStats, is_recurrent
        from flutter_env.plant.config import EnvConfig

        vn = model.get_vec_normalize_env()
        stats = None
        if vn is not None and vn.norm_obs:
            stats = ObsStats(np.array(vn.obs_rms.mean), np.array(vn.obs_rms.var), float(vn.clip_obs), float(vn.epsilon))
        return LearnedPolicy(
            model,
            stats,
            stats.clip_obs if stats else 10.0,
            stats.epsilon if stats else 1e-8,
            EnvConfig(**self.env_kwargs),
            self.config.to_dict(),
            frame_stack=self.config.frame_stack or 1,
            recurrent=self.config.algorithm.recurrent or is_recurrent(model),
            previous_action=self.config.previous_action,
            history=HistorySpec.parse(self.config.history),
            privileged=_privileged_dim(self.config),
        )

    def evaluate(self, model: Any) -> None:
        from agents.evaluation import rollout

        policy = self.policy(model)
        J = rollout(
            policy, episodes=self.eval_episodes, seed=EVAL_SEED, env_kwargs=self.env_kwargs, check_free_motion=False
        ).cost
        cost = float(J.mean())
        s = self.state
        entry = {
            "timesteps": int(model.num_timesteps),
            "seconds": self.clock(),
            "eval_cost": cost,
            "eval_total_cost_ratio": float(J.sum() / self.ref_eval.sum()),
            "best": False,
        }
        if cost < s["best_cost"]:
            s["best_cost"], s["best_timesteps"], entry["best"] = cost, int(model.num_timesteps), True
            self.save_model(model, "best_")
            if self.curve_episodes:
                t0 = time.perf_counter()
                Jt = rollout(
                    policy,
                    episodes=self.curve_episodes,
                    seed=TEST_SEED,
                    env_kwargs=self.env_kwargs,
                    check_free_motion=False,
                ).cost
                s["best_test_ratio"] = float(Jt.sum() / self.ref_test.sum())
                spent = time.perf_counter() - t0
                self.held_out_segment += spent
                s["held_out_seconds"] += spent
        entry["best_test_total_cost_ratio"] = s["best_test_ratio"]
        s["evaluations"].append(entry)
        self.write_log()
        if self.on_evaluation is not None:
            self.on_evaluation(dict(entry))

    def save_model(self, model: Any, prefix: str = "") -> None:
        from agents.learning.policy_io import save_normalization

        with replacing(self.run_dir / f"{prefix}model.zip") as tmp:
            model.save(str(tmp))
        vn = model.get_vec_normalize_env()
        if vn is not None:
            with replacing(self.run_dir / f"{prefix}vecnormalize.pkl") as tmp:
                vn.save(str(tmp))
            save_normalization(self.run_dir / f"{prefix}vecnormalize.npz", vn)

    def write_log(self) -> None:
        import io

        ev = self.state["evaluations"]
        buf = io.BytesIO()
        np.savez(
            buf,
            timesteps=np.array([e["timesteps"] for e in ev], dtype=np.int64),
            results=np.array([[-e["eval_cost"]] for e in ev]),
            seconds=np.array([e["seconds"] for e in ev]),
            eval_total_cost_ratio=np.array([e["eval_total_cost_ratio"] for e in ev]),
        )
        write_bytes(self.run_dir / "evaluations.npz", buf.getvalue())

    def checkpoint(self, model: Any, torch_state: Any) -> None:
        folder = self.run_dir / "checkpoints"
        name = f"step-{int(model.num_timesteps)}"
        tmp = folder / f".{name}.partial"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        model.save(str(tmp / "model.zip"))
        if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
            model.save_replay_buffer(str(tmp / "replay_buffer.pkl"))
        rng = _rng_state()
        if torch_state is not None:
            rng["torch"] = torch_state
        self.state["clock"] = self.clock()
        self.state["checkpoint"] = int(model.num_timesteps)
        state = {
            "timesteps": int(model.num_timesteps),
            "env": _env_state(model.get_env()),
            "rng": rng,
            "run": copy.deepcopy(self.state),
            "action_space_rng": copy.deepcopy(model.action_space.np_random.bit_generator.state),
        }
        with (tmp / "state.pkl").open("wb") as fh:
            pickle.dump(state, fh)
        final = folder / name
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        write_json(folder / "latest.json", {"dir": name, "timesteps": int(model.num_timesteps)})
        kept = sorted(
            (p for p in folder.iterdir() if p.is_dir() and p.name.startswith("step-")), key=lambda p: int(p.name[5:])
        )
        for old in kept[:-KEEP_CHECKPOINTS]:
            shutil.rmtree(old, ignore_errors=True)

    def restore(self, state: Mapping[str, Any]) -> None:
        self.state = copy.deepcopy(dict(state))
        self.clock_base = float(self.state["clock"])
        self.segment_start = time.perf_counter()
        self.held_out_segment = 0.0


def _callback(run: _Run, off_policy: bool) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class RunCallback(BaseCallback):
        """Evaluations on matched episodes, the best model, the learning curve, and checkpoints between a
        learning update and the next collection (where a restart continues exactly)."""

        def _on_rollout_start(self) -> None:
            s = run.state
            if run.checkpoint_freq and self.model.num_timesteps >= s["next_checkpoint"] and self.model.num_timesteps:
                while s["next_checkpoint"] <= self.model.num_timesteps:
                    s["next_checkpoint"] += run.checkpoint_freq
                # on-policy: torch's generator as the update left it (the collection may have drawn gSDE noise)
                run.checkpoint(self.model, None if off_policy else run.rollout_end_torch)

        def _on_rollout_end(self) -> None:
            import torch

            run.rollout_end_torch = torch.get_rng_state()

        def _on_step(self) -> bool:
            s = run.state
            if run.eval_episodes and self.model.num_timesteps >= s["next_eval"]:
                while s["next_eval"] <= self.model.num_timesteps:
                    s["next_eval"] += run.eval_freq
                run.evaluate(self.model)
            return True

    return RunCallback()


def _write_yaml(path: Path, data: Any) -> None:
    import yaml

    write_text(path, yaml.safe_dump(data, sort_keys=False))


def _reuse(run_dir: Path, test_episodes: int) -> TrainResult:
    """The result of a complete run folder (re-evaluated only if a different number of test episodes is asked)."""
    from agents.learning.policy_io import read_json

    meta = read_json(run_dir / "meta.json")
    evaluation = None
    path = run_dir / "evaluation.json"
    if path.is_file():
        evaluation = read_json(path)
    if test_episodes and (evaluation is None or evaluation.get("episodes") != test_episodes):
        from agents.learning.policy_io import evaluate_run

        evaluation = evaluate_run(run_dir, episodes=test_episodes)
        write_json(path, evaluation)
    curve_path = run_dir / "curve.json"
    curve = read_json(curve_path) if curve_path.is_file() else []
    requested = meta.get("requested_timesteps")
    return TrainResult(
        run_dir,
        float(meta.get("train_seconds") or 0.0),
        int(meta.get("timesteps") or 0),
        evaluation if test_episodes else None,
        reused=True,
        curve=curve,
        requested_timesteps=None if requested is None else int(requested),
    )


def train(
    config: TrainConfig,
    out: str | Path,
    *,
    seed: int = 0,
    timesteps: int | None = None,
    vec_env: str = "native",
    eval_episodes: int = 50,
    eval_freq: int | None = None,
    checkpoint_freq: int | None = None,
    progress_bar: bool = True,
    verbose: int = 0,
    test_episodes: int = 200,
    curve_episodes: int = 0,
    command: Sequence[str] | None = None,
    resume: bool = False,
    replace: bool = False,
    callbacks: Sequence[Any] = (),
    on_evaluation: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train ``config.algo`` on ``config`` into the run folder ``out``.

    Everything that can be checked is checked before anything is written (:func:`validate_training`,
    then the environments and the model are built); ``run.json`` is written only then, so a bad
    configuration never leaves a folder behind that could be neither resumed nor reused.

    Parameters
    ----------
    config:
        From :func:`agents.learning.config.load_config`.
    out:
        Run folder. A complete one of the same run (:func:`run_spec`) is reused without training
        (if one of its files is damaged, it is refused, or retrained with ``replace``); a complete
        one of another run is refused; an incomplete one is continued with ``resume`` (refused
        otherwise).
    seed:
        Seeds the algorithm, torch and the training environments (``seed + i``).
    timesteps:
        Overrides ``n_timesteps``. The algorithms collect whole rollouts (PPO: ``n_steps * n_envs``
        steps), so the run may train more; :attr:`TrainResult.timesteps` and ``meta.json`` record
        the timesteps trained (``meta.json`` the request too, as ``requested_timesteps``).
    vec_env:
        ``"native"`` (the batched numpy env; fastest), ``"dummy"`` or ``"subproc"``
        (SB3's ``make_vec_env`` with the config's ``env_wrapper``).
    eval_episodes, eval_freq:
        Selection of the best model: ``eval_episodes`` matched episodes (seeds ``EVAL_SEED + i``, the
        same at every evaluation, disjoint from the test episodes), every ``eval_freq`` timesteps
        (default: the algorithm's, 50 000 but for ARS, whose iterations are ~300 000 timesteps).
    checkpoint_freq:
        Timesteps between checkpoints (0: none; an interrupted run then restarts from the beginning;
        default: the algorithm's, 100 000 but for ARS).
    test_episodes:
        Held-out matched episodes (seeds ``TEST_SEED + i``) for ``evaluation.json`` (0 skips it).
    curve_episodes:
        Held-out episodes on which each new best model is scored for the learning curve
        (``curve.json``: ``best_test_total_cost_ratio`` against ``seconds``); the time they take is
        left out of the training clock. 0: none.
    resume:
        Continue the interrupted run in ``out`` from its last checkpoint.
    replace:
        Remove an incomplete folder or one of another run and train afresh (what a benchmark wants).
    callbacks:
        Further SB3 callbacks (a test's interruption, say).
    on_evaluation:
        Called with each evaluation's log entry (``timesteps``, ``seconds``, ``eval_cost``,
        ``eval_total_cost_ratio``, ...); it may raise to stop the run (Optuna's pruning).

    Raises
    ------
    TrainingInterrupted
        On ``KeyboardInterrupt``: names the kept checkpoint and the resume command.
    """
    require("stable_baselines3", "train")
    require("torch", "train")
    import torch  # noqa: F401  (imported first, so that limit_threads caps its threads too)

    from agents.workers import limit_threads

    limit_threads(1)  # small MLPs and small matrices: more threads only oversubscribe the cores
    run_dir = Path(out)
    eval_freq = config.algorithm.eval_freq if eval_freq is None else eval_freq
    checkpoint_freq = config.algorithm.checkpoint_freq if checkpoint_freq is None else checkpoint_freq
    total = int(timesteps) if timesteps is not None else config.n_timesteps
    if total < 1:
        raise InvalidParameterError(f"timesteps must be >= 1, got {total}")
    for name, value in (
        ("eval_episodes", eval_episodes),
        ("test_episodes", test_episodes),
        ("curve_episodes", curve_episodes),
        ("checkpoint_freq", checkpoint_freq),
    ):
        if int(value) < 0:
            raise InvalidParameterError(f"{name} must be >= 0, got {value}")
    if eval_freq < 1:
        raise InvalidParameterError(f"eval_freq must be >= 1, got {eval_freq}")
    validate_training(config, vec_env, checkpoint_freq)
    spec = run_spec(config, seed, total, vec_env, eval_episodes, eval_freq)
    checkpoint_dir: Path | None = None
    if run_dir.exists() and not run_dir.is_dir():
        raise InvalidParameterError(f"{run_dir} is a file, not a run folder; choose another --out")
    if run_dir.exists() and any(run_dir.iterdir()):
        from agents.learning.policy_io import damaged_files

        try:
            stored = _stored_spec(run_dir)
        except InvalidParameterError:  # a damaged run.json: replaced with the folder, or named
            if not replace:
                raise
            stored = None
        same = stored is not None and stored == spec
        damaged = damaged_files(run_dir) if is_complete(run_dir) and same else []
        if is_complete(run_dir) and same and not damaged:
            return _reuse(run_dir, test_episodes)
        if damaged and not replace:
            raise InvalidParameterError(
                f"{run_dir} holds this run, but {'; '.join(damaged)}: it cannot be reused; "
                f"remove {run_dir} and train again"
            )
        if replace:
            shutil.rmtree(run_dir)
        elif is_complete(run_dir):
            diff = _differences(stored or {}, spec)
            raise InvalidParameterError(
                f"{run_dir} holds a complete run of another configuration ("
                f"{'; '.join(diff[:4]) or 'no run.json'}); choose another --out"
            )
        elif stored is None:
            raise InvalidParameterError(f"{run_dir} is not empty and holds no run (no run.json); choose another --out")
        elif not resume:
            raise IncompleteRunError(
                f"{run_dir} is an incomplete run folder (interrupted or still running); "
                f"continue it with `{RESUME.format(run=run_dir)}` or remove it"
            )
        elif not same:
            diff = _differences(stored, spec)
            raise InvalidParameterError(
                f"cannot resume {run_dir}: it is a run of another configuration ({'; '.join(diff[:4])})"
            )
        else:
            checkpoint_dir = _latest_checkpoint(run_dir)
    elif resume:
        raise InvalidParameterError(f"{run_dir} holds no interrupted run to resume")
    return _train(
        config,
        run_dir,
        spec,
        checkpoint_dir,
        seed=seed,
        total=total,
        vec_env=vec_env,
        eval_episodes=eval_episodes,
        eval_freq=eval_freq,
        checkpoint_freq=checkpoint_freq,
        progress_bar=progress_bar,
        verbose=verbose,
        test_episodes=test_episodes,
        curve_episodes=curve_episodes,
        command=command,
        callbacks=callbacks,
        on_evaluation=on_evaluation,
    )


def _train(
    config: TrainConfig,
    run_dir: Path,
    spec: dict[str, Any],
    checkpoint_dir: Path | None,
    *,
    seed: int,
    total: int,
    vec_env: str,
    eval_episodes: int,
    eval_freq: int,
    checkpoint_freq: int,
    progress_bar: bool,
    verbose: int,
    test_episodes: int,
    curve_episodes: int,
    command: Sequence[str] | None,
    callbacks: Sequence[Any],
    on_evaluation: Callable[[dict[str, Any]], None] | None,
) -> TrainResult:
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    algo = config.algorithm
    set_random_seed(seed)
    env = make_training_env(config, seed, vec_env)
    try:
        model, run, resumed_from = _build_model(
            config,
            run_dir,
            env,
            checkpoint_dir,
            seed=seed,
            verbose=verbose,
            eval_episodes=eval_episodes,
            eval_freq=eval_freq,
            checkpoint_freq=checkpoint_freq,
            curve_episodes=curve_episodes,
            on_evaluation=on_evaluation,
        )
    except BaseException:
        env.close()
        raise
    # everything is built: only now does the folder become a run (run.json first, the marker last)
    run_dir.mkdir(parents=True, exist_ok=True)
    if checkpoint_dir is None and not (run_dir / "run.json").is_file():
        write_json(
            run_dir / "run.json",
            {
                "spec": spec,
                "command": list(command) if command is not None else list(sys.argv),
                "versions": package_versions(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )
    callback = CallbackList([_callback(run, algo.off_policy), *callbacks])
    try:
        with _fast_distributions():
            model.learn(
                total_timesteps=total - int(model.num_timesteps),
                callback=callback,
                progress_bar=progress_bar,
                reset_num_timesteps=checkpoint_dir is None,
            )
    except KeyboardInterrupt:
        env.close()
        raise TrainingInterrupted(run_dir, int(model.num_timesteps), run.state["checkpoint"]) from None
    trained = int(model.num_timesteps)  # whole rollouts: may exceed the request
    wall = run.clock()
    # the final files, each atomic; the marker last
    run.save_model(model)
    if not (run_dir / "best_model.zip").exists():  # no evaluation ran (very short training)
        run.save_model(model, "best_")
    env.close()
    _write_yaml(run_dir / "config.yml", config.to_dict())
    meta = {
        "algo": config.algo,
        "seed": seed,
        "timesteps": trained,
        "requested_timesteps": total,
        "vec_env": vec_env,
        "train_seconds": wall,
        "held_out_curve_seconds": run.state["held_out_seconds"],
        "resumed_from": resumed_from,
        "command": list(command) if command is not None else list(sys.argv),
        "versions": package_versions(),
        "eval_seed": EVAL_SEED,
        "eval_episodes": eval_episodes,
        "best_timesteps": run.state["best_timesteps"],
        "distill": run.state.get("distill"),
        "normalized": isinstance(model.get_vec_normalize_env(), VecNormalize),
    }
    write_json(run_dir / "meta.json", meta)
    curve = run.state["evaluations"]
    write_json(run_dir / "curve.json", curve)
    evaluation = None
    if test_episodes:
        from agents.learning.policy_io import evaluate_run

        evaluation = evaluate_run(run_dir, episodes=test_episodes, allow_incomplete=True)
        write_json(run_dir / "evaluation.json", evaluation)
    mark_complete(run_dir, timesteps=trained, requested_timesteps=total, seed=seed, algo=config.algo)
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(run_dir / "checkpoints")
    return TrainResult(
        run_dir, wall, trained, evaluation, resumed_from=resumed_from, curve=curve, requested_timesteps=total
    )


def _build_model(
    config: TrainConfig,
    run_dir: Path,
    env: Any,
    checkpoint_dir: Path | None,
    *,
    seed: int,
    verbose: int,
    eval_episodes: int,
    eval_freq: int,
    checkpoint_freq: int,
    curve_episodes: int,
    on_evaluation: Callable[[dict[str, Any]], None] | None,
) -> tuple[Any, _Run, int | None]:
    """The model (new, or the checkpoint's with every generator restored), the run's state and where it resumed."""
    from agents.learning.policy_io import load_model

    algo = config.algorithm
    cls = algo.cls()
    run = _Run(run_dir, config, eval_episodes, eval_freq, checkpoint_freq, curve_episodes, on_evaluation)
    resumed_from = None
    if checkpoint_dir is not None:
        try:
            with (checkpoint_dir / "state.pkl").open("rb") as fh:
                state = pickle.load(fh)  # our own checkpoint (a run folder is trusted input)
        except (EOFError, pickle.UnpicklingError, ValueError) as exc:
            raise InvalidParameterError(
                f"{checkpoint_dir / 'state.pkl'} is damaged ({exc}); the run cannot be "
                f"resumed: remove {run_dir} and train again"
            ) from None
        model = load_model(
            cls,
            checkpoint_dir / "model.zip",
            hint=f"the run cannot be resumed: remove {run_dir} and train again",
            env=env,
            force_reset=False,
            tensorboard_log=_tensorboard(run_dir),
            verbose=verbose,
        )
        if (checkpoint_dir / "replay_buffer.pkl").is_file():
            model.load_replay_buffer(str(checkpoint_dir / "replay_buffer.pkl"))
        _restore_env(env, state["env"])
        model.action_space.np_random.bit_generator.state = state["action_space_rng"]
        _restore_rng(state["rng"])
        run.restore(state["run"])
        resumed_from = int(state["timesteps"])
    else:
        policy_class = config.policy_class()
        kwargs = config.model_kwargs()
        if algo.off_policy:
            noise = _action_noise(config, int(np.prod(env.action_space.shape)))
            if noise is not None:
                kwargs["action_noise"] = noise
        try:
            model = cls(
                policy_class,
                env,
                policy_kwargs=_policy_kwargs(config, policy_class),
                seed=seed,
                verbose=verbose,
                device="cpu",
                tensorboard_log=_tensorboard(run_dir),
                **kwargs,
            )
        except (TypeError, AssertionError) as exc:  # a keyword it does not take; SB3's checks of the spaces
            raise InvalidParameterError(
                f"{config.algo} with policy {config.policy} and policy_kwargs "
                f"{config.policy_kwargs} on these environments: {exc}"
            ) from None
        if config.distill is not None:  # an expert cloned into the policy first (inside the run's clock)
            from agents.learning.distill import initialize

            run.state["distill"] = initialize(model, config, seed)
            if eval_episodes:  # the distilled start is a candidate of the selection too
                run.evaluate(model)
    if model.tensorboard_log is None:  # SB3's own logger would make an empty SB3-<time> folder in /tmp per run
        from stable_baselines3.common.logger import HumanOutputFormat, Logger

        model.set_logger(Logger(None, [HumanOutputFormat(sys.stdout)] if verbose else []))
    return model, run, resumed_from


@contextlib.contextmanager
def _fast_distributions() -> Any:
    """No argument validation in ``torch.distributions`` while training.

    SB3 builds a new ``Normal`` for every forward pass; checking its arguments each time costs
    ~5 % of a PPO update here and finds nothing (the means and scales come from the networks).
    """
    import torch

    previous = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(previous)


def _tensorboard(run_dir: Path) -> str | None:
    if os.environ.get("FLUTTER_ENV_NO_TENSORBOARD") is not None:
        return None
    import importlib.util

    return str(run_dir / "tensorboard") if importlib.util.find_spec("tensorboard") is not None else None


def train_run(
    algo: str,
    run_dir: str | Path,
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    seed: int = 0,
    timesteps: int | None = None,
    config: str | Path | None = None,
    scenario: str | None = None,
    replace: bool = False,
    trust_config: bool = False,
    **kwargs: Any,
) -> dict[str, Any]:
    """Train (or reuse) one run of ``algo`` with ``env_kwargs`` on top of its config: a worker task's body.

    Returns plain data: ``run_dir``, ``reused``, ``train_seconds``, ``timesteps`` and ``evaluation``.
    ``trust_config`` as in :func:`~agents.learning.config.load_config`. Further keywords go to
    :func:`train` (``progress_bar`` defaults to off).
    """
    cfg = load_config(config, scenario=scenario, algo=algo, trust_config=trust_config)
    cfg.env_kwargs.update(dict(env_kwargs or {}))
    kwargs.setdefault("progress_bar", False)
    result = train(cfg, run_dir, seed=seed, timesteps=timesteps, replace=replace, **kwargs)
    return {
        "run_dir": str(result.run_dir),
        "reused": result.reused,
        "train_seconds": result.wall_time,
        "timesteps": result.timesteps,
        "evaluation": result.evaluation,
    }
