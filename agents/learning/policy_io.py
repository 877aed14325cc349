"""Load a trained run back as a controller, evaluate it, and linearize it like a controller.

:func:`load_policy` returns a :class:`LearnedPolicy`: the model (PPO, SAC, TD3, RecurrentPPO,
ARS with a linear or a recurrent policy) with the run's observation normalization and frame
stacking (if any), answering SB3's ``predict`` protocol, deterministic by default, so that the
same ``rollout``/``evaluate_policy`` code scores it and the LQR. A recurrent or frame-stacked
policy (RecurrentPPO's LSTM, ARS's :class:`~agents.learning.recurrent.GRUPolicy`) carries its
memory in ``predict``'s ``state`` and restarts it where ``episode_start`` is true.
:func:`linearize` differentiates the deterministic torque of a state-feedback policy at the
equilibrium (torch autograd, through the normalization and the action scaling) into an
equivalent gain ``K_pi``, which the shared eigen-analysis
then treats like any state feedback.

Trusted input only: a run folder is code (``docs/guide/trust.md``). ``model.zip`` is
Stable-Baselines3's format, whose data section is unpickled (cloudpickle) on load, and so
are ``vecnormalize.pkl`` and the checkpoints' ``state.pkl``. The normalization statistics
the policy acts with are read from ``vecnormalize.npz`` (``numpy.load(allow_pickle=False)``);
only folders written before it existed fall back to unpickling ``vecnormalize.pkl``. The
model's classes come from its own zip file; the dotted names in the folder's ``config.yml``
are not imported here (the algorithm is one of :data:`agents.learning.config.ALGORITHMS`).

A damaged file (truncated by a full disk or a copy cut short, say) is an error naming it and
what to do, never a traceback from the reader (:func:`read_json`, :func:`damaged_files`).
"""

from __future__ import annotations

import json
import pickle
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.storage import COMPLETE, is_complete, require_complete, write_bytes
from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, require
from flutter_env.plant.config import EnvConfig

__all__ = [
    "LearnedPolicy",
    "ObsStats",
    "PolicyMemory",
    "damaged_files",
    "evaluate_run",
    "is_recurrent",
    "linearize",
    "load_model",
    "load_policy",
    "read_json",
    "read_normalization",
    "save_normalization",
]

RESUME_HINT = "continue it with `flutter-env train --resume --out {run}` or remove it"
#: What to do with a run folder whose file is damaged.
RETRAIN_HINT = "remove {run} and train again"
#: What a reader of a damaged file may raise (the zip, zlib, pickle and numpy readers).
_READ_ERRORS = (
    ValueError,
    KeyError,
    EOFError,
    OSError,
    RuntimeError,
    zipfile.BadZipFile,
    zlib.error,
    pickle.UnpicklingError,
)


