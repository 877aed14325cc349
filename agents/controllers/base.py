"""What every controller shares: the env's configuration behind any wrapper, state feedback, zero torque.

:class:`ActuatorStates` carries the actuator states of the plant's state ``z`` (the lag's applied
torques, held inputs, the delayed commands: :mod:`flutter_env.plant.linear`) that a state
observation leaves out: they are a known function of the commands the controller sent, through the
env's actuator path (:mod:`flutter_env.plant.actuators`: delay line, rate limit, exact lag), so a
state feedback that keeps them sees the whole ``z``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agents.types import FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.model import N_STATE
from flutter_env.plant.batch import CommandPath
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel

__all__ = ["ActuatorStates", "OpenLoop", "StateFeedback", "env_config", "episode_starts"]


def env_config(env: Any) -> EnvConfig:
    """The :class:`~flutter_env.plant.config.EnvConfig` behind a Gymnasium env, vector env or SB3 VecEnv
    (or the configuration itself)."""
    if isinstance(env, EnvConfig):
        return env
    for candidate in (env, getattr(env, "unwrapped", None)):
        config = getattr(candidate, "config", None)
        if isinstance(config, EnvConfig):
            return config
    if hasattr(env, "get_attr"):  # a Stable-Baselines3 VecEnv
        config = env.get_attr("config", indices=[0])[0]
        if isinstance(config, EnvConfig):
            return config
    raise InvalidParameterError(f"env must be a TwoPlateWing-v0 environment (or a wrapper of one), got {env!r}")


def episode_starts(episode_start: Any, k: int) -> np.ndarray:
    """``episode_start`` (None, a bool or a (k,) bool array, as SB3 passes it) as a (k,) bool array."""
    if episode_start is None:
        return np.zeros(k, dtype=bool)
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.size == 1:
        return np.full(k, bool(starts[0]))
    if starts.shape != (k,):
        raise InvalidParameterError(f"episode_start must be None, a bool or ({k},) bools, got shape {starts.shape}")
    return starts


class ActuatorStates:
    """The actuator part of ``z`` for each observation row, computed from the commands sent.

    Built from the env's linear model (``model``, whose state names say which actuator states ``z`` has)
    and its configuration: per row the lag's applied torques ``tau`` (advanced with the model's own
    exact lag rows, ``tau+ = A_tt tau + B_tv v``), the input ``v`` held over the last step (where
    ``z`` has it), the ``d`` commands not yet applied (newest first), and the rate limiter's last output,
    which is not in ``z``: ``v_k`` is the command of ``d`` steps before, moved by at most
    ``rate_limit dt`` from it, exactly as the env's actuator path. The commands are the env's,
    ``max_torque * clip(action, -1, 1)`` of the float32 actions sent. All zero at an episode's start,
    as the env's. A fault (unknown to the controller) or a held gust (not a function of the commands)
    cannot be computed: :class:`~flutter_env.errors.ControlDesignError`.

    Attributes
    ----------
    names:
        The names of the states computed (``model.state_names[8:]``).
    values:
        (k, len(names)) their current values, one row per observation row (``None`` before the first step).
    """

    def __init__(self, model: LinearModel, config: EnvConfig) -> None:
        if config.faults:
            raise ControlDesignError(
                "the actuator states cannot be computed from the commands under an actuator fault (its time "
                "and kind are unknown to the controller): use LQGController"
            )
        names = tuple(model.state_names[N_STATE:])
        if "held_w" in names:
            raise ControlDesignError("the held gust state is not a function of the commands: use LQGController")
        n, d = config.n_act, config.delay
        self.names = names
        self.n, self.delay = n, d
        self.lag = bool(config.lag)
        self.held_v = any(x.startswith("held_v_") for x in names)
        self._kernel = Kernel(config)
        Ad, Bd = model.discrete.Ad, model.discrete.Bd
        t = slice(N_STATE, N_STATE + n)
        oldest = len(model.state_names) - n
        self._A_tt = np.ascontiguousarray(Ad[t, t]) if self.lag else np.zeros((0, 0))
        self._B_tv = (np.ascontiguousarray(Ad[t, oldest:] if d else Bd[t])) if self.lag else np.zeros((0, 0))
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        idx = np.arange(N_STATE, len(model.state_names))
        self._A = np.ascontiguousarray(Ad[np.ix_(idx, idx)])
        self._B = np.ascontiguousarray(Bd[idx])
        self.values: FloatArray | None = None
        self._path: CommandPath | None = None

    def linear(self) -> tuple[FloatArray, FloatArray]:
        """``(A_s, B_s)``: ``s+ = A_s s + B_s tau_cmd`` of the model's actuator rows (exact while the rate limit
        does not bind): the linear part of :meth:`advance`."""
        return self._A, self._B

    def rows(self, k: int, episode_start: Any = None) -> FloatArray:
        """(k, len(names)) the current actuator states of ``k`` rows; rows starting an episode (and a new
        batch size) at zero."""
        starts = episode_starts(episode_start, k)
        if self.values is None or self.values.shape[0] != k:
            self.values = np.zeros((k, len(self.names)))
            self._path = CommandPath(self._kernel, k)
        elif starts.any():
            self.values[starts] = 0.0
            assert self._path is not None
            self._path.restart(starts)
        return self.values

    def advance(self, action: ArrayLike) -> None:
        """One step of every row with the (k, n) actions sent (normalized, as the env receives them): the
        inputs ``v`` and the delay line from the plant's own command path
        (:class:`~flutter_env.plant.batch.CommandPath`), the lag by the model's rows."""
        if self.values is None:
            raise InvalidParameterError("ActuatorStates.advance before rows(): no row has started")
        assert self._path is not None
        vals = self.values
        k = vals.shape[0]
        _, v = self._path.step(np.asarray(action, dtype=np.float32).reshape(k, self.n))
        nt, nh = self.n * self.lag, self.n * self.held_v
        vals[:, nt + nh :] = self._path.pending()
        if self.lag:
            vals[:, :nt] = vals[:, :nt] @ self._A_tt.T + v @ self._B_tv.T
        if self.held_v:
            vals[:, nt : nt + nh] = v

    def reset(self) -> None:
        """Every row back to zero (at the next :meth:`rows`)."""
        self.values = None
        self._path = None


