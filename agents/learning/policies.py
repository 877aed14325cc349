"""Stable-Baselines3 policies for flutter suppression: PPO, SAC and TD3 variants with the same two ideas.

The ``Equilibrium*`` policies are SB3's MLP policies with two changes that matter
on this problem (measured: see README, "Learned control", and ``docs/learning``):

- the observation is scaled by fixed factors before the networks
  (:class:`ScaledObservation`; the angles are ~0.05 rad, so unscaled inputs leave
  tanh units nearly linear and the first layer's learning slow);
- the mean action is ``mu(obs) - mu(obs_rest)``, where ``obs_rest`` is the
  observation of the structure at rest (every channel zero, the observed flow
  speed kept), so that the policy applies exactly zero torque at the equilibrium.
  A learned offset of only 0.01 in the action would bend the wing statically by
  ~0.04 rad, as much as a typical initial disturbance. For the squashed actors of
  SAC and TD3 the difference is taken before the squashing, so the action stays in
  ``[-1, 1]`` and is still exactly zero at rest.

Which observation entries are the flow speed is given by ``speed_indices``
(the trainer derives it from the env's configuration and frame stacking); by
default every entry after the 8 states is taken for it (the state observation).

:class:`EquilibriumTD3Policy` can also use a *clipped linear* output
(``squash="clip"``): ``clip(mu, -1, 1)`` instead of ``tanh(mu)``, the shape of a
saturated linear state feedback, and critics on quadratic features
(``quadratic_critic``: ``Q`` of a linear-quadratic problem is a quadratic form of
``(obs, action)``); the critics of both scale the action (``action_scale``) to the
size of the scaled observation. The policies learn from rewards alone; nothing here knows
the LQR gain.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy, ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, SACPolicy
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.td3.policies import Actor as TD3Actor
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from flutter_env.errors import InvalidParameterError
from flutter_env.model import N_STATE

__all__ = [
    "EquilibriumMlpPolicy",
    "EquilibriumSACPolicy",
    "EquilibriumTD3Policy",
    "QuadraticFeatures",
    "ScaledCritic",
    "ScaledObservation",
    "rest_observation",
]


def _speed_indices(observation_space: spaces.Space, speed_indices: Sequence[int] | None) -> list[int]:
    n = int(np.prod(observation_space.shape))
    if speed_indices is None:
        return list(range(N_STATE, n))
    out = [int(i) for i in speed_indices]
    bad = [i for i in out if not 0 <= i < n]
    if bad:
        raise InvalidParameterError(f"speed_indices must lie in 0..{n - 1} (the observation), got {bad}")
    return out


def rest_observation(obs: th.Tensor, speed_indices: Sequence[int]) -> th.Tensor:
    """The observation at rest: every channel zero, the flow-speed entries kept.

    Without flow-speed entries this is one row of zeros (broadcast against the batch).
    """
    if not speed_indices:
        return th.zeros((1, obs.shape[-1]), dtype=obs.dtype, device=obs.device)
    rest = th.zeros_like(obs)
    idx = list(speed_indices)
    rest[..., idx] = obs[..., idx]
    return rest


class ScaledObservation(BaseFeaturesExtractor):
    """Multiply the observation by fixed factors: the channels by ``state_scale``, ``u`` by ``speed_scale``.

    ``speed_indices``: the observation entries that are the flow speed (default: all after the 8 states).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        state_scale: float = 20.0,
        speed_scale: float = 1.0,
        speed_indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        scale = np.full(observation_space.shape, float(state_scale), dtype=np.float32)
        idx = _speed_indices(observation_space, speed_indices)
        scale[idx] = float(speed_scale)
        self.register_buffer("scale", th.as_tensor(scale))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return observations.float() * self.scale


