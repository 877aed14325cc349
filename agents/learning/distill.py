"""Expert distillation: behaviour cloning and DAgger from a controller into a learned policy, before RL.

The expert is any controller of the predictor protocol (:class:`agents.types.Predictor`: LQG,
scheduled LQG, H-infinity, MPC, LQR; :data:`EXPERTS` builds them from the env's configuration);
the student sees the history input of :mod:`agents.learning.memory` (the last readings and its
own last actions), which is what a linear policy needs to stand in for an observer and a state
feedback: a linear function of enough past readings and commands reproduces a linear
controller exactly (its ARX form), so cloning the LQG into the history-linear policy of
:class:`~agents.learning.ars.ScaledLinearPolicy` is a least-squares problem.

- :func:`collect` flies episodes of the native vector env and records, at every step of every
  running episode, the student's input (the history) and the expert's action. The expert
  always acts on the observations it is given (its own memory: a Kalman filter advanced with
  its own commands); the env is driven, per episode, either by the expert or by the student.
- :func:`behaviour_cloning` fits the student to the expert's own episodes; :func:`dagger`
  (Ross, Gordon & Bagnell 2011) then flies the student (with probability ``1 - beta_i`` per
  episode, ``beta_i = beta^i``), labels the states it visits with the expert's actions,
  aggregates every iteration's data and refits.
- :func:`fit_linear` is the ridge least-squares fit of a linear student; :func:`fit_torch` the
  mean-squared-error fit (Adam) of any torch policy's deterministic action (an SB3 PPO, SAC or
  TD3 actor, :func:`deterministic_action`).

Training uses it through the config key ``distill`` (:func:`initialize`: the model's policy is
distilled before ``learn``, which then fine-tunes it with the track's rewards, in the same run
and clock). Distillation episodes are seeded from :data:`DISTILL_SEED` up, above every
evaluation and test seed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.learning.memory import History, HistorySpec
from agents.learning.schedule import blend_rows
from flutter_env.errors import InvalidParameterError
from flutter_env.plant.config import EnvConfig
from flutter_env.validate import real

__all__ = [
    "DISTILL_SEED",
    "EXPERTS",
    "FILTERING_EXPERTS",
    "Dataset",
    "DistillConfig",
    "HistoryPolicy",
    "LinearStudent",
    "WingLQG",
    "behaviour_cloning",
    "collect",
    "dagger",
    "deterministic_action",
    "fit_kron",
    "fit_linear",
    "fit_torch",
    "initialize",
    "load_linear",
    "load_linear_actor",
    "make_expert",
]

#: Distillation episodes are seeded ``DISTILL_SEED + i`` (disjoint from the evaluation and test seeds).
DISTILL_SEED = 3_000_000_000


def _lqg(config: EnvConfig, **design: Any) -> Any:
    from agents.controllers.lqg import LQGController, ScheduledLQGController

    return (
        ScheduledLQGController.from_env(config, **design)
        if config.sampled
        else LQGController.from_env(config, **design)
    )


def _lqg_transient(config: EnvConfig, **design: Any) -> Any:
    from agents.controllers.lqg import LQGController, ScheduledLQGController

    if config.sampled:
        return ScheduledLQGController.from_env(config, transient=True, **design)
    return LQGController.from_env(config, transient=True, **design)


def _scheduled_lqg(config: EnvConfig, **design: Any) -> Any:
    from agents.controllers.lqg import ScheduledLQGController

    return ScheduledLQGController.from_env(config, **design)


def _hinf(config: EnvConfig) -> Any:
    from agents.controllers.hinf import HinfController

    return HinfController.from_env(config)


def _mpc(config: EnvConfig) -> Any:
    from agents.controllers.mpc import MPCController

    return MPCController.from_env(config)


def _lqr(config: EnvConfig) -> Any:
    from agents.controllers import LQRController, ScheduledLQRController

    return ScheduledLQRController.from_env(config) if config.sampled else LQRController.from_env(config)


class WingLQG:
    """A privileged teacher: per episode, the transient LQG designed on that episode's own drawn wing at its own
    flow speed (what the student, which sees the sensors only, cannot know; Chen et al. 2019's "learning by
    cheating" teacher). :func:`collect` calls :meth:`begin` with the reset's ``info`` (``params``, ``flow_speed``);
    then it is the predictor protocol over the rows begun, each row its own design."""

    def __init__(self, config: EnvConfig, **design: Any) -> None:
        self.config = config
        self.design = design  # keywords of LQGController.from_env (force_noise)
        self._rows: list[Any] = []

    def begin(self, info: Mapping[str, Any]) -> None:
        """Design one transient LQG per row of the reset's ``info`` (its drawn wing, or the nominal one)."""
        from agents.controllers.lqg import LQGController

        speeds = np.asarray(info["flow_speed"], dtype=float).ravel()
        params = info.get("params")
        wings = [None] * len(speeds) if params is None else list(params)
        base = self.config.replace(uncertainty=None)
        self._rows = [
            LQGController.from_env(
                base if w is None else base.replace(params=w), float(u), transient=True, **self.design
            )
            for w, u in zip(wings, speeds, strict=True)
        ]

    def reset(self) -> None:
        for row in self._rows:
            row.reset()

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        from agents.controllers.base import episode_starts

        obs = np.atleast_2d(np.asarray(observation))
        if len(obs) != len(self._rows):
            raise InvalidParameterError(
                f"WingLQG has {len(self._rows)} rows begun, got {len(obs)} observations "
                "(call begin(info) with the reset's info first)"
            )
        starts = episode_starts(episode_start, len(obs))
        actions = np.stack(
            [
                np.asarray(row.predict(obs[i : i + 1], episode_start=starts[i : i + 1])[0]).reshape(-1)
                for i, row in enumerate(self._rows)
            ]
        ).astype(np.float32)
        return (actions[0] if np.ndim(observation) == 1 else actions), state

    def applied(self, action: Any) -> None:
        """Each row's filter predicts from the torque its plant got (see :func:`collect`)."""
        a = np.atleast_2d(np.asarray(action))
        for i, row in enumerate(self._rows):
            row.applied(a[i : i + 1])


#: Expert name -> builder from the env's configuration (the designs of :mod:`agents.controllers`).
EXPERTS: dict[str, Callable[..., Any]] = {
    "lqg": _lqg,
    "lqg-transient": _lqg_transient,
    "lqg-transient-wing": WingLQG,
    "scheduled-lqg": _scheduled_lqg,
    "hinf": _hinf,
    "mpc": _mpc,
    "lqr": _lqr,
}


#: The LQG experts, whose filter's model-error allowance ``force_noise`` can be given.
FILTERING_EXPERTS = ("lqg", "lqg-transient", "lqg-transient-wing", "scheduled-lqg")


def make_expert(name: str, env_kwargs: Mapping[str, Any] | EnvConfig, force_noise: float | None = None) -> Any:
    """The expert ``name`` (a key of :data:`EXPERTS`) designed for ``env_kwargs``; ``force_noise``: the filter's
    model-error allowance of an LQG expert (:data:`FILTERING_EXPERTS`; ``None``: the design's default)."""
    if name not in EXPERTS:
        raise InvalidParameterError(f"expert must be one of {sorted(EXPERTS)}, got {name!r}")
    config = env_kwargs if isinstance(env_kwargs, EnvConfig) else EnvConfig(**dict(env_kwargs))
    if force_noise is None:
        return EXPERTS[name](config)
    return EXPERTS[name](config, force_noise=_allowance("force_noise", name, force_noise))


def _allowance(what: str, expert: str, force_noise: Any) -> float:
    """``force_noise`` checked: a number >= 0 for one of the LQG experts (the message names ``what``)."""
    if expert not in FILTERING_EXPERTS:
        raise InvalidParameterError(f"{what} is the allowance of an LQG expert {FILTERING_EXPERTS}, not {expert!r}")
    return real(what, force_noise, low=0.0, what="torque units")


@dataclass
class Dataset:
    """Student inputs and expert labels, one row per recorded step (aggregated over DAgger's iterations).

    ``features`` (M, d) the history inputs, ``labels`` (M, n) the expert's actions, ``iteration`` (M,)
    the DAgger iteration that recorded each row (0: the expert's own episodes).
    """

    features: np.ndarray
    labels: np.ndarray
    iteration: np.ndarray

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def extend(self, other: Dataset) -> Dataset:
        return Dataset(
            np.concatenate([self.features, other.features]),
            np.concatenate([self.labels, other.labels]),
            np.concatenate([self.iteration, other.iteration]),
        )


@dataclass
class LinearStudent:
    """A linear policy of the history input, ``clip(W f(h) + b, -1, 1)`` (the predictor protocol over histories);
    ``f`` is ``transform`` (e.g. the scheduled features of :mod:`agents.learning.schedule`) or the identity."""

    W: np.ndarray
    b: np.ndarray | None = None
    transform: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    #: ``h -> (x, b)`` when ``f(h) = kron(x, b)`` (:func:`fit_kron`): the action is computed from the few nonzero
    #: basis values of each row instead of the whole Kronecker product
    factors: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)

    def act(self, features: np.ndarray) -> np.ndarray:
        x = np.asarray(features, dtype=np.float64)
        if self.factors is not None:
            xs, bs = (np.asarray(v, dtype=np.float64) for v in self.factors(x))
            gains = blend_rows(self.W[None], np.zeros(len(xs), dtype=np.intp), bs, bs.shape[1])
            a = np.einsum("raj,rj->ra", gains, xs)
        else:
            a = (x if self.transform is None else self.transform(x)) @ self.W.T
        if self.b is not None:
            a = a + self.b
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """The action for history inputs (one or a batch): ``state`` unchanged (the history is the input)."""
        return self.act(np.atleast_2d(observation))[0 if np.ndim(observation) == 1 else slice(None)], state