class StateFeedback:
    """``tau = -K(u) x`` from observations of the state, as normalized actions (the SB3 predictor protocol).

    Subclasses give :meth:`gain`; the torque is computed from the observation only, so
    measurement noise reaches it as it reaches a learned policy. With ``actuator`` (an
    :class:`ActuatorStates`) the state is ``z = [x, s]``: the structural state ``x`` observed, the
    actuator states ``s`` computed from the commands sent (one row per observation row; a row restarts
    at ``episode_start`` and at :meth:`reset`).
    """

    def __init__(self, config: EnvConfig, actuator: ActuatorStates | None = None) -> None:
        if config.observation != "state":
            raise InvalidParameterError(
                f"state feedback needs observation='state', the env observes {config.observation!r}: use "
                "LQGController (a Kalman filter) for other observations"
            )
        self.config = config
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        self.dt = config.dt
        self.actuated = config.actuated
        self._obs_dim = config.obs_dim
        self.actuator = actuator

    def gain(self, u: float | None = None) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def gains(self, obs: FloatArray) -> FloatArray:
        """The gain for each observation (one gain for all unless scheduled)."""
        return self.gain()

    def states(self, observation: ArrayLike) -> FloatArray:
        obs = np.asarray(observation, dtype=float)
        if obs.shape[-1:] != (self._obs_dim,) or obs.ndim not in (1, 2):
            raise InvalidParameterError(
                f"observation must have shape ({self._obs_dim},) or (n_envs, {self._obs_dim}), got {obs.shape}"
            )
        return obs

    def torque(self, observation: ArrayLike) -> FloatArray:
        """Torques ``-K x`` (unsaturated) for one observation or a batch."""
        obs = self.states(observation)
        K = self.gains(obs)
        if self.actuator is not None:  # z = [x, the actuator states of the commands sent]
            X = obs.reshape(-1, self._obs_dim)
            s = self.actuator.rows(X.shape[0]) if self.actuator.values is None else self.actuator.values
            x = np.hstack([X[:, :N_STATE], s]).reshape(*obs.shape[:-1], -1)
        else:
            x = obs[..., : K.shape[-1]]
        if K.ndim == 3:  # one gain per observation (scheduled)
            return -np.einsum("nij,nj->ni", K, x)
        return -(x @ K.T)

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions ``clip(-K z / max_torque, -1, 1)`` (float32), and ``state`` unchanged."""
        if self.actuator is not None:
            obs = self.states(observation)
            self.actuator.rows(obs.reshape(-1, self._obs_dim).shape[0], episode_start)
        action = np.clip(self.torque(observation) / self.max_torque, -1.0, 1.0).astype(np.float32)
        if self.actuator is not None:
            self.actuator.advance(action)
        return action, state

    def reset(self) -> None:
        """The actuator states' rows back to zero (nothing else to reset: the predictor protocol's ``reset``)."""
        if self.actuator is not None:
            self.actuator.reset()

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]


class OpenLoop:
    """Zero torque (the SB3 predictor protocol)."""

    def __init__(self, n_act: int) -> None:
        self.n_act = int(n_act)

    @classmethod
    def from_env(cls, env: Any) -> OpenLoop:
        return cls(env_config(env).n_act)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation)
        return np.zeros((*obs.shape[:-1], self.n_act), dtype=np.float32), state

    def reset(self) -> None:
        """Nothing to reset."""
