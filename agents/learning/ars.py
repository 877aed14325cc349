"""Augmented random search on the batched env: all candidate policies of an iteration fly at once.

:class:`BatchedARS` is sb3-contrib's ``ARS`` (Mania, Guy & Recht 2018, "Simple random search
provides a competitive approach to reinforcement learning"), with every argument the same,
for the linear policy :class:`ScaledLinearPolicy` (``clip(W (s * obs) + b)``, the form of a
saturated state feedback; it learns ``W`` from rewards alone) and the recurrent
:class:`~agents.learning.recurrent.GRUPolicy` (a GRU over the readings and its previous action,
run in numpy for every candidate at once). What differs:

- *one batched rollout*: the ``2 n_delta`` candidates of an iteration fly ``n_eval_episodes``
  episodes each, all at once, in the sub-environments of the native vector env (which must
  have ``2 n_delta n_eval_episodes`` of them, ``n_envs`` in the config); sb3-contrib
  evaluates the candidates one after another through SB3's ``evaluate_policy``;
- *common random numbers*: in an iteration every candidate flies the same
  ``n_eval_episodes`` initial states, so that the differences of the candidates' returns are
  those of the policies, not of their starts (sb3-contrib draws new ones for each);
- *Adam* on ARS's direction estimate ``sum_k (r+_k - r-_k) delta_k / (n_top sigma_R)`` with the
  step ``learning_rate`` (sb3-contrib adds ``learning_rate`` times the estimate itself).

The candidates see what the training env's wrappers would give them: with ``frame_stack`` the
last observations (``VecFrameStack``'s order, the newest last, zeros before the start), with
``previous_action`` each observation followed by the candidate's own previous action
(:class:`~agents.learning.vec_env.VecPreviousAction`), built here for the batched rollout; the
saved policy is flown through :class:`~agents.learning.policy_io.LearnedPolicy`, which builds the same.

Each iteration resets every sub-environment with seeds drawn from the run's seed and the
iteration number (so that a resumed run repeats the same iterations), all at least
``2**32`` and so never those of the evaluation or test episodes; an episode runs for the env's
episode length, a failed one gets :class:`~agents.learning.wrappers.FailurePenalty`'s penalty
for its remaining steps (when the config asks for it) and stops; a candidate's return is the
mean over its episodes. Without its two keys that sb3-contrib's ``ARS`` does not take
(``step_decay``, ``averaging``), ``configs/ars.yml`` is an rl-zoo3 file for that ``ARS``
(which then runs those numbers in its own way).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import ARS
from sb3_contrib.ars.policies import ARSLinearPolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.vec_env import VecFrameStack

from agents.learning.memory import History
from agents.learning.policies import _speed_indices
from agents.learning.recurrent import GRUPolicy
from agents.learning.schedule import Schedule, blend_rows
from agents.learning.vec_env import NativeVecEnv, VecHistory, VecPreviousAction
from flutter_env.errors import InvalidParameterError
from flutter_env.validate import real

__all__ = ["BatchedARS", "ScaledLinearPolicy"]

#: Adam's constants (Kingma & Ba's defaults).
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
#: Training episodes are seeded from ``[SEED_FLOOR, 2**63)``: above every evaluation and test seed.
SEED_FLOOR = 2**32


class ScaledLinearPolicy(ARSLinearPolicy):
    """ARS's linear policy on the scaled observation: ``W (s * obs) (+ b)``, clipped (or ``tanh``) to the action box.

    ``s`` is ``state_scale`` for the channels, 0 for the flow-speed entries (``speed_indices``;
    without a bias the torque is then exactly zero at rest, as for the ``Equilibrium*`` policies
    of :mod:`agents.learning.policies`) and ``action_scale`` for the entries that are the
    policy's own previous actions (``action_indices``, with the config's ``previous_action``;
    training fills in both index lists).

    With ``schedule`` (a :class:`~agents.learning.schedule.Schedule` or its mapping, the config's
    ``schedule`` key with the training env's speed range) the gain is scheduled on the observed
    flow speed, entry ``schedule_index`` of the observation: ``W (kron(s * obs, b(u))) (+ b)``,
    ``W`` of ``size`` times as many columns (:mod:`agents.learning.schedule`); a schedule with ``time``
    knots also on the step in the episode, the history's clock entry ``time_index`` (input scale 0).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        with_bias: bool = False,
        squash_output: bool = False,
        state_scale: float = 20.0,
        speed_indices: Sequence[int] | None = None,
        action_scale: float = 1.0,
        action_indices: Sequence[int] | None = None,
        schedule: Schedule | dict[str, Any] | None = None,
        schedule_index: int | None = None,
        time_index: int | None = None,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise InvalidParameterError("ScaledLinearPolicy needs a Box action space")
        self.schedule = Schedule.parse(schedule)
        state_scale = real("state_scale", state_scale, low=0.0, low_open=True)
        action_scale = real("action_scale", action_scale, low=0.0, low_open=True)
        super().__init__(observation_space, action_space, with_bias=with_bias, squash_output=squash_output)
        self.with_bias = bool(with_bias)
        self.state_scale, self.action_scale = state_scale, action_scale
        self.speed_indices = _speed_indices(observation_space, speed_indices)
        n = int(np.prod(observation_space.shape))
        self.action_indices = [int(i) for i in (action_indices or [])]
        bad = [i for i in self.action_indices if not 0 <= i < n]
        if bad:
            raise InvalidParameterError(f"action_indices must lie in 0..{n - 1} (the observation), got {bad}")
        scale = np.full(n, self.state_scale, dtype=np.float32)
        scale[self.action_indices] = self.action_scale
        scale[self.speed_indices] = 0.0
        self.schedule_index: int | None = None
        self.time_index: int | None = None
        if self.schedule is not None:
            if self.schedule.scheduled_on_speed:
                if self.schedule.low is None:
                    raise InvalidParameterError("schedule needs its speed range (low, high) in the policy")
                self.schedule_index = _entry("schedule_index", schedule_index, n, "the flow speed")
            if self.schedule.time is not None:
                self.time_index = _entry("time_index", time_index, n, "the history's clock")
                scale[self.time_index] = 0.0
            n_act = int(np.prod(action_space.shape))
            self.action_net = th.nn.Sequential(
                *create_mlp(n * self.schedule.width, n_act, [], with_bias=with_bias, squash_output=squash_output)
            )
        self.register_buffer("input_scale", th.as_tensor(scale))

    @property
    def weight_scale(self) -> np.ndarray:
        """The input scale of each column of the weight matrix (each entry's ``size`` times with a schedule)."""
        scale = self.input_scale.cpu().numpy().astype(np.float64)
        return scale if self.schedule is None else np.repeat(scale, self.schedule.width)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """The inputs of the weight matrix for raw observations (n, n_obs) (unscaled; numpy): ``obs`` itself, or
        ``kron(obs, b(u))`` with a schedule (``kron(obs, b(u), c(t))`` with time knots); the entries of input
        scale 0 (the speed, the clock) are zero, as the policy flies them."""
        obs = np.asarray(obs, dtype=np.float64)
        if self.schedule is None:
            return obs
        x, b = self.factors(obs)
        return (x[:, :, None] * b[:, None, :]).reshape(x.shape[0], -1)

    def factors(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, b)`` of the scheduled :meth:`features` ``kron(x, b)`` of raw observations (n, n_obs): ``x`` the
        observations with the entries of input scale 0 zeroed (n, n_obs), ``b`` the basis values (n, width)."""
        if self.schedule is None:
            raise InvalidParameterError("factors need a scheduled policy (schedule)")
        obs = np.asarray(obs, dtype=np.float64)
        return obs * (self.input_scale.cpu().numpy() > 0), self.schedule.values(*self._coordinates(obs))

    def _coordinates(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The schedule's ``(u, t)`` of each row of raw observations (numpy; ``t`` ``None`` without time knots)."""
        assert self.schedule is not None
        u = obs[:, self.schedule_index] if self.schedule_index is not None else np.zeros(len(obs))
        return u, (obs[:, self.time_index] if self.time_index is not None else None)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        x = self.extract_features(obs, self.features_extractor) * self.input_scale
        if self.schedule is not None:
            u, t = self._coordinates(obs.detach().cpu().numpy())
            b = th.as_tensor(self.schedule.values(u, t), dtype=x.dtype, device=x.device)
            x = (x[:, :, None] * b[:, None, :]).reshape(x.shape[0], -1)
        return self.action_net(x)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = dict(
            observation_space=self.observation_space,
            action_space=self.action_space,
            with_bias=self.with_bias,
            squash_output=self.squash_output,
            state_scale=self.state_scale,
            speed_indices=self.speed_indices,
            action_scale=self.action_scale,
            action_indices=self.action_indices,
        )
        if self.schedule is not None:
            data.update(schedule=self.schedule.to_dict(), schedule_index=self.schedule_index)
            if self.time_index is not None:
                data.update(time_index=self.time_index)
        return data

    def batched_gains(self, weights: np.ndarray, candidate: np.ndarray) -> Any:
        """``(G, b)``: sub-environment ``i`` flying the candidate parameter vector ``weights[candidate[i]]``
        takes ``G[i] @ obs_i + b[i]`` (then :meth:`batched_actions`); ``G`` has the input scale folded in
        (with a schedule, the weights of every basis function: :meth:`batched_actions` blends them)."""
        n_act, n_obs = int(np.prod(self.action_space.shape)), int(np.prod(self.observation_space.shape))
        width = n_obs * (1 if self.schedule is None else self.schedule.width)
        W = weights[:, : n_act * width].reshape(-1, n_act, width) * self.weight_scale
        bias = weights[candidate, n_act * width :] if self.with_bias else None
        if self.schedule is None:
            return W[candidate], bias
        return _ScheduledGains(self, W, candidate, bias)

    def batched_actions(self, gains: Any, obs: np.ndarray) -> np.ndarray:
        """The actions (N, n_act) of :meth:`batched_gains` for observations ``obs`` (N, n_obs) (numpy, float64)."""
        obs = np.asarray(obs, dtype=np.float64)
        G, b = gains.at(obs) if isinstance(gains, _ScheduledGains) else gains
        a = np.einsum("nij,nj->ni", G, obs)
        if b is not None:
            a += b
        if self.squash_output:
            a = np.tanh(a)
        assert isinstance(self.action_space, spaces.Box)
        return np.clip(a, self.action_space.low, self.action_space.high, out=a)


class _ScheduledGains:
    """The candidates' scheduled weights of a batched rollout, blended into each row's gain at its observed speed
    (and step); a row's gain is kept while its basis values stay the same (a speed is drawn per episode, and
    the time basis is constant after its last knot)."""

    def __init__(self, policy: ScaledLinearPolicy, W: np.ndarray, candidate: np.ndarray, bias: Any) -> None:
        assert policy.schedule is not None
        self.policy, self.schedule, self.W, self.candidate, self.bias = policy, policy.schedule, W, candidate, bias
        self._b: np.ndarray | None = None
        self._G: np.ndarray | None = None

    def at(self, obs: np.ndarray) -> tuple[np.ndarray, Any]:
        b = self.schedule.values(*self.policy._coordinates(obs))
        if self._b is None or not np.array_equal(b, self._b):
            changed = np.ones(len(b), dtype=bool) if self._b is None else (b != self._b).any(axis=1)
            if self._G is None:
                self._G = np.empty((len(b), self.W.shape[1], self.W.shape[2] // self.schedule.width))
            rows = np.flatnonzero(changed)
            self._G[rows] = blend_rows(self.W, self.candidate[rows], b[rows], self.schedule.width)
            self._b = b
        return self._G, self.bias


def _entry(name: str, value: Any, n: int, what: str) -> int:
    """An observation entry index ``value`` checked (``name`` in the message): 0..n-1."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < n:
        raise InvalidParameterError(f"{name} must be the observation entry of {what}, in 0..{n - 1}, got {value!r}")
    return int(value)


class _Frames:
    """The observations the wrappers of a training env give, built for one batched rollout in which no
    sub-environment starts a new episode: ``[obs_k, a_{k-1}]`` (:class:`VecPreviousAction`, zeros at
    the start), the last ``n_stack`` of them, the newest last (``VecFrameStack``, zeros before the start)."""

    def __init__(self, obs: np.ndarray, n_stack: int, previous_action: bool, n_act: int) -> None:
        self.n_stack, self.previous_action = n_stack, previous_action
        frame = self._frame(obs, np.zeros((obs.shape[0], n_act), dtype=np.float32))
        self.stack = np.zeros((obs.shape[0], frame.shape[1] * n_stack), dtype=np.float32)
        self.stack[:, -frame.shape[1] :] = frame

    def _frame(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        return np.concatenate([obs, actions], axis=1) if self.previous_action else obs

    @property
    def obs(self) -> np.ndarray:
        return self.stack

    def push(self, obs: np.ndarray, actions: np.ndarray) -> None:
        frame = self._frame(obs, actions)
        d = frame.shape[1]
        if self.n_stack > 1:
            self.stack[:, :-d] = self.stack[:, d:].copy()
        self.stack[:, -d:] = frame


class _HistoryFrames:
    """:class:`~agents.learning.memory.History` as :class:`_Frames` is used (no row starts a new episode)."""

    def __init__(self, history: History, obs: np.ndarray) -> None:
        self.history = history
        history.start(obs)

    @property
    def obs(self) -> np.ndarray:
        return self.history.features

    def push(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self.history.act(actions)
        self.history.observe(obs)


class BatchedARS(ARS):
    """sb3-contrib's ``ARS`` with batched, common-random-number rollouts and Adam steps (module docstring).

    Two further arguments (rl-zoo3's ``ARS`` does not take them):

    step_decay:
        Adam's step at iteration ``k`` is ``learning_rate / (1 + step_decay k)`` (0: as the
        schedule gives it). A decay that leaves late steps finite does better here than a
        linear one to zero, which stops the search before it has converged.
    averaging:
        The policy (what is evaluated, saved and flown) is the exponential average of the
        search's iterates, ``p <- averaging p + (1 - averaging) w`` (0: the iterate itself); the
        perturbations are drawn around the iterate ``w``. It averages out the noise of the
        last steps.
    """

    policy_aliases = {  # type: ignore[dict-item]
        **ARS.policy_aliases,
        "ScaledLinearPolicy": ScaledLinearPolicy,
        "GRUPolicy": GRUPolicy,
    }

    def __init__(
        self,
        policy: Any,
        env: Any,
        n_delta: int = 8,
        n_top: int | None = None,
        learning_rate: float | Any = 0.02,
        delta_std: float | Any = 0.05,
        zero_policy: bool = True,
        alive_bonus_offset: float = 0,
        n_eval_episodes: int = 1,
        step_decay: float = 0.0,
        averaging: float = 0.0,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        self.step_decay = real("step_decay", step_decay, low=0.0)
        self.averaging = real("averaging", averaging, low=0.0, high=1.0, high_open=True)
        super().__init__(
            policy,
            env,
            n_delta=n_delta,
            n_top=n_top,
            learning_rate=learning_rate,
            delta_std=delta_std,
            zero_policy=zero_policy,
            alive_bonus_offset=alive_bonus_offset,
            n_eval_episodes=n_eval_episodes,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            seed=seed,
            verbose=verbose,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        zero = self.zero_policy
        # a GRU's zero policy is its own start (zero read-out, drawn recurrent weights; agents.learning.recurrent)
        recurrent = isinstance(self.policy_class, type) and issubclass(self.policy_class, GRUPolicy)
        self.zero_policy = zero and not recurrent
        super()._setup_model()
        self.zero_policy = zero
        if not isinstance(self.policy, (ScaledLinearPolicy, GRUPolicy)):
            raise InvalidParameterError(
                "BatchedARS flies agents.learning.ars.ScaledLinearPolicy or agents.learning.recurrent.GRUPolicy, "
                f"got {type(self.policy).__name__}"
            )
        env: Any = self.env
        while recurrent and env is not None:  # its memory is its own: LearnedPolicy would not rebuild these inputs
            if isinstance(env, (VecHistory, VecFrameStack, VecPreviousAction)):
                raise InvalidParameterError(
                    "GRUPolicy keeps its own memory (its state and previous action): train it without history, "
                    "frame_stack and previous_action"
                )
            env = getattr(env, "venv", None)
        self._adam: dict[str, Any] | None = getattr(self, "_adam", None)

    def _native(self) -> NativeVecEnv:
        """The native env under the wrappers; notes the frame stack and previous-action wrappers on the way
        (:meth:`candidate_returns` builds the same observations itself)."""
        env: Any = self.env
        self._n_stack, self._previous_action, self._history = 1, False, None
        while not isinstance(env, NativeVecEnv):
            if isinstance(env, VecHistory):
                self._history = env.spec
            if isinstance(env, VecFrameStack):  # (the chain from the outside in)
                if self._previous_action:
                    raise InvalidParameterError("BatchedARS: the previous action must be appended before stacking")
                self._n_stack = int(env.stacked_obs.n_stack)
            if isinstance(env, VecPreviousAction):
                self._previous_action = True
            if getattr(env, "norm_obs", False):
                raise InvalidParameterError(
                    "BatchedARS flies the raw observation (its policy scales it); set "
                    "normalize: false or {norm_obs: false}"
                )
            env = getattr(env, "venv", None)
            if env is None:
                raise InvalidParameterError("BatchedARS needs the native vector env (vec_env='native')")
        need = self.pop_size * self.n_eval_episodes
        if env.num_envs != need:
            raise InvalidParameterError(
                f"BatchedARS flies 2 n_delta x n_eval_episodes = 2 x {self.n_delta} x {self.n_eval_episodes} = "
                f"{need} sub-environments at once; n_envs is {env.num_envs}"
            )
        return env

    def candidate_returns(self, candidates: np.ndarray, seeds: Sequence[int], callback: Any) -> np.ndarray:
        """Mean return of each candidate parameter vector (rows of ``candidates``) over the episodes ``seeds``,
        every candidate on the same episodes, in one rollout of the native env."""
        native = self._native()
        venv = native.venv
        k = len(seeds)
        P = venv.num_envs
        candidate = np.arange(P) // k
        obs, _ = venv.reset(seed=[int(seeds[i % k]) for i in range(P)])
        n_act = int(np.prod(self.action_space.shape))
        frames: Any
        if self._history is not None:
            frames = _HistoryFrames(
                History(self._history, P, obs.shape[1], n_act, self.action_space.low, self.action_space.high), obs
            )
        else:
            frames = _Frames(obs, self._n_stack, self._previous_action, n_act)
        T = venv.max_episode_steps
        returns = np.zeros(P)
        alive = np.ones(P, dtype=bool)
        lengths = np.zeros(P, dtype=np.int64)
        penalty = native.penalty_per_step
        policy = self.policy
        assert isinstance(policy, (ScaledLinearPolicy, GRUPolicy))
        gains = policy.batched_gains(candidates, candidate)
        for t in range(T):
            actions = policy.batched_actions(gains, frames.obs).astype(np.float32)
            obs, rewards, terminated, truncated, _ = venv.step(actions)
            frames.push(obs, actions)
            returns[alive] += rewards[alive]
            lengths[alive] += 1
            failed = alive & terminated
            if penalty is not None and failed.any():
                returns[failed] -= penalty * (T - t - 1)
            n_alive = int(alive.sum())
            alive &= ~(terminated | truncated)
            self.num_timesteps += n_alive
            callback.on_step()
            if not alive.any():
                break
        returns += self.alive_bonus_offset * lengths  # (ARS's correction of an alive bonus; 0 here)
        self._mimic_monitor_wrapper(returns, lengths)
        return returns.reshape(-1, k).mean(axis=1)

    def _do_one_update(self, callback: Any, async_eval: Any) -> None:
        if async_eval is not None:
            raise InvalidParameterError("BatchedARS evaluates its candidates in one batched rollout; no async_eval")
        delta_std = float(self.delta_std_schedule(self._current_progress_remaining))
        learning_rate = float(self.lr_schedule(self._current_progress_remaining))
        rng = np.random.default_rng([int(self.seed or 0), int(self._n_updates), 0x4152])
        deltas = rng.standard_normal((self.n_delta, self.n_params))
        seeds = rng.integers(SEED_FLOOR, 2**63, size=self.n_eval_episodes).tolist()
        if self._adam is None:  # the search's state: its iterate and Adam's moments
            p = th.nn.utils.parameters_to_vector(self.policy.parameters()).detach().cpu().numpy()
            self._adam = {"w": p.astype(np.float64), "m": np.zeros(self.n_params), "v": np.zeros(self.n_params), "t": 0}
        s = self._adam
        w = s["w"]
        candidates = np.concatenate([w + delta_std * deltas, w - delta_std * deltas])
        self.ep_info_buffer = []
        callback.on_rollout_start()
        returns = self.candidate_returns(candidates, seeds, callback)
        callback.on_rollout_end()
        plus, minus = returns[: self.n_delta], returns[self.n_delta :]
        top = np.argsort(-np.maximum(plus, minus), kind="stable")[: self.n_top]
        return_std = float(np.concatenate([plus[top], minus[top]]).std(ddof=1))
        direction = (plus[top] - minus[top]) @ deltas[top] / (self.n_top * return_std + 1e-6)
        b1, b2 = ADAM_BETAS
        s["t"] += 1
        s["m"] = b1 * s["m"] + (1 - b1) * direction
        s["v"] = b2 * s["v"] + (1 - b2) * direction**2
        m_hat, v_hat = s["m"] / (1 - b1 ** s["t"]), s["v"] / (1 - b2 ** s["t"])
        step = learning_rate / (1.0 + self.step_decay * self._n_updates)
        s["w"] = w + step * m_hat / (np.sqrt(v_hat) + ADAM_EPS)
        flown = th.nn.utils.parameters_to_vector(self.policy.parameters()).detach().cpu().numpy().astype(np.float64)
        flown = self.averaging * flown + (1.0 - self.averaging) * s["w"]
        self.weights = th.as_tensor(flown, dtype=th.float32)
        self.policy.load_from_vector(self.weights.cpu().numpy())
        self.logger.record("train/iterations", self._n_updates, exclude="tensorboard")
        self.logger.record("train/delta_std", delta_std)
        self.logger.record("train/learning_rate", step)
        self.logger.record("rollout/return_std", return_std)
        self._n_updates += 1