class QuadraticFeatures(ScaledObservation):
    """The scaled observation followed by all its pairwise products ``z_i z_j`` (``i <= j``).

    The value of a linear-quadratic regulation problem is a quadratic form of the
    state; with these features a linear value head represents it exactly.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        state_scale: float = 20.0,
        speed_scale: float = 1.0,
        speed_indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_space, state_scale, speed_scale, speed_indices)
        n = int(np.prod(observation_space.shape))
        self.expand = _Quadratic(n)
        self._features_dim = self.expand.out_dim

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.expand(super().forward(observations))


class _Quadratic(nn.Module):
    """``z -> [z, z_i z_j (i <= j)]``."""

    def __init__(self, n: int) -> None:
        super().__init__()
        i, j = np.triu_indices(n)
        self.register_buffer("_i", th.as_tensor(i))
        self.register_buffer("_j", th.as_tensor(j))
        self.out_dim = n + len(i)

    def forward(self, z: th.Tensor) -> th.Tensor:
        return th.cat([z, z[..., self._i] * z[..., self._j]], dim=-1)


def _scaled_extractor(
    kwargs: dict[str, Any], state_scale: float, speed_scale: float, speed_indices: Sequence[int] | None
) -> None:
    """Use :class:`ScaledObservation` unless another features extractor is given."""
    if kwargs.get("features_extractor_class") is None:
        kwargs["features_extractor_class"] = ScaledObservation
        extractor = dict(kwargs.get("features_extractor_kwargs") or {})
        extractor.setdefault("state_scale", state_scale)
        extractor.setdefault("speed_scale", speed_scale)
        extractor.setdefault("speed_indices", None if speed_indices is None else list(speed_indices))
        kwargs["features_extractor_kwargs"] = extractor


def _with_rest(obs: th.Tensor, speed_indices: Sequence[int]) -> th.Tensor:
    """``obs`` followed by its rest observation(s): one forward pass serves both."""
    return th.cat([obs, rest_observation(obs, speed_indices)], dim=0)


# --- PPO ---------------------------------------------------------------------------------------
class EquilibriumMlpPolicy(ActorCriticPolicy):
    """Actor-critic MLP whose mean action is exactly zero at the equilibrium.

    Extra keyword arguments (in ``policy_kwargs``): ``state_scale``, ``speed_scale`` and
    ``speed_indices`` of :class:`ScaledObservation` (used unless another
    ``features_extractor_class`` is given), and ``quadratic_value``: give the
    critic :class:`QuadraticFeatures` (the actor keeps the scaled observation;
    this needs ``share_features_extractor=False``, which it sets).

    With ``use_sde=True`` (PPO's generalized state-dependent exploration) the noise is
    ``(latent(obs) - latent(obs_rest)) W``: zero at rest and, for a linear actor
    (``net_arch pi: []``), a random perturbation of the gain held over ``sde_sample_freq`` steps.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any,
        *args: Any,
        state_scale: float = 20.0,
        speed_scale: float = 1.0,
        quadratic_value: bool = False,
        speed_indices: Sequence[int] | None = None,
        **kwargs: Any,
    ) -> None:
        self._quadratic_value = bool(quadratic_value)
        if self._quadratic_value:
            kwargs["share_features_extractor"] = False
        _scaled_extractor(kwargs, state_scale, speed_scale, speed_indices)
        self._state_scale = state_scale
        self._speed_scale = speed_scale
        self._speed_indices = _speed_indices(observation_space, speed_indices)
        self._speed_indices_arg = None if speed_indices is None else list(speed_indices)
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            state_scale=self._state_scale,
            speed_scale=self._speed_scale,
            quadratic_value=self._quadratic_value,
            speed_indices=self._speed_indices_arg,
        )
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
        critic = MlpExtractor(
            self.vf_features_extractor.features_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            device=self.device,
        )
        actor.value_net = critic.value_net
        actor.latent_dim_vf = critic.latent_dim_vf

    def equilibrium(self, obs: th.Tensor) -> th.Tensor:
        """The observation(s) at rest (:func:`rest_observation`)."""
        return rest_observation(obs, self._speed_indices)

    def _mean_and_latent(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = BasePolicy.extract_features(self, _with_rest(obs, self._speed_indices), self.pi_features_extractor)
        latent = self.mlp_extractor.forward_actor(features)
        mean = self.action_net(latent)
        n = obs.shape[0]
        return mean[:n] - mean[n:], latent[:n] - latent[n:]

    def _distribution(self, obs: th.Tensor) -> Any:
        mean, latent = self._mean_and_latent(obs)
        if isinstance(self.action_dist, StateDependentNoiseDistribution):
            # gSDE on the latent's departure from rest: the exploration noise vanishes at the equilibrium
            return self.action_dist.proba_distribution(mean, self.log_std, latent)
        return self.action_dist.proba_distribution(mean, self.log_std)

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

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        return self._values(obs)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._distribution(observation).get_actions(deterministic=deterministic)


# --- critics of the off-policy algorithms (SAC, TD3) --------------------------------------------------
class ScaledCritic(ContinuousCritic):
    """SB3's Q-networks with the action scaled by ``action_scale`` before it meets the (scaled) observation,
    optionally on quadratic features.

    A typical stabilizing action is ~0.02 (the torques are a few percent of ``max_torque``) while
    the scaled observation is ~1: unscaled, the action would hardly register in the critic, and
    ``dQ/da``, all the actor learns from, would be resolved poorly. With ``quadratic=True`` the
    Q-networks see ``[z, s a]`` and all its pairwise products; with ``net_arch=[]`` ``Q`` is then a
    quadratic form, the exact shape of a linear-quadratic problem's ``Q``.
    """

    def __init__(self, *args: Any, action_scale: float = 1.0, quadratic: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.action_scale = float(action_scale)
        if quadratic:
            net_arch, activation_fn = kwargs["net_arch"], kwargs.get("activation_fn", nn.ReLU)
            n = kwargs["features_dim"] + int(np.prod(self.action_space.shape))
            self.q_networks = []
            for idx in range(self.n_critics):
                expand = _Quadratic(n)
                q_net = nn.Sequential(expand, *create_mlp(expand.out_dim, 1, net_arch, activation_fn))
                self.add_module(f"qf{idx}", q_net)
                self.q_networks.append(q_net)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        return super().forward(obs, actions * self.action_scale)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return super().q1_forward(obs, actions * self.action_scale)


def _init_output(layer: nn.Module, gain: float | None) -> None:
    """Scale the initial weights of an actor's output layer by ``gain`` (0: the zero policy), bias zero."""
    if gain is None:
        return
    with th.no_grad():
        layer.weight.mul_(float(gain))
        layer.bias.zero_()


# --- TD3 -------------------------------------------------------------------------------------------
SQUASHES = ("tanh", "clip")


class EquilibriumTD3Actor(TD3Actor):
    """TD3's deterministic actor with ``squash(mu(obs) - mu(obs_rest))``: zero at rest, within ``[-1, 1]``."""

    def __init__(
        self,
        *args: Any,
        squash: str = "tanh",
        speed_indices: Sequence[int] = (),
        output_init: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        if squash not in SQUASHES:
            raise InvalidParameterError(f"squash must be one of {SQUASHES}, got {squash!r}")
        self.squash = squash
        self.speed_indices = list(speed_indices)
        from stable_baselines3.common.preprocessing import get_action_dim

        self.mu = nn.Sequential(
            *create_mlp(
                self.features_dim,
                get_action_dim(self.action_space),
                self.net_arch,
                self.activation_fn,
                squash_output=False,
            )
        )
        _init_output(self.mu[-1], output_init)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(squash=self.squash, speed_indices=self.speed_indices, output_init=None)
        return data

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(_with_rest(obs, self.speed_indices), self.features_extractor)
        pre = self.mu(features)
        n = obs.shape[0]
        pre = pre[:n] - pre[n:]
        return th.tanh(pre) if self.squash == "tanh" else th.clamp(pre, -1.0, 1.0)


class _OffPolicyExtras:
    """What the SAC and TD3 policies add to SB3's: the keywords, their storage and the critic."""

    _extra: dict[str, Any]
    _rest_keep: list[int]

    def _setup_extras(self, observation_space: spaces.Box, kwargs: dict[str, Any], extra: dict[str, Any]) -> None:
        _scaled_extractor(kwargs, extra["state_scale"], extra["speed_scale"], extra["speed_indices"])
        extra["speed_indices"] = None if extra["speed_indices"] is None else [int(i) for i in extra["speed_indices"]]
        extra["quadratic_critic"] = bool(extra["quadratic_critic"])
        extra["action_scale"] = float(extra["action_scale"])
        if not (np.isfinite(extra["action_scale"]) and extra["action_scale"] > 0):
            raise InvalidParameterError(f"action_scale must be finite and > 0, got {extra['action_scale']}")
        self._extra = extra
        self._rest_keep = _speed_indices(observation_space, extra["speed_indices"])

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data.update(self._extra)
        return data

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)  # type: ignore[attr-defined]
        critic = ScaledCritic(
            **kwargs, action_scale=self._extra["action_scale"], quadratic=self._extra["quadratic_critic"]
        )
        return critic.to(self.device)  # type: ignore[attr-defined]


class EquilibriumTD3Policy(_OffPolicyExtras, TD3Policy):
    """TD3's policy with :class:`EquilibriumTD3Actor`, scaled observations and :class:`ScaledCritic`.

    Extra keyword arguments: ``state_scale``, ``speed_scale``, ``speed_indices`` (as
    :class:`EquilibriumMlpPolicy`), ``squash`` (``"tanh"`` or ``"clip"``), ``output_init``
    (factor on the actor's initial output weights; 0 starts from the zero policy),
    ``action_scale`` and ``quadratic_critic`` (of :class:`ScaledCritic`).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any,
        *args: Any,
        state_scale: float = 20.0,
        speed_scale: float = 1.0,
        speed_indices: Sequence[int] | None = None,
        squash: str = "tanh",
        output_init: float | None = None,
        action_scale: float = 1.0,
        quadratic_critic: bool = False,
        **kwargs: Any,
    ) -> None:
        self._setup_extras(
            observation_space,
            kwargs,
            {
                "state_scale": state_scale,
                "speed_scale": speed_scale,
                "speed_indices": speed_indices,
                "squash": squash,
                "output_init": output_init,
                "action_scale": action_scale,
                "quadratic_critic": quadratic_critic,
            },
        )
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquilibriumTD3Actor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return EquilibriumTD3Actor(
            **kwargs,
            squash=self._extra["squash"],
            speed_indices=self._rest_keep,
            output_init=self._extra["output_init"],
        ).to(self.device)


# --- SAC -------------------------------------------------------------------------------------------
class EquilibriumSACActor(SACActor):
    """SAC's squashed-Gaussian actor with the mean ``mu(obs) - mu(obs_rest)`` before the tanh."""

    def __init__(
        self, *args: Any, speed_indices: Sequence[int] = (), output_init: float | None = None, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        _init_output(self.mu, output_init)
        if self.use_sde:
            raise InvalidParameterError("EquilibriumSACPolicy supports use_sde=False only")
        self.speed_indices = list(speed_indices)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(speed_indices=self.speed_indices, output_init=None)
        return data

    def get_action_dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        features = self.extract_features(_with_rest(obs, self.speed_indices), self.features_extractor)
        latent = self.latent_pi(features)
        n = obs.shape[0]
        mean = self.mu(latent)
        log_std = th.clamp(self.log_std(latent[:n]), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        return mean[:n] - mean[n:], log_std, {}


class EquilibriumSACPolicy(_OffPolicyExtras, SACPolicy):
    """SAC's policy with :class:`EquilibriumSACActor`, scaled observations and :class:`ScaledCritic`.

    Extra keyword arguments: ``state_scale``, ``speed_scale``, ``speed_indices`` (as
    :class:`EquilibriumMlpPolicy`), ``output_init``, ``action_scale`` and ``quadratic_critic``
    (as :class:`EquilibriumTD3Policy`).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any,
        *args: Any,
        state_scale: float = 20.0,
        speed_scale: float = 1.0,
        speed_indices: Sequence[int] | None = None,
        output_init: float | None = None,
        action_scale: float = 1.0,
        quadratic_critic: bool = False,
        **kwargs: Any,
    ) -> None:
        self._setup_extras(
            observation_space,
            kwargs,
            {
                "state_scale": state_scale,
                "speed_scale": speed_scale,
                "speed_indices": speed_indices,
                "output_init": output_init,
                "action_scale": action_scale,
                "quadratic_critic": quadratic_critic,
            },
        )
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquilibriumSACActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return EquilibriumSACActor(**kwargs, speed_indices=self._rest_keep, output_init=self._extra["output_init"]).to(
            self.device
        )