def read_json(path: str | Path, hint: str | None = None) -> Any:
    """The JSON in ``path``; a damaged file is an ``InvalidParameterError`` naming it and ``hint``
    (default: remove the run folder it is in and train again)."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        what = hint or RETRAIN_HINT.format(run=path.parent)
        raise InvalidParameterError(f"{path} is damaged (not valid JSON: {exc}); {what}") from None


def _zip_problem(path: Path) -> str | None:
    """Why ``path`` is not an intact zip (``.zip``, ``.npz``), or ``None``.

    The zip's end record must close the file (a truncated SB3 model still holds the end record of
    the zip nested in it, ``policy.pth``, which ``zipfile`` alone would take for the file's), every
    member's checksum must hold, and a model (``*model.zip``) must hold SB3's ``data`` and ``policy.pth``.
    """
    try:
        with path.open("rb") as fh:
            size = fh.seek(0, 2)
            fh.seek(max(0, size - 65_557))  # the end record (22 bytes) and the longest comment
            tail = fh.read()
        end = tail.rfind(b"PK\x05\x06")
        if end < 0 or end + 22 + int.from_bytes(tail[end + 20 : end + 22], "little") != len(tail):
            return "not a readable zip file (truncated: no end record at the end of the file)"
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error, ValueError) as exc:
        return f"not a readable zip file ({exc})"
    if bad is not None:
        return f"member {bad} fails its checksum"
    missing = sorted({"data", "policy.pth"} - names) if path.name.endswith("model.zip") else []
    return f"not a Stable-Baselines3 model: no {', '.join(missing)}" if missing else None


def damaged_files(run_dir: str | Path) -> list[str]:
    """The damaged files of a run folder, each as ``"<name> is damaged (why)"``: the zip files
    (models, normalization statistics, the evaluation log) fully read and checksummed, the JSON
    files parsed, ``config.yml`` read. Pickles are not checked (unpickling runs code)."""
    import yaml

    from agents.configs import load_yaml

    run = Path(run_dir)
    out = []
    for path in sorted(p for p in run.iterdir() if p.is_file()):
        why = None
        if path.suffix in (".zip", ".npz"):
            why = _zip_problem(path)
        elif path.suffix == ".json":
            try:
                json.loads(path.read_text(encoding="utf-8"))
            except (ValueError, UnicodeDecodeError) as exc:
                why = f"not valid JSON: {exc}"
        elif path.name == "config.yml":
            try:
                data = load_yaml(path.read_text(encoding="utf-8"))
                why = None if isinstance(data, dict) else "not a mapping"
            except (yaml.YAMLError, UnicodeDecodeError) as exc:
                why = f"not valid YAML: {' '.join(str(exc).split())}"
        if why is not None:
            out.append(f"{path.name} is damaged ({why})")
    return out


@dataclass(frozen=True)
class ObsStats:
    """What a policy needs of ``VecNormalize`` to act: the observation statistics, clipping and epsilon."""

    mean: FloatArray | None
    var: FloatArray | None
    clip_obs: float = 10.0
    epsilon: float = 1e-8

    @property
    def norm_obs(self) -> bool:
        return self.mean is not None


def save_normalization(path: str | Path, vec_normalize: Any) -> None:
    """Write ``vec_normalize``'s acting statistics to ``path`` (``.npz``, atomically, no pickle)."""
    import io

    arrays: dict[str, Any] = {
        "clip_obs": np.float64(vec_normalize.clip_obs),
        "epsilon": np.float64(vec_normalize.epsilon),
        "norm_obs": np.bool_(vec_normalize.norm_obs),
    }
    if vec_normalize.norm_obs:
        arrays["mean"] = np.asarray(vec_normalize.obs_rms.mean, dtype=np.float64)
        arrays["var"] = np.asarray(vec_normalize.obs_rms.var, dtype=np.float64)
        arrays["count"] = np.float64(vec_normalize.obs_rms.count)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(path, buf.getvalue())


def read_normalization(npz: Path, pkl: Path | None = None) -> ObsStats | None:
    """The statistics in ``npz`` (no pickle), else (old run folders, trusted only) in the pickled ``pkl``."""
    if npz.exists():
        try:
            with np.load(npz, allow_pickle=False) as data:
                clip, eps = float(data["clip_obs"]), float(data["epsilon"])
                if bool(data["norm_obs"]):
                    return ObsStats(np.array(data["mean"]), np.array(data["var"]), clip, eps)
                return ObsStats(None, None, clip, eps)
        except _READ_ERRORS as exc:
            raise InvalidParameterError(
                f"{npz} is damaged (not readable normalization statistics: {exc}); "
                f"{RETRAIN_HINT.format(run=npz.parent)}"
            ) from None
    if pkl is not None and pkl.exists():
        with pkl.open("rb") as fh:
            vn = pickle.load(fh)  # a run folder is trusted input (see the module docstring)
        rms = vn.obs_rms if getattr(vn, "norm_obs", False) else None
        return ObsStats(
            None if rms is None else np.asarray(rms.mean),
            None if rms is None else np.asarray(rms.var),
            float(vn.clip_obs),
            float(vn.epsilon),
        )
    return None


@dataclass(frozen=True)
class PolicyMemory:
    """What a stateful :class:`LearnedPolicy` carries between steps in ``predict``'s ``state``."""

    stack: np.ndarray | None = None
    lstm: Any = None
    action: np.ndarray | None = None
    history: Any = None


