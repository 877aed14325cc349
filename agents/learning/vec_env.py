"""Stable-Baselines3 ``VecEnv`` over the native batched ``TwoPlateWing-v0``.

SB3 expects same-step autoreset (a finished sub-environment returns its reset
observation at once, the final one in ``info["terminal_observation"]``);
the native env resets on the next step, as Gymnasium's own vector envs do.
:class:`NativeVecEnv` bridges the two by resetting the finished
sub-environments (``reset_mask``) right after the step, which draws exactly the
numbers the next-step autoreset would have drawn.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn, VecEnvWrapper

from agents.learning.wrappers import failure_penalty
from flutter_env.errors import InvalidParameterError
from flutter_env.vector_env import TwoPlateWingVectorEnv

__all__ = ["GymnasiumVecEnv", "NativeVecEnv", "VecHistory", "VecPreviousAction"]


class _VectorAdapter(VecEnv):
    """SB3's ``VecEnv`` plumbing over one batched Gymnasium vector env ``self.venv``.

    Attributes, methods and wrapper queries go to the one batched env and its answer stands
    for every index asked about.
    """

    venv: Any

    def __init__(self, venv: Any) -> None:
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def _reset_seed(self) -> list[int | None] | None:
        """The seeds ``seed()`` set for the next reset (``None`` if none), then forgotten with the options."""
        seeds = list(self._seeds)
        self._reset_seeds()
        self._reset_options()
        return None if all(s is None for s in seeds) else seeds

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]


class NativeVecEnv(_VectorAdapter):
    """SB3 ``VecEnv`` of :class:`~flutter_env.vector_env.TwoPlateWingVectorEnv`.

    Parameters
    ----------
    venv:
        The native vector env (its ``max_episode_steps`` is the time limit).
    penalty_per_step:
        If given, the :class:`~agents.learning.wrappers.FailurePenalty` shaping, applied here
        for all sub-environments at once.
    fixed_seed:
        If given, every ``reset()`` reseeds sub-environment ``i`` with ``fixed_seed + i``:
        an evaluation env then replays the same episodes at every evaluation, so that
        checkpoints are compared on matched initial states.
    """

    def __init__(
        self, venv: TwoPlateWingVectorEnv, penalty_per_step: float | None = None, fixed_seed: int | None = None
    ) -> None:
        self.penalty_per_step = penalty_per_step
        self.fixed_seed = fixed_seed
        self.render_mode = venv.render_mode
        super().__init__(venv)

    def reset(self) -> np.ndarray:
        seed = self._reset_seed()
        if self.fixed_seed is not None:
            seed = [self.fixed_seed + i for i in range(self.num_envs)]
        obs, info = self.venv.reset(seed=seed)
        self.last_info, self._terminal_info = info, None
        return obs

    def terminal_info(self, i: int) -> dict[str, Any]:
        """The native env's ``info`` of row ``i`` at the end of the episode it finished at the last step."""
        info = self._terminal_info if self._terminal_info is not None else self.last_info
        return {k: np.asarray(v)[i : i + 1] for k, v in info.items() if not k.startswith("_")}

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self.last_info, self._terminal_info = info, None
        steps = self.venv.steps  # steps taken in each episode, before any reset
        rewards = rewards.astype(np.float32)
        if self.penalty_per_step is not None and terminated.any():
            remaining = self.venv.max_episode_steps - steps[terminated]
            rewards[terminated] -= failure_penalty(remaining, self.penalty_per_step)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            reset_obs, reset_info = self.venv.reset(options={"reset_mask": done})
            obs = np.array(obs)
            obs[done] = reset_obs[done]
            self._terminal_info = info
            merged = {}
            for key, value in info.items():  # what the returned observations go with: the new episodes' start
                value = np.array(value)
                if not key.startswith("_") and key in reset_info and np.shape(reset_info[key])[:1] == (self.num_envs,):
                    value[done] = np.asarray(reset_info[key])[done]
                merged[key] = value
            self.last_info = merged
        return obs, rewards, done, infos

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def seed_all(self, seeds: Iterable[int | None]) -> None:  # pragma: no cover - convenience
        self._seeds = list(seeds)


