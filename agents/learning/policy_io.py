"""Load a trained run back as a controller, evaluate it, and linearize it like a controller.

:func:`load_policy` returns a :class:`LearnedPolicy`: the PPO model with the
run's observation normalization (if any), answering SB3's ``predict`` protocol,
deterministic by default, so that the same ``rollout``/``evaluate_policy`` code
scores it and the LQR. :func:`linearize` differentiates its deterministic torque
at the equilibrium (torch autograd, through the normalization and the action
scaling) into an equivalent gain ``K_pi``, which the shared eigen-analysis then
treats like any state feedback.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, require
from flutter_env.model import N_STATE
from flutter_env.plant.config import EnvConfig

__all__ = ["LearnedPolicy", "evaluate_run", "linearize", "load_policy"]



@dataclass
class LearnedPolicy:
    """A trained PPO policy as a controller (SB3 ``predict`` protocol).

    Attributes
    ----------
    model:
        The ``stable_baselines3.PPO`` model.
    obs_rms:
        Observation statistics of ``VecNormalize`` (``None`` if not normalized).
    clip_obs, epsilon:
        ``VecNormalize``'s clipping and epsilon.
    env_config:
        The training env's configuration (wing, actuators, ``max_torque``, ``dt``).
    config:
        The run's resolved config.
    """

    model: Any
    obs_rms: Any
    clip_obs: float
    epsilon: float
    env_config: EnvConfig
    config: dict[str, Any]
    run_dir: Path | None = None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        obs = self.normalize(np.asarray(observation, dtype=np.float32))
        action, _ = self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        return action, state


def _env_config(config: dict[str, Any]) -> EnvConfig:
    return EnvConfig(**dict(config.get("env_kwargs") or {}))


def load_policy(run_dir: str | Path, which: str = "best") -> LearnedPolicy:
    """Load ``best_model.zip`` (``which="best"``) or ``model.zip`` (``"final"``) from a run folder."""
    require("stable_baselines3", "train")
    import yaml
    from stable_baselines3 import PPO

    run = Path(run_dir)
    if which not in ("best", "final"):
        raise InvalidParameterError(f"which must be 'best' or 'final', got {which!r}")
    model_path = run / ("best_model.zip" if which == "best" else "model.zip")
    norm_path = run / ("best_vecnormalize.pkl" if which == "best" else "vecnormalize.pkl")
    if not model_path.exists():
        raise InvalidParameterError(f"{run} is not a run folder: {model_path.name} is missing")
    config = yaml.safe_load((run / "config.yml").read_text(encoding="utf-8"))
    model = PPO.load(str(model_path), device="cpu")
    obs_rms, clip_obs, eps = None, 10.0, 1e-8
    if norm_path.exists():
        with norm_path.open("rb") as fh:
            vn = pickle.load(fh)
        if getattr(vn, "norm_obs", False):
            obs_rms = vn.obs_rms
        clip_obs, eps = float(vn.clip_obs), float(vn.epsilon)
    return LearnedPolicy(model, obs_rms, clip_obs, eps, _env_config(config), config, run)


def linearize(policy: LearnedPolicy, flow_speed: float | None = None) -> FloatArray:
    """Equivalent gain ``K_pi = -d tau / d x`` of the deterministic policy at the equilibrium.

    ``tau = max_torque * mean_action(normalize(obs))`` differentiated with torch autograd
    through the observation normalization and the action scaling, at ``x = 0`` (and
    the given flow speed when the policy observes it). The action clipping is the
    identity there unless the policy's mean action at rest is already saturated.
    Returns (n, 8).
    """
    require("torch", "train")
    import torch

    s = policy.env_config
    obs = np.zeros(s.obs_dim, dtype=np.float32)
    if s.observe_flow_speed:
        u = s.flow_speed[0] if flow_speed is None else float(flow_speed)
        obs[-1] = u
    net = policy.model.policy
    mean = torch.zeros(s.obs_dim) if policy.obs_rms is None else torch.as_tensor(policy.obs_rms.mean).float()
    std = torch.ones(s.obs_dim) if policy.obs_rms is None else torch.sqrt(
        torch.as_tensor(policy.obs_rms.var).float() + policy.epsilon)

    def torque(x: torch.Tensor) -> torch.Tensor:
        full = torch.cat([x, torch.as_tensor(obs[N_STATE:])])
        z = full if policy.obs_rms is None else torch.clamp((full - mean) / std, -policy.clip_obs, policy.clip_obs)
        action = net.get_distribution(z[None]).distribution.mean[0]
        low = torch.as_tensor(net.action_space.low).float()
        high = torch.as_tensor(net.action_space.high).float()
        return torch.clamp(action, low, high) * torch.as_tensor(np.array(s.max_torque)).float()

    with torch.enable_grad():
        J = torch.autograd.functional.jacobian(torque, torch.zeros(N_STATE))
    return -J.detach().double().numpy()


def gain_function(policy: LearnedPolicy) -> FloatArray | Callable[[float], FloatArray]:
    """``K_pi`` (fixed speed) or ``u -> K_pi(u)`` (the policy observes the flow speed)."""
    if policy.env_config.observe_flow_speed:
        return lambda u: linearize(policy, u)
    return linearize(policy)


def evaluate_run(run_dir: str | Path, episodes: int = 50, which: str = "best") -> dict[str, Any]:
    """The targets of a run: its policy and the LQR on matched held-out test episodes.

    :func:`agents.evaluation.evaluate_against_lqr` on the run's ``env_kwargs``, seeded with
    :data:`agents.evaluation.TEST_SEED` (disjoint from the seeds that selected the best
    checkpoint), full length (``T = 100``).
    """
    from agents.evaluation import evaluate_against_lqr

    policy = load_policy(run_dir, which)
    out = evaluate_against_lqr(policy, dict(policy.config.get("env_kwargs") or {}), episodes=episodes)
    meta_path = Path(run_dir) / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return {"which": which, **out, "train_seconds": meta.get("train_seconds"), "timesteps": meta.get("timesteps")}
