"""Classical controllers, each designed on the environment's own linear plant (``from_env``).

LQR (:mod:`~agents.controllers.lqr`), LQG (:mod:`~agents.controllers.lqg`), MPC with OSQP
(:mod:`~agents.controllers.mpc`) and H-infinity (:mod:`~agents.controllers.hinf`). All answer
Stable-Baselines3's predictor protocol (:class:`agents.types.Predictor`) and have a ``reset()``
for their internal state; the stateful ones take ``episode_start``.
"""

from agents.controllers.base import OpenLoop, StateFeedback, env_config
from agents.controllers.hinf import HinfController
from agents.controllers.lqg import KalmanDesign, LQGController, ScheduledLQGController
from agents.controllers.lqr import (
    ContinuousLQRController,
    LQRController,
    LQRDesign,
    ScheduledLQRController,
    design_dlqr,
    design_model,
)
from agents.controllers.mpc import MPCController

__all__ = [
    "ContinuousLQRController",
    "HinfController",
    "KalmanDesign",
    "LQGController",
    "LQRController",
    "LQRDesign",
    "MPCController",
    "OpenLoop",
    "ScheduledLQGController",
    "ScheduledLQRController",
    "StateFeedback",
    "design_dlqr",
    "design_model",
    "env_config",
]
