"""The history input: the last ``k`` readings and the last ``m`` own actions as the policy's observation.

A policy of the current accelerometer readings cannot estimate the state; a policy of a
finite history of readings and of its own commands can (the plant is observable, and a
linear function of ``n`` past inputs and outputs reproduces an ``n``-th order linear
controller, a Kalman filter and its state feedback included: the ARX form). The config key
``history: {readings: k, actions: m}`` gives every learned algorithm this input
(:class:`~agents.learning.vec_env.VecHistory` for Stable-Baselines3's vector envs, :class:`HistoryVectorEnv` for the
native :class:`~flutter_env.vector_env.TwoPlateWingVectorEnv` with its next-step autoreset,
:class:`History` for a controller that keeps its own, as
:class:`~agents.learning.policy_io.LearnedPolicy` does when it acts).

Layout of the history observation (``d`` observation channels, ``n`` actions)::

    [y_k, y_{k-1}, ..., y_{k-k+1},  a_{k-1}, a_{k-2}, ..., a_{k-m}  (, t)]
     `---- k readings, d each ---'  `------ m actions, n each -----'

With ``clock: true`` the last entry ``t`` is the number of steps since the episode's first reading
(0 with it, 1 with the next): the memory's own count, restarted with each episode, for a policy whose
gain depends on the time in the episode (:mod:`agents.learning.schedule`'s ``time``).

entry ``j`` of the readings block (``j = 0..k-1``) is the reading of ``j`` steps ago, entry
``j`` of the actions block (``j = 0..m-1``) the action taken ``j + 1`` steps ago (clipped to
the action box: what the env applied). At the start of an episode everything before its first
reading is zero: the readings of the times before the start and the actions never taken (a
linear controller at rest before the episode, which is how the LQG's filter starts, from the
prior mean 0).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flutter_env.errors import InvalidParameterError

__all__ = ["History", "HistorySpec", "HistoryVectorEnv", "history_space"]

#: The longest history accepted (readings or actions).
MAX_LENGTH = 256


@dataclass(frozen=True)
class HistorySpec:
    """How much history the policy sees: ``readings`` (>= 1, the current one included) and ``actions`` (>= 0);
    ``clock``: the steps since the episode started as a last entry."""

    readings: int
    actions: int = 0
    clock: bool = False

    def __post_init__(self) -> None:
        for name, value, low in (("readings", self.readings, 1), ("actions", self.actions, 0)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= MAX_LENGTH:
                raise InvalidParameterError(f"history {name} must be an integer in {low}..{MAX_LENGTH}, got {value!r}")
        if not isinstance(self.clock, bool):
            raise InvalidParameterError(f"history clock must be true or false, got {self.clock!r}")

    @classmethod
    def parse(cls, value: Any) -> HistorySpec | None:
        """The config's ``history`` (``None``, a mapping ``{readings, actions}`` or a spec); errors name the key."""
        if value is None or isinstance(value, HistorySpec):
            return value
        if not isinstance(value, Mapping):
            raise InvalidParameterError(f"history must be a mapping {{readings: k, actions: m}}, got {value!r}")
        unknown = sorted(set(value) - {"readings", "actions", "clock"})
        if unknown:
            raise InvalidParameterError(
                f"history: unknown key(s) {unknown}; allowed are ['readings', 'actions', 'clock']"
            )
        if "readings" not in value:
            raise InvalidParameterError("history needs 'readings' (the number of readings, >= 1)")
        return cls(value["readings"], value.get("actions", 0), value.get("clock", False))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"readings": int(self.readings), "actions": int(self.actions)}
        if self.clock:
            out["clock"] = True
        return out

    def size(self, obs_dim: int, n_act: int) -> int:
        """Length of the history observation."""
        return self.readings * obs_dim + self.actions * n_act + int(self.clock)

    def clock_index(self, obs_dim: int, n_act: int) -> int:
        """The entry holding the steps since the episode started (the last; needs ``clock``)."""
        if not self.clock:
            raise InvalidParameterError("the history has no clock (history: {readings, actions, clock: true})")
        return self.size(obs_dim, n_act) - 1

    def reading_indices(self, obs_dim: int, channel: int) -> list[int]:
        """The entries holding observation channel ``channel`` (of every reading, the newest first)."""
        return [j * obs_dim + channel for j in range(self.readings)]

    def action_indices(self, obs_dim: int, n_act: int) -> list[int]:
        """The entries holding the policy's own past actions."""
        start = self.readings * obs_dim
        return list(range(start, start + self.actions * n_act))


def history_space(spec: HistorySpec, observation_space: spaces.Space, action_space: spaces.Space) -> spaces.Box:
    """The observation space of the history: the readings' bounds ``readings`` times, the action box ``actions``
    times."""
    if not isinstance(observation_space, spaces.Box) or not isinstance(action_space, spaces.Box):
        raise InvalidParameterError("the history input needs Box observation and action spaces")
    lows = [observation_space.low.ravel()] * spec.readings + [action_space.low.ravel()] * spec.actions
    highs = [observation_space.high.ravel()] * spec.readings + [action_space.high.ravel()] * spec.actions
    if spec.clock:
        lows, highs = [*lows, np.zeros(1)], [*highs, np.full(1, np.inf)]
    dtype = observation_space.dtype
    return spaces.Box(np.concatenate(lows).astype(dtype), np.concatenate(highs).astype(dtype), dtype=dtype)  # type: ignore[arg-type]