@dataclass
class LearnedPolicy:
    """A trained policy as a controller (SB3 ``predict`` protocol).

    Attributes
    ----------
    model:
        The Stable-Baselines3 (or sb3-contrib) model.
    obs_rms:
        Observation statistics (``mean``, ``var``) of ``VecNormalize``, ``None`` if not normalized.
    clip_obs, epsilon:
        ``VecNormalize``'s clipping and epsilon.
    env_config:
        The training env's configuration (wing, actuators, ``max_torque``, ``dt``).
    config:
        The run's resolved config.
    frame_stack:
        Observations stacked per decision (rl-zoo's ``frame_stack``; 1: none).
    previous_action:
        Each observation is followed by the policy's own previous action (zeros at an episode's
        start) before stacking, as :class:`~agents.learning.vec_env.VecPreviousAction` trains it.
    """

    model: Any
    obs_rms: Any
    clip_obs: float
    epsilon: float
    env_config: EnvConfig
    config: dict[str, Any]
    run_dir: Path | None = None
    frame_stack: int = 1
    recurrent: bool = field(default=False)
    previous_action: bool = False
    history: Any = None  # agents.learning.memory.HistorySpec: the last readings and own actions as the input
    privileged: int = 0  # entries only the critic saw in training (privileged: true): zeros here

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        d = obs.shape[-1]  # (statistics of a privileged part beyond the observation are not used)
        z = (obs - self.obs_rms.mean[..., :d]) / np.sqrt(self.obs_rms.var[..., :d] + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def _act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """``model.predict`` for a memoryless policy, without its per-call checks and mode switches.

        A model that is not an SB3 algorithm (no ``policy._predict``) is called through its own ``predict``.

        The same arithmetic as SB3's ``BasePolicy.predict`` (``_predict`` under ``no_grad``, then the
        action unscaled or clipped to the box); evaluations call it a thousand times per episode.
        """
        import torch

        if self.privileged:  # the critic's true state: never given to the deployed policy (its actor ignores it)
            obs = np.concatenate([obs, np.zeros((*obs.shape[:-1], self.privileged), dtype=obs.dtype)], axis=-1)
        policy = getattr(self.model, "policy", None)
        if not hasattr(policy, "_predict"):  # any other model with the SB3 ``predict`` protocol
            return np.asarray(self.model.predict(obs, deterministic=deterministic)[0])
        single = obs.ndim == 1
        with torch.no_grad():
            actions = policy._predict(torch.as_tensor(obs[None] if single else obs), deterministic=deterministic)
        space = policy.action_space
        actions = actions.cpu().numpy().reshape((-1, *space.shape))
        actions = policy.unscale_action(actions) if policy.squash_output else np.clip(actions, space.low, space.high)
        return actions[0] if single else actions

    @property
    def stateful(self) -> bool:
        """Whether ``predict`` carries memory in its ``state`` (frame stacks, LSTM states)."""
        return self.frame_stack > 1 or self.recurrent or self.previous_action or self.history is not None

    def _stack(self, obs: np.ndarray, stack: np.ndarray | None, start: np.ndarray) -> np.ndarray:
        """``VecFrameStack``'s rule: the newest observation last; a new episode starts from zeros."""
        n, d = obs.shape
        if stack is None or stack.shape != (n, d * self.frame_stack):
            stack = np.zeros((n, d * self.frame_stack), dtype=np.float32)
            start = np.ones(n, dtype=bool)
        stack = np.roll(stack, -d, axis=1)
        stack[start] = 0.0
        stack[:, -d:] = obs
        return stack

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        if not self.stateful:
            return self._act(self.normalize(obs), deterministic), state
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        n = batch.shape[0]
        start = (
            np.ones(n, dtype=bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,)).copy()
        )
        memory = state if isinstance(state, PolicyMemory) else PolicyMemory()
        if self.history is not None:
            return self._predict_history(batch, memory, start, single, deterministic)
        stack, lstm, previous = memory.stack, memory.lstm, memory.action
        if self.previous_action:
            space = self.model.policy.action_space
            if previous is None or previous.shape[0] != n:
                previous = np.zeros((n, int(np.prod(space.shape))), dtype=np.float32)
            previous[start] = 0.0
            batch = np.concatenate([batch, previous], axis=1)
        # statistics of the stacked observation (how flutter-env trains) or of one frame (before stacking)
        after_stack = (
            self.frame_stack > 1
            and self.obs_rms is not None
            and np.shape(self.obs_rms.mean)[-1] == batch.shape[-1] * self.frame_stack
        )
        if not after_stack:
            batch = self.normalize(batch)
        if self.frame_stack > 1:
            stack = self._stack(batch, stack, start)
            batch = self.normalize(stack) if after_stack else stack
        if self.recurrent:
            action, lstm = self.model.predict(batch, state=lstm, episode_start=start, deterministic=deterministic)
        else:
            action = self._act(batch, deterministic)
        if self.previous_action:
            space = self.model.policy.action_space
            previous = np.clip(np.asarray(action, dtype=np.float32).reshape(n, -1), space.low, space.high)
        return (action[0] if single else action), PolicyMemory(stack, lstm, previous)

    def _predict_history(
        self, batch: np.ndarray, memory: PolicyMemory, start: np.ndarray, single: bool, deterministic: bool
    ) -> tuple[np.ndarray, Any]:
        """:class:`~agents.learning.memory.History`'s input, as :class:`~agents.learning.vec_env.VecHistory`
        trained it: the rows that start an episode begin from zeros, the others take the new reading."""
        from agents.learning.memory import History

        n = batch.shape[0]
        space = self.model.policy.action_space
        history = memory.history
        if not isinstance(history, History) or history.n != n:
            history = History(self.history, n, batch.shape[1], int(np.prod(space.shape)), space.low, space.high)
            start = np.ones(n, dtype=bool)
        history.observe(batch)
        if start.any():
            history.start(batch, start)
        action = self._act(self.normalize(history.features.copy()), deterministic)
        history.act(np.asarray(action, dtype=np.float32).reshape(n, -1))
        return (action[0] if single else action), PolicyMemory(history=history)


