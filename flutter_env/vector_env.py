"""Native batched ``TwoPlateWing-v0``: N wings stepped with one matrix product.

Built from the same pieces as :class:`~flutter_env.env.TwoPlateWingEnv`:
the settings of :func:`~flutter_env.dynamics.make_settings`, the transition
:func:`~flutter_env.dynamics.transition` and the episode draws of
:func:`~flutter_env.env.start_episode`, each sub-environment with its own
generator seeded like ``seed + i``. So N single environments seeded
``seed, seed + 1, ...`` and stepped with the same actions give the same
observations, rewards and flags (``tests/test_vector_env.py``).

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

from flutter_env.dynamics import NOISE_CHUNK, OBS_BOUND, LinearModel, make_settings, transition_columns
from flutter_env.env import (
    EPISODE_CHUNK,
    check_options,
    draw_episode_block,
    episode_draw_counts,
    episode_starts,
)
from flutter_env.errors import InvalidParameterError
from flutter_env.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.model import N_DOF, N_STATE

__all__ = ["TwoPlateWingVectorEnv"]

_STEP_KEYS = ("state_cost", "control_cost", "torque", "gust")


def _weight(F: np.ndarray) -> float | np.ndarray | None:
    """How to evaluate ``|F v|^2``: a scalar ``c`` (``F = sqrt(c) I``: ``c |v|^2``), the squared
    diagonal ``d`` (``d . v^2``), or ``None`` (a full product)."""
    d = np.diag(F)
    if not np.array_equal(F, np.diag(d)):
        return None
    if np.all(d == d[0]):
        return float(d[0] * d[0])
    return d * d


class TwoPlateWingVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~flutter_env.env.TwoPlateWingEnv` in one numpy batch.

    Takes the same keywords (see that class) plus ``num_envs`` and
    ``max_episode_steps`` (truncation; ``gymnasium.make_vec`` passes the
    registered 1000). ``episode_length``, if given, must agree with
    ``max_episode_steps * dt``; alone it sets ``max_episode_steps``.

    Reset options: ``state`` ((8,) or (num_envs, 8)), ``flow_speed`` (scalar or
    (num_envs,)) and ``reset_mask`` ((num_envs,) bool) to reset only some.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10,
                "autoreset_mode": AutoresetMode.NEXT_STEP}  # fmt: skip

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        episode_length: float | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise InvalidParameterError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):  # fmt: skip
            raise InvalidParameterError(
                f"max_episode_steps must be an integer >= 1, got {max_episode_steps!r}")
        if render_mode == "human":
            raise InvalidParameterError("the vector env renders 'rgb_array' only (frames of every sub-env)")
        length = episode_length
        if length is None:
            length = 100.0 if max_episode_steps is None else max_episode_steps * float(kwargs.get("dt", 0.1))
        # the keywords of TwoPlateWingEnv; an unknown one is make_settings' TypeError
        self.settings = s = make_settings(episode_length=length, render_mode=render_mode, **kwargs)
        if max_episode_steps is None:
            max_episode_steps = s.max_episode_steps
        elif episode_length is not None and s.max_episode_steps != max_episode_steps:
            raise InvalidParameterError(
                f"episode_length = {s.episode_length:g} at dt = {s.dt:g} is {s.max_episode_steps} steps, "
                f"but max_episode_steps = {max_episode_steps}; give one of the two"
            )
        self.num_envs = N = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (s.n_act,), np.float32)
        self.action_space = batch_space(self.single_action_space, N)
        low, high = s.observation_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, N)

        n = s.n_act
        self._n = n
        self._Zt = np.zeros((s.z_dim, N))  # one sub-environment per column
        self._Zt[-1] = 1.0
        self._u = np.full(N, s.flow_speed_range[0])
        self._shared_T = None if s.sampled else s.transition_matrix_t(s.flow_speed_range[0])
        self._T_each: NDArray[np.float64] | None = None
        self._steps = np.zeros(N, dtype=np.int64)
        self._autoreset = np.zeros(N, dtype=bool)
        self._gens: list[np.random.Generator] | None = None
        self._started = False
        n_unif, n_norm = episode_draw_counts(s)
        self._U = np.zeros((N, EPISODE_CHUNK, n_unif))
        self._Zn = np.zeros((N, EPISODE_CHUNK, n_norm))
        self._n_episodes = np.zeros(N, dtype=np.int64)
        self._noise_std = np.zeros(s.obs_dim)
        self._noise_std[:N_STATE] = s.obs_noise
        self._noise = np.zeros((N, NOISE_CHUNK, s.n_noise)) if s.n_noise else None
        self._gust_params = np.zeros((N, 3))
        self._gust_state = np.zeros((N, 2))
        self._dryden = None
        if isinstance(s.gust, DrydenGust):
            self._dryden = {"Phi": np.zeros((N, 2, 2)), "L": np.zeros((N, 2, 2)), "c": np.zeros((N, 2))}
        self._renderers: list[Any] = []
        self._Fq, self._Fr = s.cost_factors
        self._work_a = np.empty((n, N))
        self._work_x = np.empty((N_STATE, N))
        self._sampled = s.sampled
        self._next_state_cost = np.zeros(N)
        self._mt_col = np.ascontiguousarray(s.max_torque[:, None])
        # the weights as scalars or squared diagonals where the factors allow (the defaults)
        self._q_w = _weight(self._Fq)
        self._r_w = _weight(self._Fr)
        # columns of T that can be nonzero times z: none for the gust or the constant 1 unless used
        used_tail = s.gust is not None or s.observe_flow_speed
        self._k_used = s.z_dim if used_tail else N_STATE + n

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

    def _per_env(self, name: str, value: Any, shape: tuple[int, ...]) -> list[Any]:
        arr = np.asarray(value, dtype=float)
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
        opts = check_options(options, ("state", "flow_speed", "reset_mask"))
        s = self.settings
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
        if "state" in opts:
            for d, x in zip(per_env, self._per_env("state", opts["state"], (N_STATE,)), strict=True):
                d["state"] = x
        if "flow_speed" in opts:
            for d, u in zip(per_env, self._per_env("flow_speed", opts["flow_speed"], ()), strict=True):
                d["flow_speed"] = float(u)
        idx = np.flatnonzero(mask)
        if idx.size:
            self._reset_envs(idx, per_env)
        self._started = True
        self._autoreset[idx] = False
        block = np.empty((s.obs_dim, N))
        block[:N_STATE] = self._Zt[:N_STATE]
        if s.observe_flow_speed:
            block[N_STATE] = self._u
        obs = self._observation(block)
        self._next_state_cost = self._quadratic(self._q_w, self._Fq, self._Zt[:N_STATE], self._work_x, axis=0)
        info = {"state": self._Zt[:N_STATE].T.copy(), "_state": mask.copy(),
                "flow_speed": self._u.copy(), "_flow_speed": mask.copy()}  # fmt: skip
        return obs, info

    def _reset_envs(
        self, idx: NDArray[np.intp], options: list[dict[str, Any]] | None = None
    ) -> NDArray[np.float64]:
        """Start new episodes in sub-environments ``idx`` (vectorized but for rare block draws).

        Returns their initial states, (len(idx), 8).
        """
        s = self.settings
        assert self._gens is not None
        e = self._n_episodes[idx] % EPISODE_CHUNK
        if not e.all():
            for i in idx[e == 0]:
                self._U[i], self._Zn[i] = draw_episode_block(s, self._gens[i])
        start = episode_starts(s, self._U[idx, e], self._Zn[idx, e])
        self._n_episodes[idx] += 1
        u, x0 = start.u, start.x0
        if options is not None:
            for row, i in enumerate(idx):
                opt = options[i]
                if "flow_speed" in opt:
                    u[row] = s.check_speed(opt["flow_speed"])
                if "state" in opt:
                    x0[row] = s.check_state(opt["state"])
        self._Zt[:N_STATE, idx] = x0.T
        self._u[idx] = u
        if self._sampled:
            if self._T_each is None:
                self._T_each = np.repeat(s.transition_matrix_t(s.flow_speed_range[0])[None], self.num_envs, 0)
            for row, i in enumerate(idx):
                self._T_each[i] = s.transition_matrix_t(float(u[row]))
        if start.gust_params is not None:
            self._gust_params[idx] = start.gust_params
        if start.gust_normals is not None and self._dryden is not None:
            for row, i in enumerate(idx):
                d = s.dryden(float(u[row]))
                assert d is not None
                self._gust_state[i] = d.L0 @ start.gust_normals[row]
                self._dryden["Phi"][i], self._dryden["L"][i], self._dryden["c"][i] = d.Phi, d.L, d.c
        if self._noise is not None:
            for i in idx:
                self._noise[i] = self._gens[i].standard_normal((NOISE_CHUNK, s.n_noise))
        self._steps[idx] = 0
        return x0

    def _clip(self, obs: np.ndarray) -> np.ndarray:
        space = self.single_observation_space
        return np.clip(obs, space.low, space.high, out=obs)

    def _observation(self, Yt: np.ndarray, check_bounds: bool = True) -> np.ndarray:
        """(N, obs_dim) float32 observations of the columns ``Yt[:obs_dim]`` (states, then ``u``).

        Sensor noise: row ``steps % NOISE_CHUNK`` of each sub-environment's normals.
        Clipped to the box only where a state exceeds it.
        """
        s = self.settings
        block = Yt[: s.obs_dim]
        if s.noisy and self._noise is not None:
            rows = self._noise[np.arange(self.num_envs), self._steps % NOISE_CHUNK, : s.obs_dim]
            out = (block.T + self._noise_std * rows).astype(np.float32)
            return self._clip(out)
        out = block.T.astype(np.float32)
        if check_bounds and (out.max() > OBS_BOUND or out.min() < -OBS_BOUND):  # (u stays inside)
            self._clip(out)
        return out

    # ------------------------------------------------------------------------------------------
    def step(
        self, actions: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        s = self.settings
        N, n = self.num_envs, self._n
        A = np.asarray(actions)
        if A.shape != (N, n) or A.dtype.kind not in "fiu":
            raise InvalidParameterError(f"actions must be a numeric array of shape ({N}, {n}), "
                                        f"got {A.dtype} {A.shape}")  # fmt: skip
        Zt = self._Zt
        Ac = Zt[N_STATE : N_STATE + n]  # the actions, float64, one sub-environment per column
        Ac[...] = A.T
        lo, hi = float(Ac.min()), float(Ac.max())
        if not (np.isfinite(lo) and np.isfinite(hi)):
            bad = np.flatnonzero(~np.isfinite(Ac).all(axis=0))
            raise InvalidParameterError(
                f"actions must be finite; not for sub-environment(s) {bad[:8].tolist()}")
        if lo < -1.0 or hi > 1.0:
            np.clip(Ac, -1.0, 1.0, out=Ac)
        resetting = np.flatnonzero(self._autoreset)
        if s.gust is not None:
            Zt[N_STATE + n] = self._gust_values()
        # cost of the state at the start of the step (computed when that state was made) and of
        # the applied torques
        state_cost = self._next_state_cost
        control_cost = self._quadratic(self._r_w, self._Fr, Ac, self._work_a, axis=0)
        T = self._shared_T if self._T_each is None else self._T_each
        Yt = np.empty((s.obs_dim + n, N))  # next state (and u), then the applied torques
        if T.ndim == 2 and self._k_used < s.z_dim:  # no gust and no observed u: skip zero columns
            np.matmul(T[:, : self._k_used], Zt[: self._k_used], out=Yt[: s.obs_dim])
        elif T.ndim == 2:
            np.matmul(T, Zt, out=Yt[: s.obs_dim])
        else:
            Yt[: s.obs_dim] = transition_columns(T, Zt)
        np.multiply(Ac, self._mt_col, out=Yt[s.obs_dim :])
        X = Yt[:N_STATE]
        Zt[:N_STATE] = X
        angles = X[:N_DOF]
        terminated = (angles.max(axis=0) > s.angle_limit) | (angles.min(axis=0) < -s.angle_limit)
        # the next step's state cost; not finite exactly where the state is not (NaN and inf
        # propagate through |F x|^2)
        next_cost = self._quadratic(self._q_w, self._Fq, X, self._work_x, axis=0)
        terminated |= ~np.isfinite(next_cost)
        if self._noise is not None:
            self._advance_noise(resetting)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        rewards = -(state_cost + control_cost)
        torque = Yt[s.obs_dim :].T
        all_mask = np.ones(N, dtype=bool)
        step_mask = all_mask
        if resetting.size:
            step_mask = all_mask.copy()
            x0 = self._reset_envs(resetting).T
            Yt[:N_STATE, resetting] = x0
            next_cost[resetting] = self._quadratic(self._q_w, self._Fq, x0, np.empty_like(x0), axis=0)
            if s.observe_flow_speed:
                Yt[N_STATE, resetting] = self._u[resetting]
            rewards[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
            step_mask[resetting] = False
        # with a scalar weight, the state cost bounds every |x_i|: skip the clipping test
        small = isinstance(self._q_w, float) and self._q_w > 0 and \
            float(next_cost.max()) <= self._q_w * OBS_BOUND**2
        obs = self._observation(Yt, check_bounds=not small)
        self._next_state_cost = next_cost
        self._autoreset = terminated | truncated
        infos: dict[str, Any] = {
            "state_cost": state_cost, "_state_cost": step_mask,
            "control_cost": control_cost, "_control_cost": step_mask,
            "state": X.T, "_state": all_mask,
            "torque": torque, "_torque": step_mask,
            "flow_speed": self._u.copy(), "_flow_speed": all_mask,
            "gust": Zt[N_STATE + n].copy(), "_gust": step_mask,
        }  # fmt: skip
        return obs, rewards, terminated, truncated, infos

    @staticmethod
    def _quadratic(weight: float | np.ndarray | None, F: np.ndarray, V: np.ndarray, work: np.ndarray,
                   axis: int) -> np.ndarray:  # fmt: skip
        """``|F v|^2`` for each sub-environment; ``v`` along ``axis`` of ``V``."""
        sub = "ij,ij->j" if axis == 0 else "ij,ij->i"
        if isinstance(weight, float):
            return weight * np.einsum(sub, V, V)
        if weight is not None:
            sq = np.multiply(V, V, out=work)
            return weight @ sq if axis == 0 else sq @ weight
        P = np.matmul(F, V, out=work) if axis == 0 else np.matmul(V, F, out=work)
        return np.einsum(sub, P, P)

    def _gust_values(self) -> np.ndarray:
        s = self.settings
        if isinstance(s.gust, OneMinusCosineGust):
            return OneMinusCosineGust.value(self._gust_params, self._steps * s.dt)
        assert self._dryden is not None
        return np.einsum("ni,ni->n", self._dryden["c"], self._gust_state)

    def _advance_noise(self, resetting: NDArray[np.intp]) -> None:
        """Turbulence states to the next step; fresh normals every NOISE_CHUNK steps (not for
        sub-environments about to be reset, whose generators must not be touched)."""
        s = self.settings
        assert self._noise is not None and self._gens is not None
        N = self.num_envs
        k = self._steps  # the step just taken
        if self._dryden is not None:
            eta = self._noise[np.arange(N), k % NOISE_CHUNK, N_STATE * int(s.noisy) :]
            d = self._dryden
            self._gust_state = (np.einsum("nij,nj->ni", d["Phi"], self._gust_state)
                                + np.einsum("nij,nj->ni", d["L"], eta))  # fmt: skip
        refill = (k + 1) % NOISE_CHUNK == 0
        refill[resetting] = False
        for i in np.flatnonzero(refill):
            self._noise[i] = self._gens[i].standard_normal((NOISE_CHUNK, s.n_noise))

    # ------------------------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """(num_envs, 8) current noise-free states."""
        return self._Zt[:N_STATE].T.copy()

    @property
    def flow_speeds(self) -> np.ndarray:
        return self._u.copy()

    def linear_model(self, index: int = 0) -> LinearModel:
        """The linear model of sub-environment ``index`` at its current flow speed."""
        return self.settings.linear_model(float(self._u[index]))

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        from flutter_env.rendering import WingRenderer

        s = self.settings
        if not self._renderers:
            self._renderers = [WingRenderer(s.params, s.actuated, s.max_torque) for _ in range(self.num_envs)]
        t = self._steps * s.dt
        torque = self._Zt[N_STATE : N_STATE + self._n].T * s.max_torque
        return tuple(r.rgb_array(self._Zt[:N_STATE, i], float(self._u[i]), float(t[i]), torque[i])
                     for i, r in enumerate(self._renderers))  # fmt: skip

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderers"] = []
        return state