class History:
    """The history observations of ``n`` rows (episodes), kept in one array (float32).

    Per step: :meth:`act` with the actions taken, then :meth:`observe` with the readings that
    followed (and, with ``clock``, one more step counted); :meth:`start` begins rows' episodes (zeros,
    then their first reading, at step 0). :attr:`features` is the (n, size) history observation (the
    module docstring's layout).
    """

    def __init__(self, spec: HistorySpec, n: int, obs_dim: int, n_act: int, low: Any = -1.0, high: Any = 1.0) -> None:
        self.spec, self.n, self.obs_dim, self.n_act = spec, int(n), int(obs_dim), int(n_act)
        self.low = np.broadcast_to(np.asarray(low, dtype=np.float32), (self.n_act,))
        self.high = np.broadcast_to(np.asarray(high, dtype=np.float32), (self.n_act,))
        self.features = np.zeros((self.n, spec.size(obs_dim, n_act)), dtype=np.float32)
        self._split = spec.readings * self.obs_dim
        self._end = self._split + spec.actions * self.n_act  # (the clock follows, if any)

    def _rows(self, rows: Any) -> Any:
        if rows is None:
            return slice(None)
        mask = np.asarray(rows)
        if mask.dtype == bool and mask.shape != (self.n,):
            raise InvalidParameterError(f"rows must be a boolean mask of shape ({self.n},), got {mask.shape}")
        return mask

    def start(self, obs: np.ndarray, rows: Any = None) -> None:
        """Start the episodes of ``rows`` (a boolean mask; ``None``: all) with their first readings ``obs`` (n, d)."""
        sel = self._rows(rows)
        obs = self._check(obs, self.obs_dim, "obs")
        self.features[sel] = 0.0
        self.features[sel, : self.obs_dim] = obs[sel]

    def act(self, actions: np.ndarray) -> None:
        """Record the actions (n, n_act) taken now (clipped to the action box): the newest past action."""
        if not self.spec.actions:
            return
        a = np.clip(self._check(actions, self.n_act, "actions"), self.low, self.high)
        block = self.features[:, self._split : self._end]
        block[:, self.n_act :] = block[:, : -self.n_act].copy()
        block[:, : self.n_act] = a

    def observe(self, obs: np.ndarray) -> None:
        """Record the readings (n, d) that followed: the newest reading."""
        obs = self._check(obs, self.obs_dim, "obs")
        block = self.features[:, : self._split]
        if self.spec.readings > 1:
            block[:, self.obs_dim :] = block[:, : -self.obs_dim].copy()
        block[:, : self.obs_dim] = obs
        if self.spec.clock:
            self.features[:, -1] += 1.0

    def _check(self, x: np.ndarray, width: int, name: str) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        if x.shape != (self.n, width):
            raise InvalidParameterError(f"{name} must have shape ({self.n}, {width}), got {x.shape}")
        return x


class HistoryVectorEnv(gym.vector.VectorWrapper):
    """The history observation over the native vector env (or any Gymnasium vector env with next-step autoreset:
    the step after a row's episode ended returns its reset observation, which starts its history afresh)."""

    def __init__(self, env: gym.vector.VectorEnv, spec: HistorySpec | Mapping[str, int]) -> None:
        super().__init__(env)
        parsed = HistorySpec.parse(spec)
        assert parsed is not None
        self.history_spec = parsed
        mode = env.metadata.get("autoreset_mode")
        if mode is not None and getattr(mode, "value", mode) != "NextStep":
            raise InvalidParameterError(f"HistoryVectorEnv needs autoreset_mode NEXT_STEP, the env has {mode}")
        box = env.single_action_space
        self.single_observation_space = history_space(parsed, env.single_observation_space, box)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)
        self.history = History(
            parsed,
            env.num_envs,
            int(np.prod(env.single_observation_space.shape)),
            int(np.prod(box.shape)),
            box.low,
            box.high,
        )
        self._restarting = np.zeros(env.num_envs, dtype=bool)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        mask = None if not options or "reset_mask" not in options else np.asarray(options["reset_mask"], dtype=bool)
        self.history.start(np.asarray(obs, dtype=np.float32), mask)
        if mask is None:
            self._restarting[:] = False
        else:
            self._restarting[mask] = False
        return self.history.features.copy(), info

    def step(self, actions: Any) -> tuple[np.ndarray, Any, Any, Any, dict[str, Any]]:
        self.history.act(np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1))
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        obs = np.asarray(obs, dtype=np.float32)
        restarted = self._restarting.copy()
        self.history.observe(obs)
        if restarted.any():
            self.history.start(obs, restarted)
        self._restarting = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        return self.history.features.copy(), rewards, terminated, truncated, info