def load_model(cls: Any, path: str | Path, hint: str | None = None, **kwargs: Any) -> Any:
    """``cls.load(path, device="cpu", **kwargs)`` without SB3's spurious n-step warning.

    A saved SAC/TD3 model with ``n_steps > 1`` carries its ``NStepReplayBuffer`` class and
    keywords; SB3 then warns on load that ``n_steps`` is ignored, although the buffer it
    rebuilds from them computes exactly those n-step returns. A damaged file (not an intact
    zip) is an ``InvalidParameterError`` naming it and ``hint`` (default: retrain the run).
    """
    import warnings

    path = Path(path)
    what = hint or RETRAIN_HINT.format(run=path.parent)
    if not path.is_file():
        raise InvalidParameterError(f"{path} is missing; {what}")
    problem = _zip_problem(path)
    if problem is not None:
        raise InvalidParameterError(f"{path} is damaged ({problem}); {what}")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom `replay_buffer_class`")
        try:
            return cls.load(str(path), device="cpu", **kwargs)
        except (EOFError, zipfile.BadZipFile, zlib.error, pickle.UnpicklingError) as exc:
            raise InvalidParameterError(
                f"{path} is damaged (not a readable {cls.__name__} model: {exc}); {what}"
            ) from None


def _env_config(config: dict[str, Any]) -> EnvConfig:
    return EnvConfig(**dict(config.get("env_kwargs") or {}))


def _model_class(config: dict[str, Any]) -> Any:
    from agents.learning.config import algorithm

    return algorithm(str(config.get("algo", "ppo"))).cls()


def _norm_obs_configured(config: dict[str, Any]) -> bool:
    """Whether the run's config normalizes observations (``normalize: true`` means VecNormalize's defaults)."""
    norm = config.get("normalize")
    if norm is None or norm is False:
        return False
    if norm is True:
        return True
    return bool(dict(norm).get("norm_obs", True))


