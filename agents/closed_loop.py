"""How far a controller pushes the flutter boundary: linear analysis and saturated simulation.

- :func:`closed_loop_speeds`: the shared eigen-analysis
  (:func:`flutter_env.analysis.critical_speeds`) of the sampled-data loop that
  the environment runs, ``Ad(u) - Bd(u) K(u)``, for a fixed or scheduled gain.
- :func:`stabilized_share` and :func:`saturated_boundary`: with torque
  saturation the linear analysis no longer holds, so these simulate matched
  seeded episodes in the native vector env and find the highest flow speed at
  which a controller keeps a given share of them from diverging.

The linear robustness analysis (margins at each actuator, the closed-loop flutter speed of a
fixed controller's loop, the stability probability over drawn wings) is
:mod:`agents.controllers.margins`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.controllers import LQRController, ScheduledLQRController, StateFeedback
from agents.types import Predictor
from flutter_env.analysis import CriticalSpeeds, critical_speeds, flutter_speed
from flutter_env.errors import InvalidParameterError
from flutter_env.model import N_STATE
from flutter_env.vector_env import TwoPlateWingVectorEnv

__all__ = [
    "ClosedLoopReport",
    "closed_loop_speeds",
    "saturated_boundary",
    "stabilized_share",
]


@dataclass(frozen=True)
class ClosedLoopReport:
    """Closed-loop stability of a state-feedback controller, in the sampled loop of the env.

    Attributes
    ----------
    speeds:
        Critical speeds of the closed loop from ``u = 0`` up.
    open_loop_flutter_speed:
        ``u_f`` of the open loop (same wing).
    ratio:
        ``u_cl / u_f`` (``None`` if the loop stays stable up to ``u_max``).
    above_design:
        For a fixed gain, the closed loop's first instability *above* the design
        speed: the highest speed the gain still stabilizes (``None``: up to ``u_max``).
    """

    speeds: CriticalSpeeds
    open_loop_flutter_speed: float | None
    ratio: float | None
    above_design: CriticalSpeeds | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "closed_loop": self.speeds.to_dict(),
            "open_loop_flutter_speed": self.open_loop_flutter_speed,
            "ratio": self.ratio,
            "highest_stabilized_speed": None if self.above_design is None else self.above_design.critical_speed,
        }


def closed_loop_speeds(
    controller: StateFeedback | np.ndarray | Callable[[float], np.ndarray],
    params: Any = None,
    *,
    actuated: Sequence[str] | None = None,
    dt: float | None = None,
    u_max: float = 5.0,
    n_grid: int = 201,
) -> ClosedLoopReport:
    """Closed-loop flutter and divergence speeds of a fixed or scheduled gain.

    ``controller`` is an LQR controller of :mod:`agents.lqr` (its env's wing,
    actuators and ``dt`` are used), or a bare gain: an array or a function ``u -> K``
    (then give ``params``, ``actuated`` and ``dt``).
    """
    if isinstance(controller, StateFeedback):
        s = controller.config
        params = s.params if params is None else params
        actuated = s.actuated if actuated is None else actuated
        dt = s.dt if dt is None else dt
    if params is None or actuated is None:
        raise InvalidParameterError("a bare gain needs params= and actuated=")
    if isinstance(controller, ScheduledLQRController):
        gain: Any = controller.gain
    elif isinstance(controller, StateFeedback):
        gain = controller.gain()
    elif callable(controller):
        gain = controller
    else:
        gain = np.asarray(controller, dtype=float)
    speeds = critical_speeds(params, gain=gain, actuated=actuated, dt=dt, u_max=u_max, n_grid=n_grid)
    u_f = flutter_speed(params, u_max=u_max)
    ratio = None
    if speeds.critical_speed is not None and u_f:
        ratio = speeds.critical_speed / u_f
    above = None
    if isinstance(controller, LQRController) and controller.design_speed < u_max:
        above = critical_speeds(
            params, gain=gain, actuated=actuated, dt=dt, u_max=u_max, n_grid=n_grid, u_min=controller.design_speed
        )
    return ClosedLoopReport(speeds, u_f, ratio, above)


def _controller_at(controller: Predictor | Callable[[float], Predictor], u: float) -> Predictor:
    return controller if hasattr(controller, "predict") else controller(u)  # type: ignore[operator]


def stabilized_share(
    controller: Predictor | Callable[[float], Predictor],
    flow_speed: float,
    *,
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> float:
    """Share of matched seeded episodes that the controller keeps from diverging at ``flow_speed``.

    An episode diverges if it terminates (an angle beyond the limit) or ends with a
    larger state norm than it started with. Every call with the same ``seed`` and
    ``env_kwargs`` starts from the same initial states, whatever the speed.
    ``controller`` may be a callable ``u -> predictor`` (e.g. an LQR designed at ``u``).
    """
    kwargs = dict(env_kwargs or {})
    for key in ("flow_speed", "observe_flow_speed"):
        kwargs.pop(key, None)
    predictor = _controller_at(controller, float(flow_speed))
    obs_speed = isinstance(predictor, ScheduledLQRController)
    envs = TwoPlateWingVectorEnv(episodes, flow_speed=float(flow_speed), observe_flow_speed=obs_speed, **kwargs)
    obs, info = envs.reset(seed=seed)
    start = np.linalg.norm(info["state"][:, :N_STATE], axis=1)
    final = start.copy()
    alive = np.ones(episodes, dtype=bool)
    failed = np.zeros(episodes, dtype=bool)
    while alive.any():
        action, _ = predictor.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = envs.step(action)
        failed |= terminated & alive
        ended = (terminated | truncated) & alive
        final[ended] = np.linalg.norm(info["state"][ended, :N_STATE], axis=1)
        alive &= ~(terminated | truncated)
    diverged = failed | (final > start)
    return float(1.0 - diverged.mean())


@dataclass(frozen=True)
class SaturatedBoundary:
    """Result of :func:`saturated_boundary`."""

    flow_speed: float | None  # highest speed keeping >= share of episodes from diverging
    share: float
    grid: np.ndarray
    shares: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {
            "flow_speed": self.flow_speed,
            "share": self.share,
            "grid": self.grid.tolist(),
            "shares": self.shares.tolist(),
        }


def saturated_boundary(
    controller: Predictor | Callable[[float], Predictor],
    speeds: Sequence[float],
    *,
    share: float = 0.95,
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    tol: float = 1e-3,
) -> SaturatedBoundary:
    """Highest flow speed at which ``controller`` keeps ``share`` of the episodes from diverging.

    Scans the increasing grid ``speeds``, then bisects between the last speed that
    passes and the first that fails (to ``tol``); each evaluation simulates the same
    seeded initial states (:func:`stabilized_share`). ``None`` if even the first grid
    speed fails; the last grid speed if none fails (the boundary lies beyond).
    """
    if not 0.0 < share <= 1.0:
        raise InvalidParameterError(f"share must be in (0, 1], got {share}")
    grid = np.asarray(speeds, dtype=float)
    if grid.ndim != 1 or grid.size < 2 or np.any(np.diff(grid) <= 0):
        raise InvalidParameterError("speeds must be an increasing grid of at least two flow speeds")

    def passes(u: float) -> tuple[bool, float]:
        value = stabilized_share(controller, u, episodes=episodes, seed=seed, env_kwargs=env_kwargs)
        return value >= share, value

    shares = []
    first_fail = None
    for i, u in enumerate(grid):
        ok, value = passes(float(u))
        shares.append(value)
        if not ok:
            first_fail = i
            break
    shares_arr = np.array(shares)
    if first_fail is None:
        return SaturatedBoundary(float(grid[-1]), share, grid[: len(shares)], shares_arr)
    if first_fail == 0:
        return SaturatedBoundary(None, share, grid[:1], shares_arr)
    lo, hi = float(grid[first_fail - 1]), float(grid[first_fail])
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if passes(mid)[0]:
            lo = mid
        else:
            hi = mid
    return SaturatedBoundary(lo, share, grid[: len(shares)], shares_arr)


__all__ += ["SaturatedBoundary"]
