"""Shared types of the agents layer: the predictor protocol and array aliases (as SB3's ``type_aliases``)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from flutter_env.arrays import BoolArray, ComplexArray, FloatArray, IntArray

__all__ = ["BoolArray", "ComplexArray", "FloatArray", "IntArray", "Predictor"]


@runtime_checkable
class Predictor(Protocol):
    """Stable-Baselines3's predictor protocol: every controller and learned policy answers it.

    ``predict`` maps an observation (one, or a batch ``(n_envs, obs_dim)``) to normalized
    actions in ``[-1, 1]`` and returns the (recurrent) state unchanged or updated, so that
    ``stable_baselines3.common.evaluation.evaluate_policy`` and the benchmark run any of them.
    """

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]: ...
