"""A privileged critic: the true state (and the drawn wing) for the critic in training, never for the actor.

An asymmetric actor-critic (Pinto et al. 2017) trains a critic that sees what the deployed
policy cannot (here the true structural state, the flow speed and, for drawn wings, the drawn
parameters), so that its value estimates, and with them the policy gradient's advantages, are
not those of a partially observed problem, while the actor keeps the observation it will have
when deployed. The config key ``privileged: true``:

- :class:`VecPrivileged` appends the privileged vector (:func:`privileged_vector`: ``info["state"]``,
  the flow speed, the drawn fields of ``uncertainty``) to every training observation, after
  any history input, so the observation is ``[actor part, privileged part]``;
- :class:`PrivilegedCriticPolicy` (PPO) computes its actions from the actor part alone: the
  privileged entries are replaced by zeros before the actor's first layer, so that its
  actions do not depend on them at all (and its weights on them get no gradient); the critic
  sees everything;
- :class:`PrivilegedSACPolicy` and :class:`PrivilegedTD3Policy` do the same for the off-policy
  algorithms: their actors (:class:`PrivilegedSACActor`, :class:`PrivilegedTD3Actor`, and so the
  target actor of TD3) zero the privileged entries before their first layer, their Q-networks
  (and target Q-networks) see the whole observation, the replay buffer stores it;
- the deployed :class:`~agents.learning.policy_io.LearnedPolicy` (and so every evaluation and
  the benchmark, which give it the env's observation only) fills the privileged part with
  zeros: it never has, and does not need, the true state. ``tests/test_privileged.py`` checks that
  the saved policy's actions are the same whatever the privileged entries hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn, VecEnvWrapper

from agents.learning.policies import (
    EquilibriumMlpPolicy,
    EquilibriumSACActor,
    EquilibriumSACPolicy,
    EquilibriumTD3Actor,
    EquilibriumTD3Policy,
)
from flutter_env.errors import InvalidParameterError
from flutter_env.plant.config import EnvConfig

__all__ = [
    "PrivilegedCriticPolicy",
    "PrivilegedSACActor",
    "PrivilegedSACPolicy",
    "PrivilegedTD3Actor",
    "PrivilegedTD3Policy",
    "VecPrivileged",
    "privileged_dim",
    "privileged_fields",
    "privileged_vector",
]


def privileged_fields(config: EnvConfig) -> list[str]:
    """The drawn wing fields of ``config`` (its ``uncertainty`` keys, in order)."""
    return [name for name, _ in (config.uncertainty or ())]


def privileged_dim(config: EnvConfig) -> int:
    """Length of the privileged vector: the wing's states (8, 12 with lag states), the flow speed, the drawn fields."""
    return config.n_x + 1 + len(privileged_fields(config))


def privileged_vector(info: dict[str, Any], fields: Sequence[str]) -> np.ndarray:
    """(N, 9 + len(fields)) from the native vector env's ``info``: the true state, the flow speed, the drawn fields."""
    state = np.asarray(info["state"], dtype=np.float32)
    parts = [state, np.asarray(info["flow_speed"], dtype=np.float32).reshape(-1, 1)]
    if fields:
        params = info["params"]
        parts.append(np.array([[float(getattr(p, f)) for f in fields] for p in params], dtype=np.float32))
    return np.concatenate(parts, axis=1)


class VecPrivileged(VecEnvWrapper):
    """Append the privileged vector to the observations of an SB3 ``VecEnv`` over the native env (which records its
    last ``info``: :class:`~agents.learning.vec_env.NativeVecEnv`'s ``last_info`` and ``terminal_infos``)."""

    def __init__(self, venv: VecEnv) -> None:
        from agents.learning.vec_env import NativeVecEnv

        native: Any = venv
        while not isinstance(native, NativeVecEnv):
            native = getattr(native, "venv", None)
            if native is None:
                raise InvalidParameterError("privileged: true needs the native vector env (vec_env='native')")
        self.native = native
        config = native.venv.config
        self.fields = privileged_fields(config)
        n = privileged_dim(config)
        space = venv.observation_space
        assert isinstance(space, spaces.Box)
        low = np.concatenate([space.low.ravel(), np.full(n, -np.inf)]).astype(np.float32)
        high = np.concatenate([space.high.ravel(), np.full(n, np.inf)]).astype(np.float32)
        super().__init__(venv, observation_space=spaces.Box(low, high, dtype=np.float32))

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        return np.concatenate(
            [np.asarray(obs, dtype=np.float32), privileged_vector(self.native.last_info, self.fields)], axis=1
        )

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        extra = privileged_vector(self.native.last_info, self.fields)
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                last = privileged_vector(self.native.terminal_info(i), self.fields)[0]
                infos[i]["terminal_observation"] = np.concatenate(
                    [np.asarray(infos[i]["terminal_observation"], dtype=np.float32), last]
                )
        return np.concatenate([np.asarray(obs, dtype=np.float32), extra], axis=1), rewards, dones, infos


