"""Training-time wrappers: a failure penalty that counts the remaining episode time.

A fixed penalty on termination, with a long horizon, teaches an agent to crash
early on purpose (the quadratic cost it saves outweighs the penalty). Charging
instead, on failure, ``per_step`` for every step the episode had left makes
failing always costlier than staying at the failure boundary until the end.
The benchmark scores controllers with the environment's own reward and
metrics, never with this shaping.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from flutter_env.errors import InvalidParameterError

__all__ = ["FailurePenalty", "default_penalty_per_step", "failure_penalty"]


def failure_penalty(remaining_steps: Any, per_step: float) -> Any:
    """Penalty for failing with ``remaining_steps`` left: ``per_step * remaining_steps``."""
    return per_step * np.maximum(remaining_steps, 0)


def default_penalty_per_step(env: Any) -> float:
    """``dt * angle_limit^2 * max eig(Q)``: the state cost per step of sitting at the failure angle."""
    from agents.controllers import env_config

    s = env_config(env)
    return float(s.dt * s.angle_limit**2 * np.linalg.eigvalsh(s.Q).max())


class FailurePenalty(gym.Wrapper):
    """Subtract ``per_step * (steps left)`` from the reward of a terminating step.

    Parameters
    ----------
    env:
        The environment; its ``TimeLimit`` (``env.spec.max_episode_steps``) gives the
        episode length unless ``max_episode_steps`` is given.
    per_step:
        Penalty per remaining step; default :func:`default_penalty_per_step`.
    """

    def __init__(self, env: gym.Env, per_step: float | None = None, max_episode_steps: int | None = None) -> None:
        super().__init__(env)
        steps = max_episode_steps if max_episode_steps is not None else getattr(env.spec, "max_episode_steps", None)
        if steps is None:
            raise InvalidParameterError("FailurePenalty needs max_episode_steps (no TimeLimit found)")
        self.max_episode_steps = int(steps)
        self.per_step = default_penalty_per_step(env) if per_step is None else float(per_step)
        if not (np.isfinite(self.per_step) and self.per_step >= 0):
            raise InvalidParameterError(f"per_step must be finite and >= 0, got {per_step}")
        self._elapsed = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._elapsed = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._elapsed += 1
        if terminated:
            penalty = float(failure_penalty(self.max_episode_steps - self._elapsed, self.per_step))
            reward = float(reward) - penalty
            info = {**info, "failure_penalty": penalty}
        return obs, reward, terminated, truncated, info