def collect(
    expert: Any,
    env_kwargs: Mapping[str, Any],
    spec: HistorySpec,
    *,
    episodes: int,
    seed: int = DISTILL_SEED,
    steps: int | None = None,
    student: Callable[[np.ndarray], np.ndarray] | None = None,
    beta: float = 1.0,
    iteration: int = 0,
) -> tuple[Dataset, dict[str, float]]:
    """Fly ``episodes`` seeded episodes (``seed + i``, ``steps`` long; default the env's) and record the history
    inputs and the expert's actions at every step of every running episode.

    An episode is driven by the expert with probability ``beta`` (drawn per episode from ``seed``),
    otherwise by ``student`` (a function of the history inputs, (N, d) -> (N, n)). An expert with an
    ``applied(action)`` method (the LQG, the scheduled LQG, MPC: their filters predict from the torque
    applied) is told the action the plant received, so that its labels of the student's episodes are
    those of the expert watching that flight; H-infinity's controller state depends on the readings only.
    A privileged expert (:class:`WingLQG`) has ``begin(info)``, called with the reset's ``info`` (one row per
    episode: ``params``, ``flow_speed``) before the first step.
    Returns the data and ``{"student_cost", "expert_cost"}``: the mean episode cost of the episodes each
    drove (``nan`` if none).
    """
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    if not 0.0 <= float(beta) <= 1.0:
        raise InvalidParameterError(f"beta must be in [0, 1], got {beta}")
    if student is None and beta < 1.0:
        raise InvalidParameterError("beta < 1 needs a student to fly the other episodes")
    env = TwoPlateWingVectorEnv(int(episodes), max_episode_steps=steps, **dict(env_kwargs))
    N, T, n = env.num_envs, env.max_episode_steps, env.config.n_act
    obs, info = env.reset(seed=[int(seed) + i for i in range(N)])
    begin = getattr(expert, "begin", None)  # a privileged teacher (WingLQG) designs on each episode's own wing
    if callable(begin):
        begin(info)
    rng = np.random.default_rng([int(seed), int(iteration), 0x44414747])
    by_expert = rng.random(N) < float(beta)
    history = History(spec, N, obs.shape[1], n)
    history.start(obs)
    reset = getattr(expert, "reset", None)
    if callable(reset):
        reset()
    # a filtering expert (LQG, MPC) is told the action applied where the student flies
    tell = getattr(expert, "applied", None) if student is not None and not by_expert.all() else None
    start, alive = np.ones(N, dtype=bool), np.ones(N, dtype=bool)
    cost = np.zeros(N)
    feats, labels = [], []
    for _ in range(T):
        label, _ = expert.predict(obs, episode_start=start, deterministic=True)
        label = np.asarray(label, dtype=np.float32).reshape(N, n)
        feats.append(history.features[alive].astype(np.float64))
        labels.append(label[alive].astype(np.float64))
        action = label if student is None else np.where(by_expert[:, None], label, student(history.features))
        if tell is not None:  # the expert's filter predicts from what the plant got, not from its own label
            tell(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        history.act(action)
        history.observe(obs)
        cost[alive] -= reward[alive]
        start = np.zeros(N, dtype=bool)
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    env.close()
    F, L = np.concatenate(feats), np.concatenate(labels)
    stats = {
        "student_cost": float(cost[~by_expert].mean()) if (~by_expert).any() else float("nan"),
        "expert_cost": float(cost[by_expert].mean()) if by_expert.any() else float("nan"),
    }
    return Dataset(F, L, np.full(len(F), int(iteration), dtype=np.int64)), stats


#: Rows per block of :func:`fit_linear`'s normal equations (bounds the memory of transformed features).
FIT_BLOCK = 16384


def fit_linear(
    data: Dataset,
    ridge: float = 1e-8,
    bias: bool = False,
    transform: Callable[[np.ndarray], np.ndarray] | None = None,
) -> LinearStudent:
    """Ridge least squares ``min |W f(h) (+ b) - a|^2 + ridge tr(diag(F'F)) |W|^2`` (each column's penalty relative
    to its energy, so that the readings and the actions, of different scales, are regularized alike); ``f`` is
    ``transform`` (applied in blocks of rows; the student applies it too) or the identity."""
    H, Y = np.asarray(data.features, dtype=np.float64), np.asarray(data.labels, dtype=np.float64)
    if len(H) == 0:
        raise InvalidParameterError("fit_linear needs at least one row of data")
    G: Any = 0.0
    XY: Any = 0.0
    for s in range(0, len(H), FIT_BLOCK):
        X = H[s : s + FIT_BLOCK] if transform is None else transform(H[s : s + FIT_BLOCK])
        if bias:
            X = np.concatenate([X, np.ones((len(X), 1))], axis=1)
        G = G + X.T @ X
        XY = XY + X.T @ Y[s : s + FIT_BLOCK]
    scale = np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = G / np.outer(scale, scale) + float(ridge) * np.eye(len(G))
    Ws = np.linalg.solve(Gs, XY / scale[:, None])
    W = (Ws / scale[:, None]).T
    return LinearStudent(W[:, :-1], W[:, -1], transform) if bias else LinearStudent(W, None, transform)


def fit_kron(
    data: Dataset,
    factors: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    ridge: float = 1e-8,
) -> LinearStudent:
    """:func:`fit_linear` (no bias) for the features ``f(h) = kron(x, b)`` of ``(x, b) = factors(h)`` ((M, d) and
    (M, w): the scheduled features of :mod:`agents.learning.schedule`, column ``k * w + j`` is ``x_k b_j``), solved
    by their structure: the normal equations need only the pairs of basis functions that are ever nonzero on the
    same row, and split into one system per connected group of them (one per node of the ``nearest`` basis, with
    its time knots). The same solution as ``fit_linear(data, ridge, transform=kron)``, at a fraction of its cost
    when ``b`` is sparse; the student acts from ``(x, b)`` (:func:`~agents.learning.schedule.blend_rows`)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    H, Y = np.asarray(data.features, dtype=np.float64), np.asarray(data.labels, dtype=np.float64)
    if len(H) == 0:
        raise InvalidParameterError("fit_kron needs at least one row of data")
    x, b = (np.asarray(v, dtype=np.float64) for v in factors(H))
    d, w = x.shape[1], b.shape[1]
    nz = b != 0
    together = (nz.T.astype(np.float64) @ nz.astype(np.float64)) > 0
    n_groups, group = connected_components(csr_matrix(together), directed=False)
    W = np.zeros((Y.shape[1], d * w))
    for g in range(n_groups):
        js = np.flatnonzero(group == g)
        m = len(js)
        G = np.zeros((d, m, d, m))
        XY = np.zeros((d, m, Y.shape[1]))
        for i, p in enumerate(js):
            rows = np.flatnonzero(nz[:, p])
            if not rows.size:
                continue
            xp = x[rows]
            XY[:, i] = (xp * b[rows, p][:, None]).T @ Y[rows]
            for j in range(i, m):  # (G is symmetric: each pair once, over the rows where both are nonzero)
                q = js[j]
                if not together[p, q]:
                    continue
                both = rows if j == i else rows[nz[rows, q]]
                xr = xp if j == i else x[both]
                G[:, i, :, j] = (xr * (b[both, p] * b[both, q])[:, None]).T @ xr
                if j != i:
                    G[:, j, :, i] = G[:, i, :, j].T
        G, XY = G.reshape(d * m, d * m), XY.reshape(d * m, -1)
        scale = np.sqrt(np.maximum(np.diag(G), 1e-300))
        Gs = G / np.outer(scale, scale) + float(ridge) * np.eye(len(G))
        Ws = np.linalg.solve(Gs, XY / scale[:, None])
        W[:, (np.arange(d)[:, None] * w + js[None, :]).ravel()] = (Ws / scale[:, None]).T

    def transform(h: np.ndarray) -> np.ndarray:
        xh, bh = factors(h)
        return (np.asarray(xh)[:, :, None] * np.asarray(bh)[:, None, :]).reshape(len(xh), -1)

    return LinearStudent(W, None, transform, factors)


def behaviour_cloning(
    expert: Any,
    env_kwargs: Mapping[str, Any],
    spec: HistorySpec,
    *,
    episodes: int = 256,
    seed: int = DISTILL_SEED,
    steps: int | None = None,
    ridge: float = 1e-8,
) -> tuple[LinearStudent, Dataset]:
    """Fit a :class:`LinearStudent` to the expert's own episodes."""
    data, _ = collect(expert, env_kwargs, spec, episodes=episodes, seed=seed, steps=steps)
    return fit_linear(data, ridge), data


def dagger(
    expert: Any,
    env_kwargs: Mapping[str, Any],
    spec: HistorySpec,
    *,
    iterations: int = 3,
    episodes: int = 256,
    seed: int = DISTILL_SEED,
    steps: int | None = None,
    beta: float = 0.5,
    ridge: float = 1e-8,
    fit: Callable[[Dataset], Any] | None = None,
) -> tuple[Any, Dataset, list[dict[str, float]]]:
    """DAgger: behaviour cloning (iteration 0), then ``iterations`` rounds of flying the student (an episode by the
    expert with probability ``beta^i``), labelling every visited step with the expert's action, aggregating and
    refitting (``fit``: :func:`fit_linear` by default; a student has ``act(features)``).

    Each round flies new episodes (seeds ``seed + i * episodes + ...``). Returns the last student, the aggregated
    data and a log per iteration (rows, the fit's RMS error, the mean episode cost of the student's episodes).
    """
    fit = fit or (lambda d: fit_linear(d, ridge))
    if int(iterations) < 0:
        raise InvalidParameterError(f"iterations must be >= 0, got {iterations}")
    data, stats = collect(expert, env_kwargs, spec, episodes=episodes, seed=seed, steps=steps)
    student = fit(data)
    log = [{"iteration": 0, "rows": len(data), "rms_error": _rms(student, data), **stats}]
    for i in range(1, int(iterations) + 1):
        new, stats = collect(
            expert,
            env_kwargs,
            spec,
            episodes=episodes,
            seed=int(seed) + i * int(episodes),
            steps=steps,
            student=student.act,
            beta=float(beta) ** i,
            iteration=i,
        )
        data = data.extend(new)
        student = fit(data)
        log.append({"iteration": i, "rows": len(data), "rms_error": _rms(student, data), **stats})
    return student, data, log


def _rms(student: Any, data: Dataset) -> float:
    sq = sum(
        float(np.sum((student.act(data.features[s : s + FIT_BLOCK]) - data.labels[s : s + FIT_BLOCK]) ** 2))
        for s in range(0, len(data), FIT_BLOCK)
    )
    return float(np.sqrt(sq / max(data.labels.size, 1)))


# --- torch students (SB3 policies) -----------------------------------------------------------------
def deterministic_action(policy: Any, obs: Any) -> Any:
    """The deterministic action (differentiable, in ``[-1, 1]`` for the squashed ones) of an SB3 policy."""
    import torch

    if hasattr(policy, "get_distribution"):  # actor-critic (PPO): the Gaussian mean
        return policy.get_distribution(obs).distribution.mean
    actor = getattr(policy, "actor", None)
    if actor is None:  # ARS: its own deterministic actor
        return policy(obs)
    if hasattr(actor, "get_action_dist_params"):  # SAC: tanh of the Gaussian mean
        mean, _, _ = actor.get_action_dist_params(obs)
        return torch.tanh(mean)
    return actor(obs)  # TD3


@dataclass
class TorchStudent:
    """An SB3 policy as a student (``act`` on history inputs, numpy); ``pad`` zeros follow the inputs (the entries
    of a privileged critic, :mod:`agents.learning.privileged`, which the actor does not use)."""

    policy: Any
    pad: int = 0

    def act(self, features: np.ndarray) -> np.ndarray:
        import torch

        x = _padded(np.asarray(features, dtype=np.float32), self.pad)
        with torch.no_grad():
            a = deterministic_action(self.policy, torch.as_tensor(x))
        return np.clip(a.cpu().numpy(), -1.0, 1.0).astype(np.float32)


def _padded(x: np.ndarray, pad: int) -> np.ndarray:
    return np.concatenate([x, np.zeros((len(x), pad), dtype=x.dtype)], axis=1) if pad else x


def fit_torch(
    policy: Any,
    data: Dataset,
    *,
    epochs: int = 20,
    batch_size: int = 4096,
    learning_rate: float = 1e-3,
    seed: int = 0,
    pad: int = 0,
) -> TorchStudent:
    """Fit an SB3 policy's deterministic action to the labels (mean squared error, Adam, on the actor's parameters;
    ``pad`` zeros after the inputs, as :class:`TorchStudent`)."""
    import torch

    gen = torch.Generator().manual_seed(int(seed))
    X = torch.as_tensor(_padded(np.asarray(data.features, dtype=np.float32), int(pad)))
    Y = torch.as_tensor(np.asarray(data.labels, dtype=np.float32))
    params = [p for name, p in policy.named_parameters() if not _critic_parameter(name)]
    opt = torch.optim.Adam(params, lr=float(learning_rate))
    policy.set_training_mode(True) if hasattr(policy, "set_training_mode") else None
    for _ in range(int(epochs)):
        order = torch.randperm(len(X), generator=gen)
        for s in range(0, len(X), int(batch_size)):
            idx = order[s : s + int(batch_size)]
            loss = torch.mean((deterministic_action(policy, X[idx]) - Y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.set_training_mode(False) if hasattr(policy, "set_training_mode") else None
    return TorchStudent(policy, int(pad))


def _critic_parameter(name: str) -> bool:
    return any(part in name for part in ("value_net", "critic", "vf_features", "mlp_extractor.value", "log_std", "qf"))


# --- the config key ``distill`` ------------------------------------------------------------------
@dataclass(frozen=True)
class DistillConfig:
    """The training config's ``distill: {expert, iterations, episodes, steps, beta, ridge, epochs, learning_rate,
    force_noise}`` (``force_noise``: the LQG expert's model-error allowance, :func:`make_expert`)."""

    expert: str = "lqg"
    iterations: int = 3
    episodes: int = 256
    steps: int | None = 300
    beta: float = 0.5
    ridge: float = 1e-8
    epochs: int = 20
    learning_rate: float = 1e-3
    force_noise: float | None = None
    extra: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def parse(cls, value: Any) -> DistillConfig | None:
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise InvalidParameterError(f"distill must be a mapping {{expert: ..., iterations: ...}}, got {value!r}")
        allowed = (
            "expert",
            "iterations",
            "episodes",
            "steps",
            "beta",
            "ridge",
            "epochs",
            "learning_rate",
            "force_noise",
        )
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise InvalidParameterError(f"distill: unknown key(s) {unknown}; allowed are {list(allowed)}")
        out = cls(**dict(value))
        if out.expert not in EXPERTS:
            raise InvalidParameterError(f"distill expert must be one of {sorted(EXPERTS)}, got {out.expert!r}")
        for name, low in (("iterations", 0), ("episodes", 1), ("epochs", 1)):
            v = getattr(out, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise InvalidParameterError(f"distill {name} must be an integer >= {low}, got {v!r}")
        if out.steps is not None and (isinstance(out.steps, bool) or not isinstance(out.steps, int) or out.steps < 1):
            raise InvalidParameterError(f"distill steps must be an integer >= 1 or null, got {out.steps!r}")
        if not 0.0 <= float(out.beta) <= 1.0:
            raise InvalidParameterError(f"distill beta must be in [0, 1], got {out.beta!r}")
        if not float(out.ridge) >= 0.0 or not float(out.learning_rate) > 0.0:
            raise InvalidParameterError("distill ridge must be >= 0 and learning_rate > 0")
        if out.force_noise is not None:
            _allowance("distill force_noise", out.expert, out.force_noise)
        return out


def initialize(model: Any, config: Any, seed: int = 0) -> list[dict[str, float]]:
    """Distill the config's expert into ``model``'s policy (before ``learn``; the config's ``distill``, its history
    and env keywords). A :class:`~agents.learning.ars.ScaledLinearPolicy` gets the least-squares gain (its input
    scale divided out); any other SB3 policy is fitted by :func:`fit_torch`. Returns DAgger's log."""
    spec_dc = DistillConfig.parse(getattr(config, "distill", None))
    if spec_dc is None:
        return []
    if config.frame_stack not in (None, 1) or config.previous_action:
        raise InvalidParameterError(
            "distill needs the history input (history: {readings, actions}), not frame_stack or previous_action"
        )
    if config.normalize is not None and config.normalize.get("norm_obs", True):
        raise InvalidParameterError("distill needs normalize: {norm_obs: false} (the student is fitted on raw inputs)")
    spec = HistorySpec.parse(config.history) or HistorySpec(1, 0)
    env_kwargs = dict(config.env_kwargs)
    expert = make_expert(spec_dc.expert, env_kwargs, spec_dc.force_noise)
    policy = model.policy
    seed0 = DISTILL_SEED + 1_000_000 * int(seed)
    from agents.learning.ars import ScaledLinearPolicy

    linear = isinstance(policy, ScaledLinearPolicy)
    if linear or _linear_actor(policy):  # a linear student: the exact least-squares fit (DAgger)
        scheduled = linear and policy.schedule is not None  # the scheduled features kron(x, b(u)[, c(t)])

        def fit_student(d: Dataset) -> LinearStudent:
            return fit_kron(d, policy.factors, spec_dc.ridge) if scheduled else fit_linear(d, spec_dc.ridge)

        student, _, log = dagger(
            expert,
            env_kwargs,
            spec,
            iterations=spec_dc.iterations,
            episodes=spec_dc.episodes,
            seed=seed0,
            steps=spec_dc.steps,
            beta=spec_dc.beta,
            ridge=spec_dc.ridge,
            fit=fit_student,
        )
        if linear:  # ARS's policy
            load_linear(policy, student)
            model.weights = _vector(policy)
        else:  # PPO's linear actor
            load_linear_actor(policy, student)
        return log
    pad = 0
    if getattr(config, "privileged", False):
        from agents.learning.privileged import privileged_dim

        pad = privileged_dim(EnvConfig(**env_kwargs))

    def fit(data: Dataset) -> TorchStudent:
        return fit_torch(policy, data, epochs=spec_dc.epochs, learning_rate=spec_dc.learning_rate, seed=seed, pad=pad)

    _, _, log = dagger(
        expert,
        env_kwargs,
        spec,
        iterations=spec_dc.iterations,
        episodes=spec_dc.episodes,
        seed=seed0,
        steps=spec_dc.steps,
        beta=spec_dc.beta,
        fit=fit,
    )
    if hasattr(model, "actor_target") and hasattr(model, "actor"):  # TD3: the target starts as the actor
        model.actor_target.load_state_dict(model.actor.state_dict())
    return log


def _linear_actor(policy: Any) -> bool:
    """Whether ``policy`` is an :class:`~agents.learning.policies.EquilibriumMlpPolicy` whose actor is linear in its
    scaled observation (``net_arch pi: []``)."""
    from agents.learning.policies import EquilibriumMlpPolicy, ScaledObservation

    return (
        isinstance(policy, EquilibriumMlpPolicy)
        and isinstance(policy.pi_features_extractor, ScaledObservation)
        and len(list(policy.mlp_extractor.policy_net.parameters())) == 0
    )


def load_linear_actor(policy: Any, student: LinearStudent) -> None:
    """Set a linear actor's weights (:func:`_linear_actor`) so that its mean action is ``student``'s (before the
    clipping); the entries beyond the student's inputs (a privileged part) get zero weight."""
    import torch

    scale = policy.pi_features_extractor.scale.cpu().numpy().astype(np.float64).ravel()
    W = np.zeros((student.W.shape[0], scale.size))
    d = student.W.shape[1]
    ok = scale[:d] > 0
    W[:, :d][:, ok] = student.W[:, ok] / scale[:d][ok]
    with torch.no_grad():
        policy.action_net.weight.copy_(torch.as_tensor(W, dtype=torch.float32))
        policy.action_net.bias.zero_()  # (the mean at rest is subtracted: no offset either way)


def load_linear(policy: Any, student: LinearStudent) -> None:
    """Set a :class:`~agents.learning.ars.ScaledLinearPolicy`'s weights so that it acts as ``student`` (fitted on
    :meth:`~agents.learning.ars.ScaledLinearPolicy.features`, the scheduled ones for a scheduled policy)."""
    import torch

    scale = policy.weight_scale
    layer = policy.action_net[0]
    if tuple(student.W.shape) != tuple(layer.weight.shape):
        raise InvalidParameterError(
            f"the student's gain is {tuple(student.W.shape)}, the policy's {tuple(layer.weight.shape)}"
        )
    W = np.zeros_like(student.W)
    ok = scale > 0
    W[:, ok] = student.W[:, ok] / scale[ok]
    with torch.no_grad():
        layer.weight.copy_(torch.as_tensor(W, dtype=torch.float32))
        if layer.bias is not None:
            layer.bias.copy_(
                torch.as_tensor(student.b if student.b is not None else np.zeros(W.shape[0]), dtype=torch.float32)
            )


def _vector(policy: Any) -> Any:
    import torch

    return torch.nn.utils.parameters_to_vector(policy.parameters()).detach()


class HistoryPolicy:
    """A student over history inputs as a controller of the env's own observations (the predictor protocol): it
    keeps the :class:`~agents.learning.memory.History` (rows restarted where ``episode_start`` is true)."""

    def __init__(self, student: Any, spec: HistorySpec, obs_dim: int, n_act: int) -> None:
        self.student, self.spec, self.obs_dim, self.n_act = student, spec, int(obs_dim), int(n_act)
        self.history: History | None = None

    def reset(self) -> None:
        self.history = None

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        n = obs.shape[0]
        if self.history is None or self.history.n != n:
            self.history = History(self.spec, n, self.obs_dim, self.n_act)
            self.history.start(obs)
        else:
            self.history.observe(obs)
            start = (
                np.zeros(n, dtype=bool)
                if episode_start is None
                else np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,))
            )
            if start.any():
                self.history.start(obs, start)
        action = self.student.act(self.history.features)
        self.history.act(action)
        return (action[0] if single else action), state