def _check_dim(privileged_dim: Any, observation_space: spaces.Space) -> int:
    n = int(np.prod(observation_space.shape))  # type: ignore[arg-type]
    if isinstance(privileged_dim, bool) or not isinstance(privileged_dim, int) or not 0 < privileged_dim < n:
        raise InvalidParameterError(f"privileged_dim must be an integer in 1..{n - 1}, got {privileged_dim!r}")
    return privileged_dim


def _actor_mask(observation_space: spaces.Space, privileged_dim: int) -> th.Tensor:
    """Ones on the actor part of the observation, zeros on its last ``privileged_dim`` entries."""
    mask = np.ones(int(np.prod(observation_space.shape)), dtype=np.float32)  # type: ignore[arg-type]
    mask[mask.size - privileged_dim :] = 0.0
    return th.as_tensor(mask)


class PrivilegedCriticPolicy(EquilibriumMlpPolicy):
    """:class:`~agents.learning.policies.EquilibriumMlpPolicy` whose actor sees the observation without its last
    ``privileged_dim`` entries (zeros in their place) and whose critic sees all of it."""

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any,
        *args: Any,
        privileged_dim: int = 0,
        speed_indices: Sequence[int] | None = None,
        **kwargs: Any,
    ) -> None:
        self.privileged_dim = _check_dim(privileged_dim, observation_space)
        super().__init__(observation_space, action_space, lr_schedule, *args, speed_indices=speed_indices, **kwargs)
        self.register_buffer("actor_mask", _actor_mask(observation_space, privileged_dim))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["privileged_dim"] = self.privileged_dim
        return data

    def _mean_and_latent(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return super()._mean_and_latent(obs * self.actor_mask)


# --- the off-policy algorithms: the actor masks, the Q-networks see everything -----------------------
class PrivilegedSACActor(EquilibriumSACActor):
    """:class:`~agents.learning.policies.EquilibriumSACActor` of the observation without its last
    ``privileged_dim`` entries (zeros in their place)."""

    def __init__(self, *args: Any, privileged_dim: int = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.privileged_dim = _check_dim(privileged_dim, self.observation_space)
        self.register_buffer("actor_mask", _actor_mask(self.observation_space, self.privileged_dim))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["privileged_dim"] = self.privileged_dim
        return data

    def get_action_dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        return super().get_action_dist_params(obs * self.actor_mask)


class PrivilegedTD3Actor(EquilibriumTD3Actor):
    """:class:`~agents.learning.policies.EquilibriumTD3Actor` of the observation without its last
    ``privileged_dim`` entries (zeros in their place)."""

    def __init__(self, *args: Any, privileged_dim: int = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.privileged_dim = _check_dim(privileged_dim, self.observation_space)
        self.register_buffer("actor_mask", _actor_mask(self.observation_space, self.privileged_dim))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["privileged_dim"] = self.privileged_dim
        return data

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return super().forward(obs * self.actor_mask)


class _PrivilegedDim:
    """The ``privileged_dim`` keyword of the off-policy policies: checked, kept, and saved with the model."""

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any,
        *args: Any,
        privileged_dim: int = 0,
        **kwargs: Any,
    ) -> None:
        self.privileged_dim = _check_dim(privileged_dim, observation_space)
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["privileged_dim"] = self.privileged_dim
        return data


class PrivilegedSACPolicy(_PrivilegedDim, EquilibriumSACPolicy):
    """:class:`~agents.learning.policies.EquilibriumSACPolicy` whose actor is a :class:`PrivilegedSACActor` and whose
    Q-networks see the whole observation (``privileged_dim``: the length of the privileged part, set by training)."""

    def make_actor(self, features_extractor: Any = None) -> PrivilegedSACActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        actor = PrivilegedSACActor(
            **kwargs,
            speed_indices=self._rest_keep,
            output_init=self._extra["output_init"],
            privileged_dim=self.privileged_dim,
        )
        return actor.to(self.device)


class PrivilegedTD3Policy(_PrivilegedDim, EquilibriumTD3Policy):
    """:class:`~agents.learning.policies.EquilibriumTD3Policy` whose actor (and target actor) is a
    :class:`PrivilegedTD3Actor` and whose Q-networks see the whole observation."""

    def make_actor(self, features_extractor: Any = None) -> PrivilegedTD3Actor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        actor = PrivilegedTD3Actor(
            **kwargs,
            squash=self._extra["squash"],
            speed_indices=self._rest_keep,
            output_init=self._extra["output_init"],
            privileged_dim=self.privileged_dim,
        )
        return actor.to(self.device)
