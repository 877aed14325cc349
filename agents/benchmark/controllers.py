"""The benchmark's controller adapters: a learned policy's torque law under another torque limit, and the
learned policy of a preset (loaded or trained)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import BenchmarkSet
from flutter_env.errors import InvalidParameterError
from flutter_env.params import get_preset

__all__ = ["TorqueLaw", "ppo_policy"]


class TorqueLaw:
    """A learned policy's own torque law under another torque limit.

    The policy was trained with ``trained_max_torque``: its torque is
    ``action * trained_max_torque``; the scenario's actuators apply at most
    ``max_torque``, so the normalized action becomes ``clip(torque / max_torque, -1, 1)``.
    """

    def __init__(self, policy: Any, trained_max_torque: np.ndarray, max_torque: np.ndarray) -> None:
        self.policy = policy
        self.scale = np.asarray(trained_max_torque, dtype=float) / np.asarray(max_torque, dtype=float)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return np.clip(np.asarray(action) * self.scale, -1.0, 1.0).astype(np.float32), state


def ppo_policy(bset: BenchmarkSet, preset: str, speeds: np.ndarray, out: Path, ppo_runs: Mapping[str, Path],
                progress: bool, log: Any) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """Load the preset's run from ``ppo_runs`` or train one; returns (policy, how)."""
    from agents.learning.policy_io import load_policy

    if preset in ppo_runs:
        policy = load_policy(ppo_runs[preset])
        how = {"source": "loaded", "run_dir": str(ppo_runs[preset])}
    else:
        from agents.learning.config import load_config
        from agents.learning.train import train

        spec = bset.ppo
        config = load_config(spec.get("config"), env_id=spec.get("env", "TwoPlateWing-v0"),
                             scenario=spec.get("scenario"))  # fmt: skip
        config.env_kwargs = {**config.env_kwargs, **dict(spec.get("train_env") or {}), "params": preset,
                             "flow_speed": [float(speeds.min()), float(speeds.max())],
                             "observe_flow_speed": True}  # fmt: skip
        run_dir = out / f"ppo-{preset}"
        log(f"training PPO for {preset}: speeds {speeds.min():.4f}..{speeds.max():.4f}, "
            f"{spec.get('timesteps', config.n_timesteps)} timesteps -> {run_dir}")  # fmt: skip
        result = train(config, run_dir, seed=int(spec.get("seed", 0)), timesteps=spec.get("timesteps"),
                       progress_bar=progress, test_episodes=0, command=["flutter-env", "benchmark"])  # fmt: skip
        policy = load_policy(run_dir)
        how = {"source": "trained", "run_dir": str(run_dir), "train_seconds": result.wall_time,
               "timesteps": result.timesteps}  # fmt: skip
    s = policy.env_config
    if s.params != get_preset(preset):
        raise InvalidParameterError(f"the PPO run {how.get('run_dir')} was trained on other wing parameters "
                                    f"than preset {preset}")  # fmt: skip
    if not s.observe_flow_speed:
        raise InvalidParameterError(f"the PPO run {how.get('run_dir')} does not observe the flow speed; "
                                    "the benchmark needs one trained with a speed range")  # fmt: skip
    return policy, how


