"""Native batched ``TwoPlateWing-v0``: the episode kernel for N wings, one matrix product per step.

The same kernel as :class:`~flutter_env.env.TwoPlateWingEnv`
(:mod:`flutter_env.plant.kernel`: episode draws, step matrices, actuator path, gust and
noise), each sub-environment with its own generator seeded like ``seed + i`` for its episode
starts; noise and turbulence are a function of each episode's key and step
(:mod:`flutter_env.plant.noise`), made for all sub-environments in one compiled pass.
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
from flutter_env.plant.columns import finite
from flutter_env.plant.config import OBS_BOUND, EnvConfig
from flutter_env.plant.kernel import (
    EPISODE_CHUNK,
    Kernel,
    ManyStepper,
    Prefetch,
    Wings,
    draw_block,
    draw_counts,
    episode_starts,  # fmt: skip
)
from flutter_env.plant.linear import LinearModel
from flutter_env.plant.noise import KEY_DTYPE
from flutter_env.validate import integer

__all__ = ["TwoPlateWingVectorEnv"]

#: Sub-environments whose next episode (per-episode plants) is built ahead in one batched call.
PREFETCH_BATCH = 512


class TwoPlateWingVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~flutter_env.env.TwoPlateWingEnv` in one numpy batch.

    Takes the same keywords (see that class) plus ``num_envs`` and
    ``max_episode_steps`` (truncation; ``gymnasium.make_vec`` passes the
    registered 1000). ``episode_length``, if given, must agree with
    ``max_episode_steps * dt``; alone it sets ``max_episode_steps``.

    Reset options: ``state`` ((8,) or (num_envs, 8)), ``flow_speed`` (scalar or
    (num_envs,)), ``params`` (a ``WingParams`` or one per sub-environment) and
    ``reset_mask`` ((num_envs,) bool) to reset only some.

    Info entries come with their ``_``-masks as Gymnasium batches them; ``params`` (the episode's
    wing, at a reset or an autoreset) holds ``None`` for the sub-environments that did not start an
    episode, as ``SyncVectorEnv`` fills an object entry.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10,
                "autoreset_mode": AutoresetMode.NEXT_STEP}  # fmt: skip

    def __init__(self, num_envs: int = 1, *, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        N = integer("num_envs", num_envs, low=1)
        if max_episode_steps is not None:
            integer("max_episode_steps", max_episode_steps, low=1)
        if kwargs.get("render_mode") == "human":
            raise InvalidParameterError("the vector env renders 'rgb_array' only (frames of every sub-env)")
        check_keywords(kwargs, "TwoPlateWingVectorEnv", ("num_envs", "max_episode_steps"))
        self.config = cfg = EnvConfig(**kwargs)
        if max_episode_steps is None:
            max_episode_steps = cfg.max_episode_steps()
        elif cfg.episode_length is not None and cfg.max_episode_steps() != max_episode_steps:
            raise InvalidParameterError(
                f"episode_length = {cfg.episode_length:g} at dt = {cfg.dt:g} is {cfg.max_episode_steps()} steps, "
                f"but max_episode_steps = {max_episode_steps}; give one of the two")
        self.kernel = kernel = Kernel(cfg)
        self.num_envs = N
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = cfg.render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (cfg.n_act,), np.float32)
        self.action_space = batch_space(self.single_action_space, N)
        low, high = cfg.observation_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, N)
        self._wings = Wings(kernel, N)
        self._stepper = ManyStepper(kernel, N)
        self._autoreset = np.zeros(N, dtype=bool)
        self._gens: list[np.random.Generator] | None = None
        self._started = False
        n_unif, n_norm = draw_counts(cfg)
        self._U = np.zeros((N, EPISODE_CHUNK, n_unif))
        self._Zn = np.zeros((N, EPISODE_CHUNK, n_norm))
        self._K = np.zeros((N, EPISODE_CHUNK), dtype=KEY_DTYPE)  # the episodes' noise keys
        self._n_episodes = np.zeros(N, dtype=np.int64)
        # per-episode plants: the next episodes' starts and matrices, built ahead in batches of this size
        self._prefetch = Prefetch(kernel, N) if (cfg.sampled or kernel.per_episode_matrix) else None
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

    def _seed(self, seed: int | Sequence[int | None] | None) -> None:
        N = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * N
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(N)]
        else:
            seeds = list(seed)
            if len(seeds) != N:
                raise InvalidParameterError(f"seed must be an int or {N} seeds, got {len(seeds)}")
        self._gens = [seeding.np_random(x)[0] for x in seeds]
        self._np_random_seed = seeds[0] if seeds[0] is not None else -1
        self._n_episodes[:] = 0  # fresh generators: the next start draws a new block
        if self._prefetch is not None:
            self._prefetch.clear()

    def _per_env(self, name: str, value: Any, shape: tuple[int, ...]) -> list[Any]:
        if name == "params":
            items = value if isinstance(value, (list, tuple, np.ndarray)) else [value] * self.num_envs
            if len(items) != self.num_envs:
                raise InvalidParameterError(f"options['params'] must be a WingParams or {self.num_envs} of them")
            return list(items)
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InvalidParameterError(f"options[{name!r}] must be numeric, got {value!r}") from None
        if arr.shape == shape:
            return [arr] * self.num_envs
        if arr.shape == (self.num_envs, *shape):
            return list(arr)
        raise InvalidParameterError(
            f"options[{name!r}] must have shape {shape} or {(self.num_envs, *shape)}, got {arr.shape}")

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        opts = check_options(options, ("state", "flow_speed", "params", "reset_mask"))
        if seed is not None or self._gens is None:
            self._seed(seed)
        N = self.num_envs
        mask = np.ones(N, dtype=bool)
        if "reset_mask" in opts:
            mask = np.asarray(opts.pop("reset_mask"))
            if mask.shape != (N,) or mask.dtype != np.bool_:
                raise InvalidParameterError(f"options['reset_mask'] must be a bool array of shape ({N},)")
            if not self._started and not mask.all():
                raise ResetNeeded("the first reset must reset every sub-environment")
        per_env: list[dict[str, Any]] = [{} for _ in range(N)]
        for key, shape in (("state", (N_STATE,)), ("flow_speed", ()), ("params", ())):
            if key in opts:
                for d, v in zip(per_env, self._per_env(key, opts[key], shape), strict=True):
                    d[key] = float(v) if key == "flow_speed" else v
        idx = np.flatnonzero(mask)
        started: dict[str, Any] = {}
        if idx.size:
            started = self._reset_envs(idx, per_env)
        self._started = True
        self._autoreset[idx] = False
        W = self._wings
        rows = np.empty((self.config.obs_dim, N))
        rows[:, idx] = self._stepper.reset_observation_rows(W, idx, W.Z[:N_STATE, idx].T)
        keep = np.flatnonzero(~mask)
        if keep.size:  # observations of the sub-environments not reset: their last ones, noise-free
            rows[:, keep] = self._last_rows[:, keep]
        self._last_rows = rows
        obs = self._stepper.observe(W, rows)
        W.next_state_cost = self._stepper.state_cost(W.Z[:N_STATE])
        info = {"state": W.Z[:N_STATE].T.copy(), "_state": mask.copy(),
                "flow_speed": W.u.copy(), "_flow_speed": mask.copy()}  # fmt: skip
        self._episode_info(info, mask, started)
        return obs, info

    def _episode_info(self, info: dict[str, Any], mask: NDArray[np.bool_], started: dict[str, Any]) -> None:
        """The per-episode entries of a reset's info, as Gymnasium's vector envs batch them."""
        cfg, W = self.config, self._wings
        if cfg.flow_speed_bias is not None:
            info["observed_flow_speed"], info["_observed_flow_speed"] = W.u_obs.copy(), mask.copy()
        if cfg.uncertainty or (started and started.get("explicit_params") is not None
                               and started["explicit_params"].any()):  # fmt: skip
            info["params"] = self._params_info(np.flatnonzero(mask))
            info["_params"] = mask.copy()
        if cfg.faults:
            info["fault"] = self._fault_info(mask)
            info["_fault"] = mask.copy()

    def _params_info(self, idx: NDArray[np.intp]) -> np.ndarray:
        """``info["params"]``: the wings of the sub-environments ``idx`` just started, ``None`` elsewhere."""
        out = np.empty(self.num_envs, dtype=object)  # (None-filled)
        out[idx] = self._wings.params[idx]
        return out

    def _fault_info(self, mask: NDArray[np.bool_], active: NDArray[np.bool_] | None = None) -> dict[str, Any]:
        f, W, N = self.config.faults[0], self._wings, self.num_envs
        active = np.zeros(N, dtype=bool) if active is None else active
        return {"actuator": np.array([f.actuator] * N, dtype=object), "_actuator": mask.copy(),
                "kind": np.array([f.kind] * N, dtype=object), "_kind": mask.copy(),
                "time": W.fault_time.copy(), "_time": mask.copy(), "active": active, "_active": mask.copy()}

    def _reset_envs(self, idx: NDArray[np.intp], options: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """Start new episodes in sub-environments ``idx`` (vectorized but for rare block draws)."""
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
            return self._stepper.start(self._wings, idx, starts, options)
        missing = idx[~pre.ready(idx, n)]
        if missing.size:  # not built ahead: now, together with every other stale sub-env
            self._prefetch_ahead(missing)
        starts, dyn, Cx = pre.take(idx)
        self._n_episodes[idx] += 1
        out = self._stepper.start(self._wings, idx, starts, options, built=(dyn, Cx))
        self._prefetch_ahead(np.empty(0, dtype=np.intp))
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
    def step(
        self, actions: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        cfg, W, stepper = self.config, self._wings, self._stepper
        N, n = self.num_envs, cfg.n_act
        A = np.asarray(actions)
        if A.shape != (N, n) or A.dtype.kind not in "fiu":
            raise InvalidParameterError(f"actions must be a numeric array of shape ({N}, {n}), "
                                        f"got {A.dtype} {A.shape}")  # fmt: skip
        if not finite(A):
            bad = np.flatnonzero(~np.isfinite(A).all(axis=1))
            raise InvalidParameterError(
                f"actions must be finite; not for sub-environment(s) {bad[:8].tolist()}")
        if A.dtype.kind == "f" and A.dtype not in (np.float32, np.float64):  # (float16, longdouble: not numba types)
            A = A.astype(np.float64)
        resetting = np.flatnonzero(self._autoreset)
        out = stepper.step(W, A, resetting)
        Y, terminated, next_cost = out["Y"], out["terminated"], out["next_cost"]
        truncated = W.steps >= self.max_episode_steps
        rewards = -(out["state_cost"] + out["control_cost"])
        all_mask = np.ones(N, dtype=bool)
        step_mask = all_mask
        if resetting.size:
            step_mask = all_mask.copy()
            self._reset_envs(resetting)
            stepper.finish_resets(W, resetting, Y, next_cost, rewards, terminated, truncated, step_mask,
                                  out.get("obs"))  # fmt: skip
            W.next_state_cost = next_cost
        self._last_rows = Y[: cfg.obs_dim]
        if "obs" in out:  # (the compiled step observed every wing, the reset ones anew: finish_resets)
            obs = out["obs"]
        else:  # with a scalar weight and the state observed, the state cost bounds every |x_i|: no clipping test
            small = (isinstance(stepper.q_w, float) and stepper.q_w > 0 and cfg.observation == "state"
                     and not cfg.observe_actuator and float(next_cost.max()) <= stepper.q_w * OBS_BOUND**2)  # fmt: skip
            obs = stepper.observe(W, Y, check_bounds=not small)
        self._autoreset = terminated | truncated
        infos: dict[str, Any] = {
            "state_cost": out["state_cost"], "_state_cost": step_mask,
            "control_cost": out["control_cost"], "_control_cost": step_mask,
            "state": Y[self.kernel.layout.y_x].T, "_state": all_mask,
            "torque": out["torque"], "_torque": step_mask,
            "flow_speed": W.u.copy(), "_flow_speed": all_mask,
            "gust": out["gust"], "_gust": step_mask,
        }  # fmt: skip
        if cfg.observation == "sensors":
            infos["sensors"] = Y[: cfg.n_channels].T  # (a view, as info["state"]; the reset rows are theirs)
            infos["_sensors"] = step_mask
        if self.kernel.layout.pipeline:
            cmd = out.get("cmd")
            if cmd is None:
                cmd = (W.Z[self.kernel.layout.z_a] * stepper.mt_col).T.copy()
            infos["torque_command"] = cmd
            infos["_torque_command"] = step_mask
        if cfg.faults:
            active = (W.steps - 1 >= W.fault_steps) & step_mask
            infos["fault"] = self._fault_info(all_mask, active)
            infos["_fault"] = all_mask
        if resetting.size:
            reset_mask = ~step_mask
            if cfg.flow_speed_bias is not None:
                infos["observed_flow_speed"], infos["_observed_flow_speed"] = W.u_obs.copy(), all_mask
            if cfg.uncertainty:
                infos["params"] = self._params_info(resetting)
                infos["_params"] = reset_mask
        elif cfg.flow_speed_bias is not None:
            infos["observed_flow_speed"], infos["_observed_flow_speed"] = W.u_obs.copy(), all_mask
        return obs, rewards, terminated, truncated, infos

    # ------------------------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """(num_envs, 8) current noise-free states."""
        return self._wings.Z[:N_STATE].T.copy()

    @property
    def flow_speeds(self) -> np.ndarray:
        return self._wings.u.copy()

    @property
    def steps(self) -> np.ndarray:
        """(num_envs,) steps taken in each sub-environment's current episode."""
        return self._wings.steps.copy()

    def linear_model(self, index: int = 0, *, true: bool = False) -> LinearModel:
        """The (nominal) linear model of sub-environment ``index`` at its current flow speed.

        ``true=True``: that sub-environment's drawn wing (for analysis only).
        """
        params = self._wings.params[index] if true else None
        return self.kernel.linear_model(float(self._wings.u[index]), params)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        from flutter_env.rendering import WingRenderer

        cfg, W = self.config, self._wings
        if not self._renderers:
            self._renderers = [WingRenderer(cfg.params, cfg.actuated, cfg.max_torque) for _ in range(self.num_envs)]
        t = W.steps * cfg.dt
        torque = W.Z[self.kernel.layout.z_a].T * cfg.max_torque
        return tuple(r.rgb_array(W.Z[:N_STATE, i], float(W.u[i]), float(t[i]), torque[i])
                     for i, r in enumerate(self._renderers))  # fmt: skip

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderers"] = []
        return state

