"""Native batched ``TwoPlateWing-v0``: N wings stepped by one compiled call.

The same batch of wings as :class:`~flutter_env.env.TwoPlateWingEnv` (:mod:`flutter_env.plant.batch`,
stepped by :mod:`flutter_env.plant.step`), each sub-environment with its own generator seeded like
``seed + i`` for its episode starts (:mod:`flutter_env.plant.starts`); noise and turbulence are a
function of each episode's key and step (:mod:`flutter_env.plant.noise`).
So N single environments seeded ``seed, seed + 1, ...`` and stepped with the same actions
give the same observations, rewards and flags (``tests/test_vector_env.py``).

Autoreset follows Gymnasium's own vector environments (``AutoresetMode.NEXT_STEP``):
the step after an episode ended resets that sub-environment (its action is
ignored; reward 0, both flags ``False``, the info that of the reset).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from flutter_env.env import check_keywords, check_options
from flutter_env.errors import InvalidParameterError
from flutter_env.model import N_STATE
from flutter_env.plant.batch import WingBatch, check_actions
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.plant.noise import KEY_DTYPE
from flutter_env.plant.prefetch import Prefetch
from flutter_env.plant.starts import EPISODE_CHUNK, draw_block, draw_counts, episode_starts
from flutter_env.validate import integer, numbers_only

__all__ = ["TwoPlateWingVectorEnv"]

#: Sub-environments whose next episode (per-episode plants) is built ahead in one batched call.
PREFETCH_BATCH = 512


def _full_states(value: Any, nx: int) -> Any:
    """Reset states of ``[q, q']`` alone (..., 8) with ``nx`` > 8 lag states: padded with zero lag states."""
    if nx == N_STATE or isinstance(value, (str, bytes)):
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return value  # (the check names what is wrong)
    if arr.ndim in (1, 2) and arr.shape[-1] == N_STATE:
        return np.concatenate([arr, np.zeros((*arr.shape[:-1], nx - N_STATE))], axis=-1)
    return value


class TwoPlateWingVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~flutter_env.env.TwoPlateWingEnv` in one numpy batch.

    Takes the same keywords (see that class) plus ``num_envs`` and
    ``max_episode_steps`` (truncation; ``gymnasium.make_vec`` passes the registered 1000).
    ``episode_length``, if given, must agree with ``max_episode_steps``, or the construction
    raises (naming the steps to pass); alone it sets ``max_episode_steps``.

    Reset options: ``state`` ((nx,) or (num_envs, nx); ``nx`` 8, or 12 with the lag states of
    ``aero="unsteady"``, which may also be given 8 numbers, the lag states then zero), ``flow_speed`` (scalar or
    (num_envs,)), ``params`` (a ``WingParams`` or one per sub-environment) and
    ``reset_mask`` ((num_envs,) bool) to reset only some.

    Info entries come with their ``_``-masks as Gymnasium batches them; ``params`` (the episode's
    wing, at a reset or an autoreset) holds ``None`` for the sub-environments that did not start an
    episode, as ``SyncVectorEnv`` fills an object entry.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        N = integer("num_envs", num_envs, low=1)
        if max_episode_steps is not None:
            integer("max_episode_steps", max_episode_steps, low=1)
        if kwargs.get("render_mode") == "human":
            raise InvalidParameterError("the vector env renders 'rgb_array' only (frames of every sub-env)")
        check_keywords(kwargs, "TwoPlateWingVectorEnv", ("num_envs", "max_episode_steps"))
        self.config = cfg = EnvConfig(**kwargs)
        steps = cfg.max_episode_steps(max_episode_steps)
        if max_episode_steps is not None and steps != max_episode_steps:
            raise InvalidParameterError(
                f"episode_length = {cfg.episode_length:g} at dt = {cfg.dt:g} is {steps} steps, "
                f"but max_episode_steps = {max_episode_steps}; give one of the two (gymnasium.make_vec passes the "
                f"registered max_episode_steps = 1000 unless given: pass max_episode_steps={steps} with it)"
            )
        self.kernel = kernel = Kernel(cfg)
        self.num_envs = N
        self.max_episode_steps = int(steps)
        self.render_mode = cfg.render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (cfg.n_act,), np.float32)
        self.action_space = batch_space(self.single_action_space, N)
        self.single_observation_space = spaces.Box(kernel.low, kernel.high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, N)
        self._batch = WingBatch(kernel, N)
        self._autoreset = np.zeros(N, dtype=bool)
        self._gens: list[np.random.Generator] | None = None
        self._started = False
        n_unif, n_norm = draw_counts(cfg)
        self._U = np.zeros((N, EPISODE_CHUNK, n_unif))
        self._Zn = np.zeros((N, EPISODE_CHUNK, n_norm))
        self._K = np.zeros((N, EPISODE_CHUNK), dtype=KEY_DTYPE)  # the episodes' noise keys
        self._n_episodes = np.zeros(N, dtype=np.int64)
        self._obs = np.zeros((N, cfg.obs_dim), dtype=np.float32)  # the last observations
        # per-episode plants: the next episodes' starts and matrices, built ahead in batches of this size
        self._prefetch = Prefetch(kernel, N) if kernel.per_episode_matrix else None
        self._prefetch_batch = max(1, min(N, PREFETCH_BATCH))
        self._renderers: list[Any] = []

    # ------------------------------------------------------------------------------------------
    @property
    def np_random(self) -> np.random.Generator:  # type: ignore[override]
        """The generator of sub-environment 0 (each sub-environment has its own)."""
        if self._gens is None:
            self._seed(None)
        assert self._gens is not None
        return self._gens[0]

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        if self._gens is None:
            self._seed(None)
        assert self._gens is not None
        self._gens[0] = value

    def _seed(self, seed: int | Sequence[int | None] | None, mask: NDArray[np.bool_] | None = None) -> None:
        """New generators for the sub-environments of ``mask`` (all by default), seeded ``seed + i`` as
        ``SyncVectorEnv`` seeds them (or one seed each)."""
        N = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * N
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(N)]
        else:
            seeds = list(seed)
            if len(seeds) != N:
                raise InvalidParameterError(f"seed must be an int or {N} seeds, got {len(seeds)}")
        if self._gens is None:
            mask = None
        idx = range(N) if mask is None else np.flatnonzero(mask).tolist()
        gens = self._gens if self._gens is not None else [None] * N
        for i in idx:
            gens[i] = seeding.np_random(seeds[i])[0]
        self._gens = gens  # type: ignore[assignment]
        if mask is None or mask[0]:
            self._np_random_seed = seeds[0] if seeds[0] is not None else -1
        self._n_episodes[list(idx)] = 0  # fresh generators: the next start draws a new block
        if self._prefetch is not None:
            self._prefetch.clear(np.asarray(list(idx), dtype=np.intp))

    def _per_env(self, name: str, value: Any, shape: tuple[int, ...]) -> list[Any]:
        if name == "params":
            items = value if isinstance(value, (list, tuple, np.ndarray)) else [value] * self.num_envs
            if len(items) != self.num_envs:
                raise InvalidParameterError(f"options['params'] must be a WingParams or {self.num_envs} of them")
            return list(items)
        numbers_only(f"options[{name!r}]", value, "numeric")
        arr = np.asarray(value, dtype=float)
        if arr.shape == shape:
            return [arr] * self.num_envs
        if arr.shape == (self.num_envs, *shape):
            return list(arr)
        raise InvalidParameterError(
            f"options[{name!r}] must have shape {shape} or {(self.num_envs, *shape)}, got {arr.shape}"
        )

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        opts = check_options(options, ("state", "flow_speed", "params", "reset_mask"))
        N = self.num_envs
        mask = np.ones(N, dtype=bool)
        if "reset_mask" in opts:
            mask = np.asarray(opts.pop("reset_mask"))
            if mask.shape != (N,) or mask.dtype != np.bool_:
                raise InvalidParameterError(f"options['reset_mask'] must be a bool array of shape ({N},)")
            if not self._started and not mask.all():
                raise ResetNeeded("the first reset must reset every sub-environment")
        if seed is not None or self._gens is None:
            self._seed(seed, mask)
        per_env: list[dict[str, Any]] = [{} for _ in range(N)]
        for key, shape in (("state", (self.config.n_x,)), ("flow_speed", ()), ("params", ())):
            if key == "state" and key in opts:  # (8 numbers of [q, q'] with lag states: those start at zero)
                opts[key] = _full_states(opts[key], self.config.n_x)
            if key in opts:
                for d, v in zip(per_env, self._per_env(key, opts[key], shape), strict=True):
                    d[key] = float(v) if key == "flow_speed" else v
        idx = np.flatnonzero(mask)
        started: dict[str, Any] = {}
        if idx.size:
            started = self._reset_envs(idx, per_env)
        self._started = True
        self._autoreset[idx] = False
        B = self._batch
        info = {"state": B.states.copy(), "_state": mask.copy(), "flow_speed": B.u.copy(), "_flow_speed": mask.copy()}
        self._episode_info(info, mask, started)
        return self._obs.copy(), info

    def _episode_info(self, info: dict[str, Any], mask: NDArray[np.bool_], started: dict[str, Any]) -> None:
        """The per-episode entries of a reset's info, as Gymnasium's vector envs batch them."""
        cfg, B = self.config, self._batch
        if cfg.flow_speed_bias is not None:
            info["observed_flow_speed"], info["_observed_flow_speed"] = B.u_obs.copy(), mask.copy()
        if cfg.uncertainty or (
            started and started.get("explicit_params") is not None and started["explicit_params"].any()
        ):
            info["params"] = self._params_info(np.flatnonzero(mask))
            info["_params"] = mask.copy()
        if cfg.faults:
            info["fault"] = self._fault_info(mask)
            info["_fault"] = mask.copy()

    def _params_info(self, idx: NDArray[np.intp]) -> np.ndarray:
        """``info["params"]``: the wings of the sub-environments ``idx`` just started, ``None`` elsewhere."""
        out = np.empty(self.num_envs, dtype=object)  # (None-filled)
        out[idx] = self._batch.params[idx]
        return out

    def _fault_info(self, mask: NDArray[np.bool_], active: NDArray[np.bool_] | None = None) -> dict[str, Any]:
        f, B, N = self.config.faults[0], self._batch, self.num_envs
        active = np.zeros(N, dtype=bool) if active is None else active
        return {
            "actuator": np.array([f.actuator] * N, dtype=object),
            "_actuator": mask.copy(),
            "kind": np.array([f.kind] * N, dtype=object),
            "_kind": mask.copy(),
            "time": B.fault_time.copy(),
            "_time": mask.copy(),
            "active": active,
            "_active": mask.copy(),
        }

    def _reset_envs(self, idx: NDArray[np.intp], options: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """Start new episodes in sub-environments ``idx`` (vectorized but for rare block draws); their first
        observations into :attr:`_obs`."""
        cfg = self.config
        assert self._gens is not None
        n = self._n_episodes[idx]
        e = n % EPISODE_CHUNK
        if not e.all():
            for i in idx[e == 0]:
                self._U[i], self._Zn[i], self._K[i] = draw_block(cfg, self._gens[i])
        pre = self._prefetch
        if pre is None or (options is not None and any(options[i] for i in idx)):
            starts = episode_starts(cfg, self._U[idx, e], self._Zn[idx, e], self._K[idx, e])
            self._n_episodes[idx] += 1
            obs, out = self._batch.start(idx, starts, options)
        else:
            missing = idx[~pre.ready(idx, n)]
            if missing.size:  # not built ahead: now, together with every other stale sub-env
                self._prefetch_ahead(missing)
            starts, built = pre.take(idx)
            self._n_episodes[idx] += 1
            obs, out = self._batch.start(idx, starts, options, built)
            self._prefetch_ahead(np.empty(0, dtype=np.intp))
        self._obs[idx] = obs
        return out

    def _prefetch_ahead(self, needed: NDArray[np.intp]) -> None:
        """Build ahead the next episodes of ``needed`` and, once a batch has gathered, of every sub-env
        whose next start is drawn but not built (a next episode in a block not yet drawn waits for its reset)."""
        pre = self._prefetch
        assert pre is not None
        if needed.size == 0 and pre.taken < self._prefetch_batch:  # (entries used since the last fill)
            return
        n = self._n_episodes
        stale = (pre.episode != n) & (n % EPISODE_CHUNK != 0)
        stale[needed] = True
        rows = np.flatnonzero(stale)
        pre.taken = 0
        if rows.size == 0:  # every stale sub-env waits for its next block (all at a block boundary)
            return
        e = n[rows] % EPISODE_CHUNK
        pre.fill(rows, n[rows], self._U[rows, e], self._Zn[rows, e], self._K[rows, e])

    # ------------------------------------------------------------------------------------------
    def step(self, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        cfg, B, L = self.config, self._batch, self.kernel.layout
        N = self.num_envs
        A = check_actions(actions, (N, cfg.n_act))
        resetting = np.flatnonzero(self._autoreset)
        if resetting.size and not np.isfinite(A[resetting]).all():  # their actions are ignored, as Gymnasium's
            A = A.copy()
            A[resetting] = 0.0
        out = B.step(A)  # (the sub-environments resetting are stepped too, then started anew)
        obs, terminated = out.obs, out.terminated
        steps = B.wings["steps"]
        state_cost, control_cost = out.cost
        rewards = -(state_cost + control_cost)
        all_mask = np.ones(N, dtype=bool)
        step_mask = all_mask
        Y = out.Y
        gust = B.plant.Z[L.z_w].copy()
        if resetting.size:  # (NEXT_STEP autoreset: these start anew instead of stepping)
            step_mask = ~self._autoreset
            started = self._reset_envs(resetting)
            obs[resetting] = self._obs[resetting]
            rewards[resetting] = 0.0
            terminated[resetting] = False
            Y[: cfg.obs_dim, resetting] = started["channels"]  # (their rows are those of the reset)
            Y[L.y_x, resetting] = B.plant.Z[L.z_x, resetting]
        truncated = steps >= self.max_episode_steps
        self._obs = obs
        self._autoreset = terminated | truncated
        infos: dict[str, Any] = {
            "state_cost": state_cost,
            "_state_cost": step_mask,
            "control_cost": control_cost,
            "_control_cost": step_mask,
            "state": Y[L.y_x].T,
            "_state": all_mask,
            "torque": out.torque.T,
            "_torque": step_mask,
            "flow_speed": B.u.copy(),
            "_flow_speed": all_mask,
            "gust": gust,
            "_gust": step_mask,
        }
        if cfg.observation == "sensors":
            infos["sensors"] = Y[: cfg.n_channels].T
            infos["_sensors"] = step_mask
        if L.pipeline:
            infos["torque_command"] = out.cmd.T
            infos["_torque_command"] = step_mask
        if cfg.faults:
            active = (steps - 1 >= B.wings["fault_step"]) & step_mask
            infos["fault"] = self._fault_info(all_mask, active)
            infos["_fault"] = all_mask
        if cfg.flow_speed_bias is not None:
            infos["observed_flow_speed"], infos["_observed_flow_speed"] = B.u_obs.copy(), all_mask
        if resetting.size and cfg.uncertainty:
            infos["params"] = self._params_info(resetting)
            infos["_params"] = ~step_mask
        return obs.copy(), rewards, terminated, truncated, infos

    # ------------------------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """(num_envs, nx) current noise-free states (nx 8, or 12 with lag states)."""
        return self._batch.states.copy()

    @property
    def flow_speeds(self) -> np.ndarray:
        return self._batch.u.copy()

    @property
    def steps(self) -> np.ndarray:
        """(num_envs,) steps taken in each sub-environment's current episode."""
        return self._batch.wings["steps"].copy()

    def linear_model(self, index: int = 0, *, true: bool = False) -> LinearModel:
        """The (nominal) linear model of sub-environment ``index`` at its current flow speed.

        ``true=True``: that sub-environment's drawn wing (for analysis only).
        """
        params = self._batch.params[index] if true else None
        return self.kernel.linear_model(float(self._batch.u[index]), params)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        from flutter_env.rendering import WingRenderer

        cfg, B = self.config, self._batch
        if not self._renderers:
            self._renderers = [WingRenderer(cfg.params, cfg.actuated, cfg.max_torque) for _ in range(self.num_envs)]
        t = B.wings["steps"] * cfg.dt
        torque = B.out.torque.T
        return tuple(
            r.rgb_array(B.states[i], float(B.u[i]), float(t[i]), torque[i]) for i, r in enumerate(self._renderers)
        )

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderers"] = []
        return state
