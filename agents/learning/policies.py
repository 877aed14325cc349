"""Stable-Baselines3 policies for flutter suppression.

:class:`EquilibriumMlpPolicy` is SB3's ``MlpPolicy`` with two changes that
matter on this problem (measured: see README, "Learned control"):

- the observation is scaled by fixed factors before the networks (the angles
  are ~0.05 rad, so unscaled inputs leave tanh units nearly linear and the
  first layer's learning slow);
- the mean action is ``mu(obs) - mu(obs_eq)``, where ``obs_eq`` is the
  observation of the structure at rest (the flow speed, if observed, kept), so
  the policy applies exactly zero torque at the equilibrium. A learned offset
  of only 0.01 in the action would bend the wing statically by ~0.04 rad, as
  much as a typical initial disturbance.

The policy learns from rewards alone; nothing here knows the LQR gain.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from flutter_env.model import N_STATE

__all__ = ["EquilibriumMlpPolicy", "ScaledObservation"]


class ScaledObservation(BaseFeaturesExtractor):
    """Multiply the observation by fixed factors: the states by ``state_scale``, ``u`` by ``speed_scale``."""

    def __init__(self, observation_space: spaces.Box, state_scale: float = 20.0, speed_scale: float = 1.0) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        scale = np.full(observation_space.shape, float(state_scale), dtype=np.float32)
        scale[N_STATE:] = float(speed_scale)
        self.register_buffer("scale", th.as_tensor(scale))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return observations.float() * self.scale


class QuadraticFeatures(ScaledObservation):
    """The scaled observation followed by all its pairwise products ``z_i z_j`` (``i <= j``).

    The value of a linear-quadratic regulation problem is a quadratic form of the
    state; with these features a linear value head represents it exactly.
    """

    def __init__(self, observation_space: spaces.Box, state_scale: float = 20.0, speed_scale: float = 1.0) -> None:
        super().__init__(observation_space, state_scale, speed_scale)
        n = int(np.prod(observation_space.shape))
        i, j = np.triu_indices(n)
        self.register_buffer("_i", th.as_tensor(i))
        self.register_buffer("_j", th.as_tensor(j))
        self._features_dim = n + len(i)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        z = super().forward(observations)
        return th.cat([z, z[..., self._i] * z[..., self._j]], dim=-1)


class EquilibriumMlpPolicy(ActorCriticPolicy):
    """Actor-critic MLP whose mean action is exactly zero at the equilibrium.

    Extra keyword arguments (in ``policy_kwargs``): ``state_scale`` and
    ``speed_scale`` of :class:`ScaledObservation` (used unless another
    ``features_extractor_class`` is given), and ``quadratic_value``: give the
    critic :class:`QuadraticFeatures` (the actor keeps the scaled observation;
    this needs ``share_features_extractor=False``, which it sets).
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Any,
                 *args: Any, state_scale: float = 20.0, speed_scale: float = 1.0, quadratic_value: bool = False,
                 **kwargs: Any) -> None:  # fmt: skip
        self._quadratic_value = bool(quadratic_value)
        if self._quadratic_value:
            kwargs["share_features_extractor"] = False
        if "features_extractor_class" not in kwargs:
            kwargs["features_extractor_class"] = ScaledObservation
            extractor = dict(kwargs.get("features_extractor_kwargs") or {})
            extractor.setdefault("state_scale", state_scale)
            extractor.setdefault("speed_scale", speed_scale)
            kwargs["features_extractor_kwargs"] = extractor
        if kwargs.get("use_sde"):
            raise ValueError("EquilibriumMlpPolicy supports Gaussian actions only (use_sde=False)")
        self._state_scale = state_scale
        self._speed_scale = speed_scale
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(state_scale=self._state_scale, speed_scale=self._speed_scale,
                    quadratic_value=self._quadratic_value)  # fmt: skip
        return data

    def _build_mlp_extractor(self) -> None:
        super()._build_mlp_extractor()
        if not self._quadratic_value:
            return
        # the critic gets the quadratic features: rebuild its extractor and first layer's input size
        from stable_baselines3.common.torch_layers import MlpExtractor

        kw = dict(self.features_extractor_kwargs)
        self.vf_features_extractor = QuadraticFeatures(self.observation_space, **kw)
        actor = self.mlp_extractor
        critic = MlpExtractor(self.vf_features_extractor.features_dim, net_arch=self.net_arch,
                              activation_fn=self.activation_fn, device=self.device)  # fmt: skip
        actor.value_net = critic.value_net
        actor.latent_dim_vf = critic.latent_dim_vf

    @staticmethod
    def equilibrium(obs: th.Tensor) -> th.Tensor:
        """The observation at rest: states zero, anything after them (the flow speed) kept."""
        eq = obs.clone()
        eq[..., :N_STATE] = 0.0
        return eq

    def _mean(self, obs: th.Tensor) -> th.Tensor:
        both = th.cat([obs, self.equilibrium(obs)], dim=0)
        features = BasePolicy.extract_features(self, both, self.pi_features_extractor)
        latent_pi = self.mlp_extractor.forward_actor(features)
        mean = self.action_net(latent_pi)
        n = obs.shape[0]
        return mean[:n] - mean[n:]

    def _distribution(self, obs: th.Tensor) -> Any:
        return self.action_dist.proba_distribution(self._mean(obs), self.log_std)

    def _values(self, obs: th.Tensor) -> th.Tensor:
        features = BasePolicy.extract_features(self, obs, self.vf_features_extractor)
        return self.value_net(self.mlp_extractor.forward_critic(features))

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        values = self._values(obs)
        distribution = self._distribution(obs)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        actions = actions.reshape((-1, *self.action_space.shape))
        return actions, values, log_prob

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        values = self._values(obs)
        distribution = self._distribution(obs)
        return values, distribution.log_prob(actions), distribution.entropy()

    def get_distribution(self, obs: th.Tensor) -> Any:
        return self._distribution(obs)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._distribution(observation).get_actions(deterministic=deterministic)
