"""``TwoPlateWing-v0``: active flutter suppression of the Langthjem-Sugiyama two-plate wing.

The environment is a batch of one wing (:class:`flutter_env.plant.batch.WingBatch`), stepped by the
functions that also step the vector environment (:mod:`flutter_env.plant.step`); its settings are
:class:`flutter_env.plant.config.EnvConfig`.
"""

from __future__ import annotations

import inspect
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike

from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.plant.batch import WingBatch, check_actions
from flutter_env.plant.config import EnvConfig, arguments_table, keywords
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.plant.starts import EPISODE_CHUNK, draw_block, episode_starts

__all__ = ["TwoPlateWingEnv", "check_keywords", "check_options"]

#: Per-episode choices of ``reset(options=...)``.
RESET_OPTIONS = ("state", "flow_speed", "params")


def check_options(options: dict[str, Any] | None, allowed: tuple[str, ...] = RESET_OPTIONS) -> dict[str, Any]:
    """A copy of ``reset``'s ``options``; an unknown option is an ``InvalidParameterError`` naming the allowed ones."""
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise InvalidParameterError(f"unknown reset option(s) {unknown}; allowed: {list(allowed)}")
    return opts


def check_keywords(kwargs: dict[str, Any], owner: str, extra: tuple[str, ...] = ()) -> None:
    """An unknown keyword is a ``TypeError`` naming it and the known ones."""
    unknown = sorted(set(kwargs) - set(keywords()) - set(extra))
    if unknown:
        raise ParameterTypeError(f"{owner} got unknown keyword(s) {unknown}; known: {', '.join(keywords() + extra)}")


class TwoPlateWingEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Suppress flutter of the two-plate wing of Langthjem & Sugiyama (2011) with joint torques.

    ## Description

    Two rigid plates joined by bending springs (``phi1``, ``phi2``) and torsion
    springs (``theta1``, ``theta2``) in an air flow of nondimensional speed ``u``,
    with lift proportional to the angle of attack (eqs. 1-3 of the paper). The
    linear equations of motion, eq. (16), with actuator torques ``tau`` on the
    generalized coordinates and a vertical gust ``w``,

    .. math:: M q'' + C(u) q' + K(u^2) q = B_\tau \tau + b_w(u) w,

    are written in first-order form (eq. 21), ``x = [q, q']``, and stepped with
    their *exact* zero-order-hold discretization over ``dt`` (torques and gust held
    over a step): ``x[k+1] = Ad x[k] + Bd tau[k] + Gd w[k]``. Above the flutter
    speed (``u_f = 0.1518`` for the ``fig2`` preset; ``flutter-env analyze``) the
    open loop is unstable: the lower bending mode grows until the structure fails.
    All quantities are nondimensional (eq. 15; time ``tau = omega0 t``).

    Options make the plant realistic, each off by default: sensors instead of the
    state (``observation="sensors"``: accelerometers, strain gauges, rate gyros, with
    noise), actuator dynamics (``actuator``: first-order lag, rate limit, delay), the
    physically signed lift law (``aero="quasi-steady"``), per-episode wing parameters
    (``uncertainty``), an air-data error (``flow_speed_bias``) and actuator ``faults``.
    The step is :mod:`flutter_env.plant.step`; :meth:`linear_model` is the plant a
    controller designs on.

    ## Action Space

    ``Box(-1, 1, (n,), float32)`` with ``n = len(actuated)``; the commanded torques
    are ``tau_cmd = max_torque * clip(action, -1, 1)``. Without actuator dynamics
    they are the applied torques. A wrongly shaped or non-finite action raises
    ``ValueError``.

    | Index | Action                                     | Min | Max |
    |-------|--------------------------------------------|-----|-----|
    | j     | torque on ``actuated[j]`` / ``max_torque`` | -1  | 1   |

    ## Observation Space

    ``Box(float32)``: the observed channels, then the applied torques (with
    ``observe_actuator``), then ``u`` (with ``observe_flow_speed``, biased by
    ``flow_speed_bias``), plus Gaussian noise of standard deviation ``obs_noise``
    per channel:

    | ``observation`` | Channels                                                     | Bounds    |
    |-----------------|--------------------------------------------------------------|-----------|
    | ``"state"``     | ``phi1, phi2, theta1, theta2`` (rad), their rates d/dtau     | +-100     |
    |                 | (then the 4 lag states with ``aero="unsteady"``)             |           |
    | ``"angles"``    | ``phi1, phi2, theta1, theta2`` (rad)                         | +-100     |
    | ``"sensors"``   | one per sensor of ``sensors`` (``flutter_env.plant.sensors``) | +-100     |
    | (last)          | ``u`` (if observed)                                          | its range |

    Accelerometers are read at the end of a step, while that step's torque and
    gust are still held, so their readings include both; the observation the
    controller sees before choosing an action never depends on that action. The
    angles stay within ``+-angle_limit`` on every step but the last of a
    terminated episode. Observations are clipped to the box, which binds only
    after the structure has failed; ``info["state"]`` is the exact state.

    ## Rewards

    .. math:: r_k = -dt\,(x_k^T Q x_k + \tau_k^T R \tau_k)

    with ``x_k`` the (true, noise-free) structural state at the start of the step
    and ``tau_k`` the *commanded* torques, so that a discrete LQR with weights
    ``Q dt, R dt`` on the environment's own discretization (:meth:`linear_model`,
    the actuator and delay states included) is exactly optimal. ``info`` carries
    ``state_cost = dt x_k' Q x_k`` and ``control_cost = dt tau_k' R tau_k``, the
    float64 ``state`` after the step, the applied ``torque`` (at the end of the
    step), the ``flow_speed`` and the ``gust`` velocity of the step; with an
    actuator model also ``torque_command``; with a bias ``observed_flow_speed``; with
    faults ``fault`` (``actuator``, ``kind``, ``time``, ``active``).

    ## Starting State

    Angles ``~ N(0, s^2)`` independently with ``s = init_scale`` (or drawn
    log-uniformly from an ``init_scale`` range per episode), rates, actuator and
    delay states (and the lag states of ``aero="unsteady"``: the wake at rest) zero;
    the flow speed is ``flow_speed`` or drawn uniformly from
    ``(low, high)``; a 1-cosine gust's random parameters, a Dryden gust's stationary
    initial state, the wing's parameters (``uncertainty``, in ``info["params"]``), the
    air-data error and the fault time are drawn too.
    ``reset(options={"state": x0, "flow_speed": u, "params": wing})`` sets them
    exactly for one episode (an observed speed must lie in the observed range).

    ## Episode End

    - **Termination**: an angle exceeds ``angle_limit`` in magnitude (the structure
      has failed) or the state is not finite.
    - **Truncation**: by the ``TimeLimit`` wrapper of ``gymnasium.make``, after
      ``max_episode_steps = 1000`` steps (the registered value: T = 100 at ``dt`` 0.1), or by the
      environment itself after ``round(episode_length / dt)`` steps when ``episode_length`` is
      given (whichever comes first), so that the length asked for is the one run.

    ## Arguments

    {arguments}

    An unknown keyword is a ``TypeError``; a bad value a ``ValueError`` naming it.

    .. code-block:: python

        import gymnasium as gym
        import flutter_env  # registers the id (or use "flutter_env:TwoPlateWing-v0")

        env = gym.make("TwoPlateWing-v0", flow_speed=(0.2, 0.6), max_torque=0.3)
        env = gym.make("TwoPlateWing-v0", observation="sensors", obs_noise=0.01,
                       actuator={"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1})
        envs = gym.make_vec("TwoPlateWing-v0", num_envs=64, vectorization_mode="vector_entry_point")

    ## Version History

    - v0: initial version; sensors, actuator dynamics, the quasi-steady and the unsteady lift law,
      uncertainty, air-data bias and faults added as options (the defaults unchanged).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, **kwargs: Any) -> None:
        check_keywords(kwargs, "TwoPlateWingEnv")
        self.config = cfg = EnvConfig(**kwargs)
        self.kernel = Kernel(cfg)
        self.render_mode = cfg.render_mode
        n = cfg.n_act
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        low, high = cfg.observation_bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.max_episode_steps = cfg.max_episode_steps()
        # the env truncates itself only after an episode_length (the TimeLimit of gymnasium.make may end sooner)
        self._limit = self.max_episode_steps if cfg.episode_length is not None else None
        self._action_shape = (n,)
        self._renderer: Any = None
        self._batch = WingBatch(self.kernel, 1)
        self._started = False
        self._starts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._n_episodes = 0
        self._done = False
        L = self.kernel.layout
        self._y_x, self._z_w, self._p = L.y_x, L.z_w, cfg.n_channels
        self._extra_info = (
            cfg.observation == "sensors" or L.pipeline or cfg.flow_speed_bias is not None or bool(cfg.faults)
        )

    # ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        cfg = self.config
        opts = check_options(options)
        if seed is not None or self._starts is None:
            self._n_episodes = 0
        e = self._n_episodes % EPISODE_CHUNK
        if e == 0:
            self._starts = draw_block(cfg, self.np_random)
        assert self._starts is not None
        U, Zn, keys = self._starts
        start = episode_starts(cfg, U[e : e + 1], Zn[e : e + 1], keys[e : e + 1])
        self._n_episodes += 1
        batch = self._batch
        obs, started = batch.start(np.zeros(1, dtype=np.intp), start, [opts])
        self._started = True
        self._done = False
        info: dict[str, Any] = {"state": started["x0"][0].copy(), "flow_speed": float(batch.u[0])}
        if cfg.flow_speed_bias is not None:
            info["observed_flow_speed"] = float(batch.u_obs[0])
        if cfg.uncertainty or "params" in opts:
            info["params"] = batch.params[0]
        if cfg.faults:
            info["fault"] = self._fault_info(False)
        if self.render_mode == "human":
            self.render()
        return obs[0], info

    def _fault_info(self, active: bool) -> dict[str, Any]:
        f = self.config.faults[0]
        return {"actuator": f.actuator, "kind": f.kind, "time": float(self._batch.fault_time[0]), "active": active}

    def step(self, action: ArrayLike) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        A = check_actions(action, self._action_shape)[None]
        if self._done:
            logger.warn("step() called after the episode terminated; call reset() first")
        batch = self._batch
        out = batch.step(A)
        state_cost, control_cost = float(out.cost[0, 0]), float(out.cost[1, 0])
        terminated = bool(out.terminated[0])
        y = out.Y[:, 0]
        info = {
            "state_cost": state_cost,
            "control_cost": control_cost,
            "state": y[self._y_x],
            "torque": out.torque[:, 0],
            "flow_speed": float(batch.u[0]),
            "gust": float(batch.plant.Z[self._z_w, 0]),
        }
        steps = int(batch.wings[0]["steps"])
        if self._extra_info:
            cfg = self.config
            if cfg.observation == "sensors":
                info["sensors"] = y[: self._p]
            if self.kernel.layout.pipeline:
                info["torque_command"] = out.cmd[:, 0]
            if cfg.flow_speed_bias is not None:
                info["observed_flow_speed"] = float(batch.u_obs[0])
            if cfg.faults:
                info["fault"] = self._fault_info(steps - 1 >= int(batch.wings[0]["fault_step"]))
        self._done = self._done or terminated
        truncated = self._limit is not None and steps >= self._limit
        if self.render_mode == "human":
            self.render()
        return out.obs[0], -(state_cost + control_cost), terminated, truncated, info

    # ------------------------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """The current (noise-free) state ``[phi1, phi2, theta1, theta2, rates]`` (then the lag states with
        ``aero="unsteady"``), float64."""
        if not self._started:
            raise ResetNeeded("call reset() first")
        return self._batch.states[0].copy()

    @property
    def flow_speed(self) -> float:
        """The (true) flow speed of the current episode."""
        return float(self._batch.u[0])

    @property
    def params(self) -> Any:
        """The (true) wing of the current episode."""
        return self._batch.params[0]

    @property
    def time(self) -> float:
        """Nondimensional time since the reset."""
        return int(self._batch.wings["steps"][0]) * self.config.dt

    def linear_model(self, *, true: bool = False, flow_speed: float | None = None) -> LinearModel:
        """The linear plant a controller designs on (:class:`~flutter_env.plant.linear.LinearModel`).

        The *nominal* wing at the current flow speed (or ``flow_speed``), built by the same
        function that builds the matrix ``step`` applies. ``true=True`` gives the current
        episode's drawn wing instead: for analysis only; a controller must not use it.
        """
        cfg = self.config
        if flow_speed is None:
            if cfg.sampled and not self._started:
                raise ResetNeeded("the flow speed is drawn per episode: call reset() first, or give flow_speed=")
            flow_speed = self.flow_speed
        params = None
        if true:
            if not self._started:
                raise ResetNeeded("the true wing is drawn per episode: call reset() first")
            params = self._batch.params[0]
        return self.kernel.linear_model(flow_speed, params)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make()")
            return None
        if self._renderer is None:
            from flutter_env.rendering import WingRenderer

            cfg = self.config
            self._renderer = WingRenderer(cfg.params, cfg.actuated, cfg.max_torque)
        state = self._batch.states[0].copy()
        if self.render_mode == "rgb_array":
            return self._renderer.rgb_array(state, self.flow_speed, self.time, self._torque())
        self._renderer.human(state, self.flow_speed, self.time, self._torque(), self.metadata["render_fps"])
        return None

    def _torque(self) -> np.ndarray | None:
        """The last step's applied torque (``None`` before the first step of an episode)."""
        return self._batch.out.torque[:, 0].copy() if self._started and self._batch.wings["steps"][0] > 0 else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # figures are not picklable; a new one is made on demand
        return state


def _signature() -> inspect.Signature:
    from dataclasses import fields

    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default) for f in fields(EnvConfig)]
    return inspect.Signature(params)


# The keywords' documentation and signature come from EnvConfig, declared once.
TwoPlateWingEnv.__doc__ = (TwoPlateWingEnv.__doc__ or "").replace(
    "{arguments}", arguments_table().replace("\n", "\n    ")
)
TwoPlateWingEnv.__init__.__signature__ = _signature()  # type: ignore[attr-defined]