def load_policy(run_dir: str | Path, which: str = "best", *, allow_incomplete: bool = False) -> LearnedPolicy:
    """Load ``best_model.zip`` (``which="best"``) or ``model.zip`` (``"final"``) from a complete run folder.

    An incomplete folder (interrupted or still training: no completion marker) is an error naming it,
    unless ``allow_incomplete``. A run that normalized observations but lacks its statistics file is an
    error too: acting without them would silently feed the policy other inputs than it learned on.
    """
    require("stable_baselines3", "train")
    import yaml

    from agents.configs import load_yaml

    run = Path(run_dir)
    if which not in ("best", "final"):
        raise InvalidParameterError(f"which must be 'best' or 'final', got {which!r}")
    if run.is_dir() and not is_complete(run) and not (run / "run.json").is_file():
        raise InvalidParameterError(
            f"{run} is not a run folder of flutter-env train (no run.json and no "
            f"{COMPLETE}); give the folder a training wrote (train --out)"
        )
    if not allow_incomplete:
        require_complete(run, "run folder", resume_hint=RESUME_HINT.format(run=run))
    prefix = "best_" if which == "best" else ""
    model_path = run / f"{prefix}model.zip"
    if not model_path.exists():
        raise InvalidParameterError(f"{run} is not a run folder: {model_path.name} is missing")
    config_file = run / "config.yml"
    if not config_file.exists():
        raise InvalidParameterError(f"{run} is not a run folder: config.yml is missing")
    try:
        config = load_yaml(config_file.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InvalidParameterError(
            f"{config_file} is damaged (not valid YAML: {' '.join(str(exc).split())}); {RETRAIN_HINT.format(run=run)}"
        ) from None
    if not isinstance(config, dict):
        raise InvalidParameterError(f"{config_file} is damaged (not a mapping); {RETRAIN_HINT.format(run=run)}")
    try:
        _env_config(config)
    except (ValueError, TypeError) as exc:
        raise InvalidParameterError(f"{config_file}: env_kwargs: {exc}; {RETRAIN_HINT.format(run=run)}") from None
    model = load_model(_model_class(config), model_path)
    npz, pkl = run / f"{prefix}vecnormalize.npz", run / f"{prefix}vecnormalize.pkl"
    stats = read_normalization(npz, pkl)
    if _norm_obs_configured(config) and (stats is None or not stats.norm_obs):
        raise InvalidParameterError(
            f"{run}: the run normalizes observations (normalize: {config.get('normalize')}) but {npz.name} is "
            "missing; the policy cannot act without its statistics"
        )
    obs_rms = stats if stats is not None and stats.norm_obs else None
    clip, eps = (stats.clip_obs, stats.epsilon) if stats is not None else (10.0, 1e-8)
    from agents.learning.config import ALGORITHMS

    algo = ALGORITHMS.get(str(config.get("algo", "ppo")))
    return LearnedPolicy(
        model,
        obs_rms,
        clip,
        eps,
        _env_config(config),
        config,
        run,
        frame_stack=int(config.get("frame_stack") or 1),
        recurrent=bool(algo is not None and algo.recurrent) or is_recurrent(model),
        previous_action=bool(config.get("previous_action", False)),
        history=_history_spec(config),
        privileged=_privileged_dim(config),
    )


def is_recurrent(model: Any) -> bool:
    """Whether ``model``'s policy carries a memory of its own between steps (``recurrent``, as
    :class:`~agents.learning.recurrent.GRUPolicy`): :class:`LearnedPolicy` then passes ``predict``'s ``state``
    to the model's ``predict``."""
    return bool(getattr(getattr(model, "policy", None), "recurrent", False))


def _privileged_dim(config: dict[str, Any]) -> int:
    """Entries of the training observation that only the critic saw (``privileged: true``; 0 without)."""
    if not config.get("privileged"):
        return 0
    from agents.learning.privileged import privileged_dim

    return privileged_dim(_env_config(config))


def _history_spec(config: dict[str, Any]) -> Any:
    """The run's :class:`~agents.learning.memory.HistorySpec` (``None`` without ``history``)."""
    from agents.learning.memory import HistorySpec

    return HistorySpec.parse(config.get("history"))


def _require_state_feedback(policy: LearnedPolicy) -> None:
    s = policy.env_config
    if s.observation != "state" or s.observe_actuator or policy.stateful:
        raise InvalidParameterError(
            f"linearize needs a memoryless policy of the state (observation='state', no frame stack, not "
            f"recurrent); this one observes {s.observation!r}"
            f"{' with memory' if policy.stateful else ''}"
        )


def _deterministic_action(net: Any, z: Any) -> Any:
    """The deterministic action of an SB3 policy for the (normalized) observations ``z``, differentiable."""
    if hasattr(net, "get_distribution"):  # actor-critic (PPO)
        return net.get_distribution(z).distribution.mean
    if not hasattr(net, "actor"):  # ARS: the policy is its own deterministic actor (clipped outside)
        return net(z)
    actor = net.actor
    if hasattr(actor, "get_action_dist_params"):  # SAC: tanh of the Gaussian mean
        import torch

        mean, _, _ = actor.get_action_dist_params(z)
        return torch.tanh(mean)
    return actor(z)  # TD3


def linearize(policy: LearnedPolicy, flow_speed: float | None = None) -> FloatArray:
    """Equivalent gain ``K_pi = -d tau / d x`` of the deterministic policy at the equilibrium.

    ``tau = max_torque * mean_action(normalize(obs))`` differentiated with torch autograd
    through the observation normalization and the action scaling, at ``x = 0`` (and
    the given flow speed when the policy observes it). The action clipping is the
    identity there unless the policy's mean action at rest is already saturated.
    Returns (n, nx) (nx 8, or 12 with the lag states of ``aero="unsteady"``).
    """
    require("torch", "train")
    import torch

    _require_state_feedback(policy)
    s = policy.env_config
    obs = np.zeros(s.obs_dim, dtype=np.float32)
    if s.observe_flow_speed:
        u = s.flow_speed[0] if flow_speed is None else float(flow_speed)
        obs[-1] = u
    net = policy.model.policy
    mean = torch.zeros(s.obs_dim) if policy.obs_rms is None else torch.as_tensor(policy.obs_rms.mean).float()
    std = (
        torch.ones(s.obs_dim)
        if policy.obs_rms is None
        else torch.sqrt(torch.as_tensor(policy.obs_rms.var).float() + policy.epsilon)
    )

    def torque(x: torch.Tensor) -> torch.Tensor:
        full = torch.cat([x, torch.as_tensor(obs[s.n_x :])])
        z = full if policy.obs_rms is None else torch.clamp((full - mean) / std, -policy.clip_obs, policy.clip_obs)
        action = _deterministic_action(net, z[None])[0]
        low = torch.as_tensor(net.action_space.low).float()
        high = torch.as_tensor(net.action_space.high).float()
        return torch.clamp(action, low, high) * torch.as_tensor(np.array(s.max_torque)).float()

    with torch.enable_grad():
        J = torch.autograd.functional.jacobian(torque, torch.zeros(s.n_x))
    return -J.detach().double().numpy()


def gain_function(policy: LearnedPolicy) -> FloatArray | Callable[[float], FloatArray]:
    """``K_pi`` (fixed speed) or ``u -> K_pi(u)`` (the policy observes the flow speed)."""
    if policy.env_config.observe_flow_speed:
        return lambda u: linearize(policy, u)
    return linearize(policy)


def evaluate_run(
    run_dir: str | Path, episodes: int = 200, which: str = "best", *, allow_incomplete: bool = False
) -> dict[str, Any]:
    """The targets of a run: its policy and the reference (LQR; LQG for sensor observations) on matched
    held-out test episodes.

    :func:`agents.evaluation.evaluate_against_lqr` on the run's ``env_kwargs``, seeded with
    :data:`agents.evaluation.TEST_SEED` (disjoint from the seeds that selected the best
    checkpoint), full length (``T = 100``).
    """
    from agents.evaluation import evaluate_against_lqr

    policy = load_policy(run_dir, which, allow_incomplete=allow_incomplete)
    out = evaluate_against_lqr(policy, dict(policy.config.get("env_kwargs") or {}), episodes=episodes)
    meta_path = Path(run_dir) / "meta.json"
    meta = read_json(meta_path) if meta_path.exists() else {}
    return {"which": which, **out, "train_seconds": meta.get("train_seconds"), "timesteps": meta.get("timesteps")}
