"""The evaluation protocol: seeds, matched seeded episodes, and the metrics that score them.

:func:`rollout` runs a controller (anything with the SB3 ``predict`` protocol,
:class:`agents.types.Predictor`) on ``episodes`` sub-environments of the native vector env,
seeded so that every controller sees the same initial states, flow speeds and gusts, and
records each first episode. :func:`episode_metrics` turns the record into numbers, and
:func:`evaluate_against_lqr` scores a policy against the LQR on the same episodes.

Seeds: :data:`EVAL_SEED` for the episodes that select checkpoints during training,
:data:`TEST_SEED` for the held-out test episodes; the sets are disjoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.types import BoolArray, FloatArray, IntArray
from flutter_env.errors import InvalidParameterError
from flutter_env.model import N_DOF, N_STATE
from flutter_env.vector_env import TwoPlateWingVectorEnv

__all__ = [
    "EVAL_SEED",
    "TEST_SEED",
    "EpisodeBatch",
    "decay_rate",
    "envelope_decay",
    "episode_metrics",
    "evaluate_against_lqr",
    "free_motion",
    "reference_controller",
    "rollout",
    "settle_time",
    "stabilized_episodes",
]

#: Seeds of the evaluation episodes used to pick the best checkpoint during training, and of the
#: matched test episodes in ``evaluation.json`` and the benchmark (disjoint sets: evaluations use
#: ``EVAL_SEED + i`` for i < 100 000).
EVAL_SEED = 10_000
TEST_SEED = 2_000_000


@dataclass(frozen=True)
class EpisodeBatch:
    """The first episode of each of N sub-environments.

    Attributes
    ----------
    states:
        (T + 1, N, nx) true states (nx 8, 12 with lag states), ``nan`` after an episode ended; the scores use
        the norm of ``[q, q']`` (the first 8).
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
    free_growth:
        (N,) growth of a further episode length of free motion from each final state
        (same controller, no gust, no sensor noise; :func:`free_motion`), ``nan`` for
        failed episodes; ``None`` if not run. ``free_peak``: the largest norm of its second half;
        ``free_decay``: the fitted decay rate of its envelope over its second half (per unit time,
        > 0 decays; :func:`free_motion`).
    params:
        (N,) object array of each episode's wing (``WingParams``, ``info["params"]`` of its reset) where the
        env draws one (``uncertainty``), else ``None`` (every episode the env's own wing).
    """

    states: FloatArray
    torques: FloatArray
    state_cost: FloatArray
    control_cost: FloatArray
    terminated: BoolArray
    steps: IntArray
    flow_speed: FloatArray
    dt: float
    angle_limit: float
    max_torque: FloatArray
    actuated: tuple[str, ...]
    free_growth: FloatArray | None = None
    free_peak: FloatArray | None = None
    free_decay: FloatArray | None = None
    params: np.ndarray | None = None

    @property
    def cost(self) -> FloatArray:
        """(N,) quadratic cost ``J = sum dt (x'Qx + tau'R tau)`` of each episode."""
        return np.nansum(self.state_cost + self.control_cost, axis=0)


def _reset(controller: Any) -> None:
    """Restart a stateful controller's memory (the predictor protocol's optional ``reset``)."""
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()


def rollout(
    controller: Any,
    *,
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
    check_free_motion: bool = True,
) -> EpisodeBatch:
    """Run ``controller.predict`` (deterministic) on matched seeded episodes.

    Sub-environment ``i`` is seeded ``seed + i``, so the same ``seed`` and
    ``env_kwargs`` give every controller the same initial states, speeds and gusts.
    With ``check_free_motion`` each surviving episode is continued for another
    episode length without disturbances (:func:`free_motion`).

    A stateful controller (a Kalman filter, an LSTM, a frame stack) gets SB3's
    ``state`` back at each step and ``episode_start`` true at the first one; its
    ``reset()``, if it has one, is called first. A controller with
    ``uses_true_state = True`` (a full-information yardstick) is given the true state
    instead of the observation.
    """
    kwargs = dict(env_kwargs or {})
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    envs = TwoPlateWingVectorEnv(int(episodes), **kwargs)
    T, N, n = envs.max_episode_steps, envs.num_envs, envs.config.n_act
    states = np.full((T + 1, N, envs.config.n_x), np.nan)
    torques = np.full((T, N, n), np.nan)
    state_cost = np.full((T, N), np.nan)
    control_cost = np.full((T, N), np.nan)
    obs, info = envs.reset(seed=seed)
    states[0] = info["state"]
    speeds = envs.flow_speeds
    params = info.get("params")  # each episode's own wing, where the env draws one
    alive = np.ones(N, dtype=bool)
    terminated_all = np.zeros(N, dtype=bool)
    steps = np.zeros(N, dtype=np.int64)
    _reset(controller)
    memory: Any = None
    start = np.ones(N, dtype=bool)
    true_state = bool(getattr(controller, "uses_true_state", False))
    for t in range(T):
        action, memory = controller.predict(
            info["state"] if true_state else obs, state=memory, episode_start=start, deterministic=True
        )
        start = np.zeros(N, dtype=bool)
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
    finals = np.array([states[steps[i], i] for i in range(N)])
    growth = peak = decay = None
    if check_free_motion:
        growth, peak, decay = free_motion(controller, finals, speeds, kwargs, T, params)
        growth[terminated_all] = peak[terminated_all] = decay[terminated_all] = np.nan
    return EpisodeBatch(
        states,
        torques,
        state_cost,
        control_cost,
        terminated_all,
        steps,
        speeds,
        envs.config.dt,
        envs.config.angle_limit,
        envs.config.max_torque.copy(),
        envs.config.actuated,
        growth,
        peak,
        decay,
        params,
    )


def free_motion(
    controller: Any,
    states: FloatArray,
    speeds: FloatArray,
    env_kwargs: dict[str, Any],
    steps: int,
    params: np.ndarray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Growth of undisturbed closed-loop motion from ``states`` (N, nx) over ``steps``.

    The same controller at each episode's speed, on each episode's wing ``params`` ((N,) ``WingParams``;
    ``None``: the env's own draw, right only where it draws none), without gust or sensor noise. An air-data
    bias (the observed speed) and a fault's time are drawn afresh: no reset option sets them. Returns (N,)
    the ratio of the largest state norm in the second half of the motion to the largest in the first half
    (each half longer than a bending period, so the ratio follows the envelope, not the phase of an
    oscillation; ``inf`` if the structure fails), (N,) that largest norm of the second half, and (N,) the
    decay rate of the envelope over the second half (:func:`envelope_decay`; ``-inf`` if the structure
    fails). A stateful controller starts its memory afresh (``episode_start`` at the first step).
    """
    kwargs = {k: v for k, v in env_kwargs.items() if k not in ("gust", "obs_noise", "max_episode_steps")}
    n = len(states)
    envs = TwoPlateWingVectorEnv(n, max_episode_steps=int(steps), **kwargs)
    options: dict[str, Any] = {"state": states, "flow_speed": speeds}
    if params is not None:
        options["params"] = list(params)
    obs, info = envs.reset(seed=0, options=options)
    norms = np.zeros((int(steps), n))
    failed = np.zeros(n, dtype=bool)
    _reset(controller)
    memory: Any = None
    start = np.ones(n, dtype=bool)
    true_state = bool(getattr(controller, "uses_true_state", False))
    for t in range(int(steps)):
        action, memory = controller.predict(
            info["state"] if true_state else obs, state=memory, episode_start=start, deterministic=True
        )
        start = np.zeros(n, dtype=bool)
        obs, _, terminated, _, info = envs.step(action)
        norms[t] = np.linalg.norm(info["state"][:, :N_STATE], axis=1)
        failed |= terminated
    envs.close()
    half = int(steps) // 2
    first, second = norms[:half].max(axis=0), norms[half:].max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(first > 0, second / first, 0.0)
    decay = envelope_decay(norms[half:], envs.config.dt)
    ratio[failed] = np.inf
    second[failed] = np.inf
    decay[failed] = -np.inf
    return ratio, second, decay


#: Windows of :func:`envelope_decay` (each window's largest norm is one point of the envelope).
ENVELOPE_WINDOWS = 5
#: Decay rate (per unit time) above which an undisturbed motion counts as decaying in :func:`stabilized_episodes`:
#: 10 % in 100 time units. A loop whose slowest mode is slower (|z| above 0.9999 a step at dt = 0.1) is not told
#: apart from a neutral one.
MIN_DECAY = 1e-3


def envelope_decay(norms: FloatArray, dt: float, windows: int = ENVELOPE_WINDOWS) -> FloatArray:
    """(N,) decay rate of the envelope of ``norms`` (steps, N): ``-slope`` of a least-squares line through
    ``log`` of each of ``windows`` equal windows' largest norm against the windows' centre times
    (per unit time; > 0 decays, ``nan`` with fewer than two positive finite windows). A window longer than
    an oscillation's period makes its largest norm follow the envelope, not the phase."""
    norms = np.asarray(norms, dtype=float)
    steps, n = norms.shape
    w = max(1, steps // windows)
    k = steps // w
    env = norms[: k * w].reshape(k, w, n).max(axis=1)  # (k, N)
    t = (np.arange(k) + 0.5) * w * dt
    out = np.full(n, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log(env)
    for i in range(n):
        ok = np.isfinite(logs[:, i])
        if ok.sum() >= 2:
            out[i] = -np.polyfit(t[ok], logs[ok, i], 1)[0]
    return out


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


def stabilized_episodes(batch: EpisodeBatch) -> BoolArray:
    """(N,) per episode: not terminated, settled, and not growing in the further undisturbed motion
    (see :func:`episode_metrics`).

    *Settled*: below a tenth of the initial norm at the end of the episode or, when the batch has the
    undisturbed continuation (no gust, no measurement noise), at its end, or that continuation's envelope
    decays at a rate above :data:`MIN_DECAY` (:func:`envelope_decay`). With noisy sensors or turbulence the
    state of a stable loop sits at the disturbance's level at the end of the episode, and only the
    undisturbed motion shows that it decays; a stable but slow loop (an estimator's modes at ``|z|``
    0.996 a step, a lightly damped wing below its flutter speed) decays without reaching a tenth within
    the continuation, and it counts; a slowly growing one never does.
    """
    norms = np.linalg.norm(batch.states[:, :, :N_STATE], axis=2)  # (T+1, N) of [q, q'] (not of lag states)
    N = norms.shape[1]
    final = np.array([norms[batch.steps[i], i] for i in range(N)])
    growing = np.zeros(N, dtype=bool)
    settled = final < 0.1 * norms[0]
    if batch.free_growth is not None and batch.free_peak is not None:
        # growth that matters: beyond the first half's envelope and above 1e-3 of the initial norm
        # (far below it a policy's torques are float32 rounding, which keeps the state at that floor)
        growing = ~(batch.free_growth <= 1.0) & ~(batch.free_peak <= 1e-3 * norms[0])
        settled |= batch.free_peak < 0.1 * norms[0]
        if batch.free_decay is not None:
            settled |= batch.free_decay > MIN_DECAY
    return ~batch.terminated & settled & ~growing


def episode_metrics(batch: EpisodeBatch, reference_cost: FloatArray | None = None) -> dict[str, float]:
    """Scores of a batch of matched episodes (means over episodes unless named otherwise).

    - ``stabilized_rate``: share not terminated, brought below a tenth of the initial norm (at the end
      of the episode or of its undisturbed continuation, see :func:`stabilized_episodes`), and
      (when the batch has it) not growing in a further episode length of undisturbed motion
      (:func:`free_motion`: its envelope in the second half larger than in the first and above
      1e-3 of the initial norm): just above the flutter speed the open loop can dip below a
      tenth of its start within the episode and diverge later;
    - ``diverged_rate``: share terminated (an angle beyond the limit);
    - ``mean_cost``: mean quadratic cost ``J`` (over all episodes; failed ones counted as far as they got);
    - ``cost_ratio_vs_lqr``: mean of ``J / J_ref`` episode by episode, if ``reference_cost`` is given;
    - ``total_cost_ratio``: ``sum J / sum J_ref`` (the ratio of the total costs, which weighs each episode
      by its cost, so that the many small episodes do not hide the few costly ones), likewise;
    - ``decay_rate``: median over episodes of the fitted decay rate of ``|x|``;
    - ``peak_angle``: largest angle magnitude over all episodes;
    - ``rms_angle``, ``rms_torque``: RMS over time and episodes;
    - ``settle_time``: median time to stay below a tenth of the initial norm (``inf`` if not);
    - ``free_decay_rate``: median decay rate of the undisturbed continuation's envelope (per unit time,
      :func:`envelope_decay`; ``nan`` without it): ``1 / rate`` is the slowest time constant a stabilized
      episode needs;
    - ``saturated_fraction``: share of steps with a torque at its limit.
    """
    norms = np.linalg.norm(batch.states[:, :, :N_STATE], axis=2)  # (T+1, N) of [q, q'] (not of lag states)
    N = norms.shape[1]
    stabilized = stabilized_episodes(batch)
    angles = batch.states[:, :, :N_DOF]
    J = batch.cost
    fd = batch.free_decay
    free_decay = float(np.nanmedian(fd)) if fd is not None and not np.isnan(fd).all() else float("nan")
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
        "free_decay_rate": free_decay,
        "saturated_fraction": float(
            np.nanmean(
                np.where(
                    np.isnan(batch.torques).any(axis=2),
                    np.nan,
                    (np.abs(batch.torques) >= batch.max_torque * (1 - 1e-9)).any(axis=2),
                )
            )
        ),
    }
    if reference_cost is not None:
        ref = np.asarray(reference_cost, dtype=float)
        out["cost_ratio_vs_lqr"] = float(np.mean(J / ref))
        out["total_cost_ratio"] = float(J.sum() / ref.sum())
    return out


class _TrueStateFeedback:
    """A state feedback fed the true state (``uses_true_state``): the full-information yardstick of an env
    that observes sensors, when no estimator is available."""

    uses_true_state = True

    def __init__(self, controller: Any) -> None:
        self.controller = controller

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        return self.controller.predict(observation, state, episode_start, deterministic)


def reference_controller(env_kwargs: dict[str, Any] | None = None) -> tuple[str, Any]:
    """The yardstick of a learned policy on ``env_kwargs``: ``(name, controller)``.

    The LQR on the env's nominal model (gain-scheduled when the flow speed is drawn per
    episode) when the state is observed; otherwise the LQG (a Kalman filter on the same model,
    :class:`agents.controllers.lqg.LQGController`; scheduled, :class:`~agents.controllers.lqg.ScheduledLQGController`,
    when the flow speed is drawn per episode), or, if that module is missing, the LQR fed the
    true state (``"LQR (true state)"``, a full-information bound no estimator reaches).
    """
    from agents.controllers import LQRController, ScheduledLQRController
    from flutter_env.plant.config import EnvConfig

    kwargs = dict(env_kwargs or {})
    config = EnvConfig(**kwargs)
    if config.observation == "state":
        lqr: Any = ScheduledLQRController.from_env(config) if config.sampled else LQRController.from_env(config)
        return "LQR", lqr
    import importlib.util

    if importlib.util.find_spec("agents.controllers.lqg") is not None:
        from agents.controllers.lqg import LQGController, ScheduledLQGController

        if config.sampled:
            return "scheduled LQG", ScheduledLQGController.from_env(config)
        return "LQG", LQGController.from_env(config)
    if config.sampled or config.observe_flow_speed:
        raise InvalidParameterError("the true-state LQR yardstick needs a fixed, unobserved flow speed")
    state_kwargs = {k: v for k, v in kwargs.items() if k not in ("observation", "sensors", "obs_noise")}
    return "LQR (true state)", _TrueStateFeedback(LQRController.from_env(EnvConfig(**state_kwargs)))


def evaluate_against_lqr(
    policy: Any, env_kwargs: dict[str, Any] | None = None, *, episodes: int = 50, seed: int = TEST_SEED
) -> dict[str, Any]:
    """A policy and its yardstick (:func:`reference_controller`: the LQR, or the LQG for sensor observations)
    on the same matched episodes (seeds ``seed + i``) of ``env_kwargs``.

    Returns both metric sets (the yardstick's under ``"lqr"``, whichever it is, and its name under
    ``"reference"``), the mean of the per-episode cost ratios (``cost_ratio``) and the ratio of
    the total costs (``total_cost_ratio``, ``sum J / sum J_ref``).
    """
    kwargs = dict(env_kwargs or {})
    name, reference = reference_controller(kwargs)
    ref = rollout(reference, episodes=episodes, seed=seed, env_kwargs=kwargs)
    mine = rollout(policy, episodes=episodes, seed=seed, env_kwargs=kwargs)
    m_pol = episode_metrics(mine, ref.cost)
    return {
        "episodes": episodes,
        "test_seed": seed,
        "env_kwargs": kwargs,
        "reference": name,
        "policy": m_pol,
        "lqr": episode_metrics(ref, ref.cost),
        "cost_ratio": m_pol["cost_ratio_vs_lqr"],
        "total_cost_ratio": m_pol["total_cost_ratio"],
        "episode_cost_ratios": (mine.cost / ref.cost).tolist(),
        "all_stabilized": bool(m_pol["stabilized_rate"] == 1.0),
    }
