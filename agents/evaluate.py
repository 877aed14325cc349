"""Matched seeded episodes and the metrics that score them, independently of the reward.

:func:`rollout` runs a controller (anything with the SB3 ``predict`` protocol)
on ``episodes`` sub-environments of the native vector env, seeded so that every
controller sees the same initial states, flow speeds and gusts, and records each
first episode. :func:`episode_metrics` turns the record into numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flutter_env.model import N_DOF, N_STATE
from flutter_env.vector_env import TwoPlateWingVectorEnv

__all__ = ["EpisodeBatch", "decay_rate", "episode_metrics", "rollout", "settle_time"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EpisodeBatch:
    """The first episode of each of N sub-environments.

    Attributes
    ----------
    states:
        (T + 1, N, 8) true states, ``nan`` after an episode ended.
    torques:
        (T, N, n) applied torques, ``nan`` after the end.
    state_cost, control_cost:
        (T, N) the reward's two parts per step, ``nan`` after the end.
    terminated:
        (N,) whether the episode ended by failure.
    steps:
        (N,) steps in each episode.
    flow_speed:
        (N,) flow speed of each episode.
    dt, angle_limit, max_torque, actuated:
        Of the environment.
    """

    states: FloatArray
    torques: FloatArray
    state_cost: FloatArray
    control_cost: FloatArray
    terminated: NDArray[np.bool_]
    steps: NDArray[np.int64]
    flow_speed: FloatArray
    dt: float
    angle_limit: float
    max_torque: FloatArray
    actuated: tuple[str, ...]

    @property
    def cost(self) -> FloatArray:
        """(N,) quadratic cost ``J = sum dt (x'Qx + tau'R tau)`` of each episode."""
        return np.nansum(self.state_cost + self.control_cost, axis=0)


def rollout(
    controller: Any,
    *,
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> EpisodeBatch:
    """Run ``controller.predict`` (deterministic) on matched seeded episodes.

    Sub-environment ``i`` is seeded ``seed + i``, so the same ``seed`` and
    ``env_kwargs`` give every controller the same initial states, speeds and gusts.
    """
    kwargs = dict(env_kwargs or {})
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    envs = TwoPlateWingVectorEnv(int(episodes), **kwargs)
    T, N, n = envs.max_episode_steps, envs.num_envs, len(envs.settings.actuated)
    states = np.full((T + 1, N, N_STATE), np.nan)
    torques = np.full((T, N, n), np.nan)
    state_cost = np.full((T, N), np.nan)
    control_cost = np.full((T, N), np.nan)
    obs, info = envs.reset(seed=seed)
    states[0] = info["state"]
    speeds = envs.flow_speeds
    alive = np.ones(N, dtype=bool)
    terminated_all = np.zeros(N, dtype=bool)
    steps = np.zeros(N, dtype=np.int64)
    for t in range(T):
        action, _ = controller.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = envs.step(action)
        a = alive
        states[t + 1, a] = info["state"][a]
        torques[t, a] = info["torque"][a]
        state_cost[t, a] = info["state_cost"][a]
        control_cost[t, a] = info["control_cost"][a]
        steps[a] += 1
        terminated_all |= terminated & a
        alive = a & ~(terminated | truncated)
        if not alive.any():
            break
    envs.close()
    return EpisodeBatch(states, torques, state_cost, control_cost, terminated_all, steps, speeds,
                        envs.settings.dt, envs.settings.angle_limit, envs.settings.max_torque.copy(),
                        envs.settings.actuated)  # fmt: skip


def decay_rate(norms: FloatArray, dt: float) -> float:
    """``-slope`` of a least-squares line through ``log |x(t)|`` (per unit time; > 0 decays).

    Steps where the norm is zero or not finite are left out; ``nan`` with fewer than two.
    """
    y = np.asarray(norms, dtype=float)
    t = np.arange(y.size) * dt
    ok = np.isfinite(y) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    slope = np.polyfit(t[ok], np.log(y[ok]), 1)[0]
    return float(-slope)


def settle_time(norms: FloatArray, dt: float, fraction: float = 0.1) -> float:
    """First time after which ``|x|`` stays below ``fraction * |x(0)|``; ``inf`` if it never does."""
    y = np.asarray(norms, dtype=float)
    above = np.flatnonzero(~(y < fraction * y[0]))
    if above.size == 0:
        return 0.0
    last = above[-1]
    return float("inf") if last == y.size - 1 else float((last + 1) * dt)


def episode_metrics(batch: EpisodeBatch, reference_cost: FloatArray | None = None) -> dict[str, float]:
    """Scores of a batch of matched episodes (means over episodes unless named otherwise).

    - ``stabilized_rate``: share not terminated and ending below a tenth of the initial norm;
    - ``diverged_rate``: share terminated (an angle beyond the limit);
    - ``mean_cost``: mean quadratic cost ``J`` (over all episodes; failed ones counted as far as they got);
    - ``cost_ratio_vs_lqr``: mean of ``J / J_ref`` episode by episode, if ``reference_cost`` is given;
    - ``decay_rate``: median over episodes of the fitted decay rate of ``|x|``;
    - ``peak_angle``: largest angle magnitude over all episodes;
    - ``rms_angle``, ``rms_torque``: RMS over time and episodes;
    - ``settle_time``: median time to stay below a tenth of the initial norm (``inf`` if not);
    - ``saturated_fraction``: share of steps with a torque at its limit.
    """
    norms = np.linalg.norm(batch.states, axis=2)  # (T+1, N)
    N = norms.shape[1]
    final = np.array([norms[batch.steps[i], i] for i in range(N)])
    stabilized = ~batch.terminated & (final < 0.1 * norms[0])
    angles = batch.states[:, :, :N_DOF]
    J = batch.cost
    out = {
        "episodes": float(N),
        "stabilized_rate": float(stabilized.mean()),
        "diverged_rate": float(batch.terminated.mean()),
        "mean_cost": float(J.mean()),
        "decay_rate": float(np.nanmedian([decay_rate(norms[: batch.steps[i] + 1, i], batch.dt) for i in range(N)])),
        "peak_angle": float(np.nanmax(np.abs(angles))),
        "rms_angle": float(np.sqrt(np.nanmean(angles**2))),
        "rms_torque": float(np.sqrt(np.nanmean(batch.torques**2))),
        "settle_time": float(np.median([settle_time(norms[: batch.steps[i] + 1, i], batch.dt) for i in range(N)])),
        "saturated_fraction": float(np.nanmean(
            np.where(np.isnan(batch.torques).any(axis=2), np.nan,
                     (np.abs(batch.torques) >= batch.max_torque * (1 - 1e-9)).any(axis=2)))),
    }
    if reference_cost is not None:
        ref = np.asarray(reference_cost, dtype=float)
        out["cost_ratio_vs_lqr"] = float(np.mean(J / ref))
    return out