class GymnasiumVecEnv(_VectorAdapter):
    """SB3 ``VecEnv`` over any Gymnasium vector env made with same-step autoreset.

    ``gymnasium.make_vec(id, n, vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})``:
    a finished sub-environment returns its reset observation at once, the final one in
    ``info["final_obs"]``, which is SB3's convention. ``scripts/bench_train.py`` trains the same
    PPO on ``Pendulum-v1`` through it, for a throughput yardstick.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode is not None and getattr(mode, "value", mode) != "SameStep":
            raise InvalidParameterError(f"GymnasiumVecEnv needs autoreset_mode SAME_STEP, the env has {mode}")
        self.render_mode = None
        super().__init__(venv)

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._reset_seed())
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), done, infos

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs


def with_previous_action(space: spaces.Box, action_space: spaces.Box) -> spaces.Box:
    """The observation space of :class:`VecPreviousAction`: ``space`` followed by the action box."""
    low = np.concatenate([space.low.ravel(), action_space.low.ravel()]).astype(space.dtype)
    high = np.concatenate([space.high.ravel(), action_space.high.ravel()]).astype(space.dtype)
    return spaces.Box(low, high, dtype=space.dtype)  # type: ignore[arg-type]


class VecPreviousAction(VecEnvWrapper):
    """Append each sub-environment's previous action (clipped to the action box; zeros at the start
    of an episode) to its observation: ``[obs_k, a_{k-1}]``.

    What a Kalman filter uses besides the measurements: its own last command. With accelerometers,
    whose readings carry the held torque's feedthrough, a policy of a few observations needs it
    (under frame stacking, the last few commands). The config's ``previous_action: true``;
    :class:`~agents.learning.policy_io.LearnedPolicy` appends the same when it acts.
    """

    def __init__(self, venv: VecEnv) -> None:
        if not isinstance(venv.observation_space, spaces.Box) or not isinstance(venv.action_space, spaces.Box):
            raise InvalidParameterError("VecPreviousAction needs Box observation and action spaces")
        super().__init__(venv, observation_space=with_previous_action(venv.observation_space, venv.action_space))
        self._previous = np.zeros((venv.num_envs, int(np.prod(venv.action_space.shape))), dtype=np.float32)

    def _join(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(obs, dtype=np.float32), self._previous], axis=1)

    def reset(self) -> np.ndarray:
        self._previous[...] = 0.0
        return self._join(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        space = self.venv.action_space
        assert isinstance(space, spaces.Box)
        self._previous = np.clip(
            np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1), space.low, space.high
        )
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                infos[i]["terminal_observation"] = np.concatenate(
                    [np.asarray(infos[i]["terminal_observation"], dtype=np.float32), self._previous[i]]
                )
        self._previous[dones] = 0.0  # the returned observation starts a new episode
        return self._join(obs), rewards, dones, infos


class VecHistory(VecEnvWrapper):
    """The history observation of :mod:`agents.learning.memory` (the last readings and own actions) over an SB3
    ``VecEnv`` (same-step autoreset: a finished row's ``terminal_observation`` becomes its last history, and the
    returned observation starts the next episode's). The config's ``history: {readings: k, actions: m}``."""

    def __init__(self, venv: VecEnv, spec: Any) -> None:
        from agents.learning.memory import History, HistorySpec, history_space

        parsed = HistorySpec.parse(spec)
        if parsed is None:
            raise InvalidParameterError("VecHistory needs a history {readings: k, actions: m}")
        super().__init__(venv, observation_space=history_space(parsed, venv.observation_space, venv.action_space))
        self.spec = parsed
        box = venv.action_space
        assert isinstance(box, spaces.Box)
        self.history = History(
            parsed,
            venv.num_envs,
            int(np.prod(venv.observation_space.shape)),  # type: ignore[arg-type]
            int(np.prod(box.shape)),
            box.low,
            box.high,
        )

    def reset(self) -> np.ndarray:
        obs = np.asarray(self.venv.reset(), dtype=np.float32).reshape(self.num_envs, -1)
        self.history.start(obs)
        return self.history.features.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self.history.act(np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1))
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        obs = np.asarray(obs, dtype=np.float32).reshape(self.num_envs, -1)
        done = np.asarray(dones, dtype=bool)
        last = obs.copy()
        ended = [i for i in np.flatnonzero(done) if "terminal_observation" in infos[i]]
        for i in ended:
            last[i] = np.asarray(infos[i]["terminal_observation"], dtype=np.float32).ravel()
        self.history.observe(last)
        for i in ended:
            infos[i]["terminal_observation"] = self.history.features[i].copy()
        if done.any():
            self.history.start(obs, done)
        return self.history.features.copy(), rewards, dones, infos
