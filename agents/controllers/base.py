"""What every controller shares: the env's configuration behind any wrapper, state feedback, zero torque."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agents.types import FloatArray
from flutter_env.errors import InvalidParameterError
from flutter_env.plant.config import EnvConfig

__all__ = ["OpenLoop", "StateFeedback", "env_config"]


def env_config(env: Any) -> EnvConfig:
    """The :class:`~flutter_env.plant.config.EnvConfig` behind a Gymnasium env, vector env or SB3 VecEnv
    (or the configuration itself)."""
    if isinstance(env, EnvConfig):
        return env
    for candidate in (env, getattr(env, "unwrapped", None)):
        config = getattr(candidate, "config", None)
        if isinstance(config, EnvConfig):
            return config
    if hasattr(env, "get_attr"):  # a Stable-Baselines3 VecEnv
        config = env.get_attr("config", indices=[0])[0]
        if isinstance(config, EnvConfig):
            return config
    raise InvalidParameterError(f"env must be a TwoPlateWing-v0 environment (or a wrapper of one), got {env!r}")


class StateFeedback:
    """``tau = -K(u) x`` from observations of the state, as normalized actions (the SB3 predictor protocol).

    Subclasses give :meth:`gain`; the torque is computed from the observation only, so
    measurement noise reaches it as it reaches a learned policy.
    """

    def __init__(self, config: EnvConfig) -> None:
        if config.observation != "state":
            raise InvalidParameterError(
                f"state feedback needs observation='state', the env observes {config.observation!r}: use "
                "LQGController (a Kalman filter) for other observations"
            )
        self.config = config
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        self.dt = config.dt
        self.actuated = config.actuated
        self._obs_dim = config.obs_dim

    def gain(self, u: float | None = None) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def gains(self, obs: FloatArray) -> FloatArray:
        """The gain for each observation (one gain for all unless scheduled)."""
        return self.gain()

    def states(self, observation: ArrayLike) -> FloatArray:
        obs = np.asarray(observation, dtype=float)
        if obs.shape[-1:] != (self._obs_dim,) or obs.ndim not in (1, 2):
            raise InvalidParameterError(
                f"observation must have shape ({self._obs_dim},) or (n_envs, {self._obs_dim}), got {obs.shape}"
            )
        return obs

    def torque(self, observation: ArrayLike) -> FloatArray:
        """Torques ``-K x`` (unsaturated) for one observation or a batch."""
        obs = self.states(observation)
        K = self.gains(obs)
        x = obs[..., : K.shape[-1]]
        if K.ndim == 3:  # one gain per observation (scheduled)
            return -np.einsum("nij,nj->ni", K, x)
        return -(x @ K.T)

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions ``clip(-K x / max_torque, -1, 1)`` (float32), and ``state`` unchanged."""
        action = np.clip(self.torque(observation) / self.max_torque, -1.0, 1.0).astype(np.float32)
        return action, state

    def reset(self) -> None:
        """No internal state (the predictor protocol's ``reset`` for stateful controllers)."""

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]


class OpenLoop:
    """Zero torque (the SB3 predictor protocol)."""

    def __init__(self, n_act: int) -> None:
        self.n_act = int(n_act)

    @classmethod
    def from_env(cls, env: Any) -> OpenLoop:
        return cls(env_config(env).n_act)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation)
        return np.zeros((*obs.shape[:-1], self.n_act), dtype=np.float32), state

    def reset(self) -> None:
        """Nothing to reset."""
