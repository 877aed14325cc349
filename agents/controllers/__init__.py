"""Classical controllers, each designed on the environment's own linear plant (``from_env``).

All answer Stable-Baselines3's predictor protocol (:class:`agents.types.Predictor`) and
have a ``reset()`` for their internal state.
"""

from agents.controllers.base import OpenLoop, StateFeedback, env_config
from agents.controllers.lqr import (
    ContinuousLQRController,
    LQRController,
    LQRDesign,
    ScheduledLQRController,
    design_dlqr,
    design_model,
)

__all__ = [
    "ContinuousLQRController",
    "LQRController",
    "LQRDesign",
    "OpenLoop",
    "ScheduledLQRController",
    "StateFeedback",
    "design_dlqr",
    "design_model",
    "env_config",
]
