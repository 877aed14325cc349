"""Hyperparameters of PPO, SAC, TD3 and RecurrentPPO from YAML in rl-baselines3-zoo's format, validated.

``configs/<algo>.yml`` (``ppo.yml``, ``sac.yml``, ``td3.yml``, ``ppo_lstm.yml``) is keyed by
environment id, exactly like rl-zoo3's ``hyperparams/<algo>.yml`` (rl-zoo3 reads the
``TwoPlateWing-v0`` entry as it is, with ``--gym-packages flutter_env``; its algorithm
``ppo_lstm`` is sb3-contrib's ``RecurrentPPO``). Scenarios are entries named
``"<env id>/<scenario>"``; they hold only what differs from the env's entry (and may
set ``env_kwargs``, which rl-zoo3 takes from its command line instead). rl-zoo3 never
reads them.

Loading uses PyYAML's safe loader (:func:`agents.configs.load_yaml`) and evaluates no strings: ``policy_kwargs`` and
``normalize`` must be mappings (or ``normalize`` a bool); schedules use rl-zoo's
``"lin_<value>"``. A class (``policy``, ``env_wrapper`` entries, ``activation_fn`` and the
other ``*_class``/``*_fn`` entries of ``policy_kwargs``, buffer classes) is named by its
dotted import path, and importing it runs the module's code: every such name is checked
against the allow-list of :mod:`agents.learning.names` (Gymnasium's wrappers, SB3's and
sb3-contrib's classes, ``torch.nn``/``torch.optim``, flutter-env's own modules) before
anything is imported, and a name outside it is an error unless the config is trusted
(``trust_config=True``; ``--trust-config`` on the command line; ``docs/guide/trust.md``). An entry may hold
rl-zoo's own keys (:data:`ZOO_KEYS`; ``noise_type``/``noise_std`` for the off-policy
algorithms) and exactly the constructor arguments of its algorithm; an unknown key or
a bad value (``batch_size: "sixty"``, ``n_steps: -5``, ``gamma: 7``) is an error naming
the key, raised when the file is read.
"""

from __future__ import annotations

import copy
import importlib
import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.configs import config_path
from agents.learning.names import check_name, check_wrapper_arguments, name_kind, resolve_name
from flutter_env.errors import InvalidParameterError, ParameterTypeError, require
from flutter_env.validate import boolean, choice, integer, real

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "TrainConfig",
    "algorithm",
    "algorithm_arguments",
    "load_config",
    "parse_schedule",
    "read_yaml",
    "resolve_class",
]


@dataclass(frozen=True)
class Algorithm:
    """One trainable algorithm: where its class lives, its config file, and how it collects data.

    Attributes
    ----------
    name:
        The ``--algo`` name (rl-zoo3's).
    module, class_name:
        Import path of the Stable-Baselines3 (or sb3-contrib) class (``ppo``: :class:`FastPPO
        <agents.learning.algorithms.FastPPO>`, SB3's PPO with the same updates and a leaner loop).
    config_file:
        Its shipped config (``agents/configs/<name>.yml``).
    off_policy:
        Learns from a replay buffer (SAC, TD3): rl-zoo's ``noise_type``/``noise_std`` apply.
    recurrent:
        Keeps a recurrent state between steps (``RecurrentPPO``).
    requires:
        Packages it needs (a missing one is a ``MissingDependencyError`` with the install command).
    """

    name: str
    module: str
    class_name: str
    config_file: str
    off_policy: bool = False
    recurrent: bool = False
    requires: tuple[str, ...] = ("stable_baselines3",)
    eval_freq: int = 50_000  # default timesteps between evaluations (train's eval_freq=None)
    checkpoint_freq: int = 100_000  # default timesteps between checkpoints

    def cls(self) -> Any:
        """The algorithm class (imported now; a missing package names the install command)."""
        for package in self.requires:
            require(package, "train")
        return getattr(importlib.import_module(self.module), self.class_name)


#: The algorithms of ``flutter-env train --algo``.
ALGORITHMS: dict[str, Algorithm] = {
    # SB3's PPO with a leaner update loop (the same updates; agents.learning.algorithms)
    "ppo": Algorithm("ppo", "agents.learning.algorithms", "FastPPO", "ppo.yml"),
    "sac": Algorithm("sac", "stable_baselines3", "SAC", "sac.yml", off_policy=True),
    "td3": Algorithm("td3", "stable_baselines3", "TD3", "td3.yml", off_policy=True),
    "ppo_lstm": Algorithm(
        "ppo_lstm",
        "sb3_contrib",
        "RecurrentPPO",
        "ppo_lstm.yml",
        recurrent=True,
        requires=("stable_baselines3", "sb3_contrib"),
    ),
    # sb3-contrib's ARS with all candidates in one batched rollout (agents.learning.ars); an iteration is
    # ~300k timesteps, so it is evaluated and checkpointed every few iterations
    "ars": Algorithm(
        "ars",
        "agents.learning.ars",
        "BatchedARS",
        "ars.yml",
        requires=("stable_baselines3", "sb3_contrib"),
        eval_freq=4_000_000,
        checkpoint_freq=5_000_000,
    ),
}

#: rl-zoo3 keys that are not constructor arguments (and, for scenarios, ``env_kwargs``).
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "policy_kwargs", "normalize", "env_wrapper", "frame_stack")
OFF_POLICY_ZOO_KEYS = ("noise_type", "noise_std")
SCENARIO_KEYS = ("env_kwargs",)
#: flutter-env's own keys beside rl-zoo's: ``previous_action`` (the policy also sees its last action,
#: :class:`agents.learning.vec_env.VecPreviousAction`) and ``history`` (the last readings and own actions,
#: :mod:`agents.learning.memory`) and ``distill`` (an expert cloned into the policy before RL,
#: :mod:`agents.learning.distill`) and ``privileged`` (the true state for the critic in training only,
#: :mod:`agents.learning.privileged`) and ``schedule`` (ARS's linear gain scheduled on the observed flow speed,
#: :mod:`agents.learning.schedule`); rl-zoo3 does not know them.
FLUTTER_KEYS = ("previous_action", "history", "distill", "privileged", "schedule")
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")
_NOT_CONFIGURABLE = {
    "self",
    "policy",
    "env",
    "verbose",
    "seed",
    "device",
    "tensorboard_log",
    "_init_setup_model",
    "policy_kwargs",
}
#: Constructor arguments that hold objects: the YAML names them otherwise (rl-zoo's ``noise_type``) or not at all.
_OBJECT_ARGUMENTS = {"action_noise": "use rl-zoo's noise_type and noise_std"}
_SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


def algorithm(name: str) -> Algorithm:
    """The :class:`Algorithm` called ``name`` (one of :data:`ALGORITHMS`)."""
    return ALGORITHMS[choice("algo", name, tuple(ALGORITHMS))]


def algorithm_arguments(name: str) -> dict[str, Any]:
    """Constructor arguments of algorithm ``name`` that a config may set, with their defaults."""
    cls = algorithm(name).cls()
    return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k not in _NOT_CONFIGURABLE}


def resolve_class(path: str, what: str, *, kind: str | None = None, trust: bool = False) -> Any:
    """Import ``"package.module.Name"`` if the allow-list of its kind admits it
    (:func:`agents.learning.names.resolve_name`; ``kind`` defaults to the one of the key ``what`` ends with)."""
    return resolve_name(path, kind or name_kind(what.rsplit(".", 1)[-1]), what, trust=trust)


def parse_schedule(key: str, value: Any) -> float | Callable[[float], float]:
    """A number > 0, or rl-zoo's ``"lin_<initial>"``: ``initial * progress_remaining``."""
    text = f"{key} must be a number > 0 or 'lin_<value>', got {value!r}"
    if isinstance(value, bool):
        raise ParameterTypeError(text)
    if isinstance(value, (int, float)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidParameterError(text)
        return float(value)
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            initial = float(value[4:])
        except ValueError:
            raise InvalidParameterError(text) from None
        if not (math.isfinite(initial) and initial > 0):
            raise InvalidParameterError(text)
        return _Linear(initial)
    raise InvalidParameterError(text)


class _Linear:
    """``initial * progress_remaining`` (picklable, unlike a lambda)."""

    def __init__(self, initial: float) -> None:
        self.initial = initial

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * progress_remaining

    def __repr__(self) -> str:
        return f"lin_{self.initial}"


# --- values of the constructor arguments ------------------------------------------------------------
def _count(name: str, value: Any, low: int, high: int | None = None) -> int:
    """An integer (an integral float, as YAML's ``1.0e6``, too) within ``low..high``."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return integer(name, value, low=low, high=high)


def _optional(check: Callable[[str, Any], Any]) -> Callable[[str, Any], Any]:
    return lambda name, value: None if value is None else check(name, value)


def _train_freq(name: str, value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise InvalidParameterError(f"{name} must be an integer >= 1 or [n, 'step' | 'episode'], got {value!r}")
        return (_count(name, value[0], 1), choice(f"{name} unit", value[1], ("step", "episode")))
    return _count(name, value, 1)


def _gradient_steps(name: str, value: Any) -> int:
    n = _count(name, value, -1)
    if n == 0:
        raise InvalidParameterError(f"{name} must be -1 (as many as environment steps) or >= 1, got 0")
    return n


def _ent_coef(name: str, value: Any) -> Any:
    """SAC: a number >= 0, ``"auto"`` or ``"auto_<initial>"``; PPO: a number >= 0."""
    if isinstance(value, str) and (value == "auto" or value.startswith("auto_")):
        if value != "auto":
            try:
                initial = float(value[5:])
            except ValueError:
                raise InvalidParameterError(
                    f"{name} must be a number >= 0, 'auto' or 'auto_<initial>', got {value!r}"
                ) from None
            if not initial > 0:
                raise InvalidParameterError(f"{name} 'auto_<initial>' needs an initial value > 0, got {value!r}")
        return value
    return real(name, value, low=0.0)


def _target_entropy(name: str, value: Any) -> Any:
    return "auto" if value == "auto" else real(name, value)


def _unit(name: str, value: Any) -> float:
    return real(name, value, low=0.0, high=1.0)


def _positive(name: str, value: Any) -> float:
    return real(name, value, low=0.0, low_open=True)


def _nonnegative(name: str, value: Any) -> float:
    return real(name, value, low=0.0)


def _class_path(name: str, value: Any) -> Any:
    if value is not None:  # its form now; the allow-list and the import with the config's other names (_build)
        check_name(value, name_kind(name), name, trust=True)
    return value


def _kwargs(name: str, value: Any) -> Any:
    if value is not None and not isinstance(value, Mapping):
        raise InvalidParameterError(f"{name} must be a mapping (strings are not evaluated), got {value!r}")
    return value


#: The checks of the constructor arguments (any algorithm that has the argument); each returns the value
#: normalized, or raises naming the key and the allowed range.
_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "n_steps": lambda n, v: _count(n, v, 1),
    "batch_size": lambda n, v: _count(n, v, 1),
    "n_epochs": lambda n, v: _count(n, v, 1),
    "buffer_size": lambda n, v: _count(n, v, 1),
    "learning_starts": lambda n, v: _count(n, v, 0),
    "policy_delay": lambda n, v: _count(n, v, 1),
    "target_update_interval": lambda n, v: _count(n, v, 1),
    "stats_window_size": lambda n, v: _count(n, v, 1),
    "sde_sample_freq": lambda n, v: _count(n, v, -1),
    "train_freq": _train_freq,
    "gradient_steps": _gradient_steps,
    "gamma": _unit,
    "gae_lambda": _unit,
    "tau": lambda n, v: real(n, v, low=0.0, high=1.0, low_open=True),
    "vf_coef": _nonnegative,
    "max_grad_norm": _positive,
    "target_kl": _optional(_positive),
    "target_policy_noise": _nonnegative,
    "target_noise_clip": _nonnegative,
    "ent_coef": _ent_coef,
    "target_entropy": _target_entropy,
    "normalize_advantage": boolean,
    "use_sde": boolean,
    "use_sde_at_warmup": boolean,
    "optimize_memory_usage": boolean,
    "replay_buffer_class": _class_path,
    "replay_buffer_kwargs": _kwargs,
    "rollout_buffer_class": _class_path,
    "rollout_buffer_kwargs": _kwargs,
}


def _by_default(name: str, value: Any, default: Any) -> Any:
    """An argument without its own check: of the type of its default."""
    if isinstance(default, bool):
        return boolean(name, value)
    if isinstance(default, int):
        return _count(name, value, -(2**62))
    if isinstance(default, float):
        return real(name, value)
    if isinstance(default, str) and not isinstance(value, str):
        raise ParameterTypeError(f"{name} must be a string, got {value!r}")
    return value


def check_arguments(algo: str, entry: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The constructor arguments of ``entry`` checked (names and values) for ``algo``; normalized copies."""
    arguments = algorithm_arguments(algo)
    out: dict[str, Any] = {}
    for key, value in entry.items():
        if key in _OBJECT_ARGUMENTS:
            raise InvalidParameterError(f"{where}: {key} cannot be set in a config file; {_OBJECT_ARGUMENTS[key]}")
        if key in _SCHEDULE_KEYS:
            if value is not None or key != "clip_range_vf":
                parse_schedule(key, value)
            out[key] = value
            continue
        check = _CHECKS.get(key)
        try:
            out[key] = check(key, value) if check is not None else _by_default(key, value, arguments.get(key))
        except ValueError as exc:  # InvalidParameterError and ParameterTypeError: name the file and entry
            raise type(exc)(f"{where}: {exc}") from None
    return out


# --- the configuration -------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """A validated, resolved training configuration.

    Attributes
    ----------
    env_id, scenario:
        What was selected (``scenario`` is ``None`` for the env's own entry).
    n_envs, n_timesteps:
        Parallel training environments and total timesteps.
    policy:
        Policy class name as written (``"MlpPolicy"`` or a dotted path).
    policy_kwargs:
        Keyword arguments of the policy.
    normalize:
        ``VecNormalize`` keyword arguments, or ``None`` for no normalization.
    env_wrapper:
        ``[(dotted name, kwargs), ...]`` applied in order to each training env.
    env_kwargs:
        Keyword arguments of ``TwoPlateWing-v0`` (training and evaluation).
    hyperparams:
        The algorithm's own constructor arguments as written (schedules still as strings).
    raw:
        The merged entry as read, for the run folder.
    algo:
        The algorithm (a key of :data:`ALGORITHMS`).
    frame_stack:
        rl-zoo's ``frame_stack``: the policy sees the last ``frame_stack`` observations (``None``: 1).
    previous_action:
        The policy's observation is followed by its own previous action (before any frame
        stacking), as a Kalman filter uses its last command (not an rl-zoo key).
    noise_type, noise_std:
        rl-zoo's action noise of the off-policy algorithms (``None``: none).
    trust_config:
        Resolve the config's dotted names without the allow-list of :mod:`agents.learning.names`
        (not part of the run: :meth:`to_dict` leaves it out).
    history:
        ``{readings: k, actions: m}``: the policy sees the last ``k`` readings and its own last ``m``
        actions (:mod:`agents.learning.memory`; not with ``frame_stack`` or ``previous_action``).
    distill:
        ``{expert: lqg, iterations: 3, ...}``: behaviour cloning and DAgger from a controller into the
        policy before the RL training fine-tunes it (:class:`agents.learning.distill.DistillConfig`).
    schedule:
        ``{basis: hat, size: 3}``: ARS's linear policy with its gain scheduled on the observed flow
        speed over the training env's speed range (:mod:`agents.learning.schedule`).
    """

    env_id: str
    scenario: str | None
    n_envs: int
    n_timesteps: int
    policy: str
    policy_kwargs: dict[str, Any]
    normalize: dict[str, Any] | None
    env_wrapper: list[tuple[str, dict[str, Any]]]
    env_kwargs: dict[str, Any]
    hyperparams: dict[str, Any]
    raw: dict[str, Any] = field(repr=False)
    algo: str = "ppo"
    frame_stack: int | None = None
    previous_action: bool = False
    noise_type: str | None = None
    noise_std: float | None = None
    trust_config: bool = False
    history: dict[str, int] | None = None
    distill: dict[str, Any] | None = None
    privileged: bool = False
    schedule: dict[str, Any] | None = None

    @property
    def ppo(self) -> dict[str, Any]:
        """The constructor arguments (the name of :attr:`hyperparams` when only PPO existed)."""
        return self.hyperparams

    @property
    def algorithm(self) -> Algorithm:
        return ALGORITHMS[self.algo]

    def model_kwargs(self) -> dict[str, Any]:
        """Constructor arguments with schedules turned into callables and ``train_freq`` a tuple."""
        out = dict(self.hyperparams)
        for key in _SCHEDULE_KEYS:
            if key in out and out[key] is not None:
                out[key] = parse_schedule(key, out[key])
        if isinstance(out.get("train_freq"), list):
            out["train_freq"] = tuple(out["train_freq"])
        for key in ("replay_buffer_class", "rollout_buffer_class"):
            if out.get(key) is not None:
                out[key] = resolve_name(out[key], "buffer_class", key, trust=self.trust_config)
        return out

    ppo_kwargs = model_kwargs

    def policy_class(self) -> Any:
        return (
            self.policy
            if "." not in self.policy
            else resolve_name(self.policy, "policy", "policy", trust=self.trust_config)
        )

    def resolved_policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` with class names (``activation_fn``, any ``*_class``/``*_fn``) imported."""
        out = copy.deepcopy(self.policy_kwargs)
        for entry, path, kind in _kwargs_names(self.policy_kwargs, "policy_kwargs"):
            target = out
            *inner, key = entry.split(".")[1:]
            for name in inner:
                target = target[name]
            target[key] = resolve_name(path, kind, entry, trust=self.trust_config)
        return out

    def names(self) -> list[tuple[str, str, str]]:
        """Every dotted name of the config: ``(entry, name, kind)``, a kind of :data:`~agents.learning.names.KINDS`."""
        out = [("policy", self.policy, "policy")] if "." in self.policy else []
        out += [("env_wrapper", name, "env_wrapper") for name, _ in self.env_wrapper]
        out += _kwargs_names(self.policy_kwargs, "policy_kwargs")
        out += [
            (key, self.hyperparams[key], "buffer_class")
            for key in ("replay_buffer_class", "rollout_buffer_class")
            if self.hyperparams.get(key) is not None
        ]
        return out

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration, as plain data (what a run folder records; :meth:`from_dict` reads it)."""
        out: dict[str, Any] = {
            "algo": self.algo,
            "env_id": self.env_id,
            "scenario": self.scenario,
            "n_envs": self.n_envs,
            "n_timesteps": self.n_timesteps,
            "policy": self.policy,
            "policy_kwargs": copy.deepcopy(self.policy_kwargs),
            "normalize": copy.deepcopy(self.normalize),
            "env_wrapper": [{name: dict(kw)} for name, kw in self.env_wrapper],
            "env_kwargs": copy.deepcopy(self.env_kwargs),
        }
        if self.frame_stack is not None:
            out["frame_stack"] = self.frame_stack
        if self.previous_action:
            out["previous_action"] = True
        if self.noise_type is not None:
            out["noise_type"], out["noise_std"] = self.noise_type, self.noise_std
        if self.history is not None:
            out["history"] = dict(self.history)
        if self.distill is not None:
            out["distill"] = dict(self.distill)
        if self.privileged:
            out["privileged"] = True
        if self.schedule is not None:
            out["schedule"] = dict(self.schedule)
        out.update(copy.deepcopy(self.hyperparams))
        return out

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], *, trust_config: bool = False, where: str = "recorded config"
    ) -> TrainConfig:
        """Rebuild (and validate again, names against the allow-list unless ``trust_config``) a configuration
        from :meth:`to_dict`'s output."""
        entry = dict(copy.deepcopy(dict(data)))
        algo = entry.pop("algo", "ppo")
        env_id = entry.pop("env_id", "TwoPlateWing-v0")
        scenario = entry.pop("scenario", None)
        if entry.get("normalize") is None:
            entry["normalize"] = False
        return _build(entry, algo, env_id, scenario, where, trust_config)


#: ``policy_kwargs`` keys that always hold a class name (others do when they end in ``_class`` or ``_fn``).
_CLASS_KEYS = ("activation_fn", "features_extractor_class", "optimizer_class")


def _kwargs_names(kwargs: Mapping[str, Any], prefix: str) -> list[tuple[str, str, str]]:
    """The dotted names in ``policy_kwargs`` (and its nested ``*_kwargs`` mappings): ``(entry, name, kind)``."""
    out: list[tuple[str, str, str]] = []
    for key, value in kwargs.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise InvalidParameterError(f"{prefix} keys must be keyword names (identifiers), got {key!r}")
        entry = f"{prefix}.{key}"
        if key in _CLASS_KEYS or (isinstance(value, str) and "." in value and key.endswith(("_class", "_fn"))):
            out.append((entry, value, name_kind(key)))
        elif isinstance(value, Mapping) and str(key).endswith("_kwargs"):
            out += _kwargs_names(value, entry)
    return out


def _mapping(name: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InvalidParameterError(f"{name} must be a mapping (strings are not evaluated), got {value!r}")
    return dict(value)


def _wrappers(value: Any) -> list[tuple[str, dict[str, Any]]]:
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, Mapping) and len(item) == 1:
            ((name, kwargs),) = item.items()
            out.append((str(name), _mapping(f"env_wrapper {name}", kwargs)))
        else:
            raise InvalidParameterError(f"env_wrapper entries must be a name or {{name: kwargs}}, got {item!r}")
    return out


def _history(value: Any, frame_stack: int | None, previous_action: bool, where: str) -> dict[str, int] | None:
    """The ``history`` key checked (:class:`agents.learning.memory.HistorySpec`), as plain data."""
    from agents.learning.memory import HistorySpec

    try:
        spec = HistorySpec.parse(value)
    except ValueError as exc:
        raise type(exc)(f"{where}: {exc}") from None
    if spec is None:
        return None
    if (frame_stack or 1) > 1 or previous_action:
        raise InvalidParameterError(f"{where}: history replaces frame_stack and previous_action; set only one")
    return spec.to_dict()


def _distill(value: Any, where: str) -> dict[str, Any] | None:
    """The ``distill`` key checked (:class:`agents.learning.distill.DistillConfig`), as plain data."""
    if value is None:
        return None
    from agents.learning.distill import DistillConfig

    try:
        DistillConfig.parse(value)
    except (ValueError, TypeError) as exc:
        raise InvalidParameterError(f"{where}: {exc}") from None
    return dict(value)


def _schedule(value: Any, algo: str, where: str) -> dict[str, Any] | None:
    """The ``schedule`` key checked (:class:`agents.learning.schedule.Schedule`; ARS only), as plain data."""
    from agents.learning.schedule import Schedule

    try:
        spec = Schedule.parse(value)
    except (ValueError, TypeError) as exc:
        raise InvalidParameterError(f"{where}: {exc}") from None
    if spec is None:
        return None
    if algo != "ars":
        raise InvalidParameterError(f"{where}: schedule is a key of ARS's linear policy (algo ars), not of {algo}")
    return spec.to_dict()


def _privileged(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise InvalidParameterError(f"{where}: privileged must be true or false, got {value!r}")
    return value


def _zoo_keys(algo: str) -> tuple[str, ...]:
    return ZOO_KEYS + (OFF_POLICY_ZOO_KEYS if ALGORITHMS[algo].off_policy else ())


def _validate_keys(entry: Mapping[str, Any], algo: str, where: str, allow_scenario_keys: bool) -> None:
    zoo = _zoo_keys(algo)
    allowed = (
        set(zoo)
        | set(FLUTTER_KEYS)
        | set(algorithm_arguments(algo))
        | (set(SCENARIO_KEYS) if allow_scenario_keys else set())
    )
    unknown = sorted(set(entry) - allowed)
    if unknown:
        hint = (
            " (env_kwargs belongs in a scenario entry; rl-zoo3 takes it from --env-kwargs)"
            if "env_kwargs" in unknown
            else ""
        )
        cls = {"FastPPO": "PPO"}.get(ALGORITHMS[algo].class_name, ALGORITHMS[algo].class_name)
        raise InvalidParameterError(
            f"{where}: unknown key(s) {unknown}; allowed are rl-zoo keys {list(zoo)}, "
            f"flutter-env's {list(FLUTTER_KEYS)}, {cls} arguments and, in scenarios, "
            f"{list(SCENARIO_KEYS)}{hint}"
        )


def read_yaml(path: Path) -> Any:
    """:func:`agents.configs.load_yaml` of a file; a syntax error is an ``InvalidParameterError`` naming
    the file and line."""
    require("yaml", "train")
    import yaml

    from agents.configs import load_yaml

    try:
        return load_yaml(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InvalidParameterError(f"{path} is not valid YAML: {' '.join(str(exc).split())}") from None


def load_config(
    path: str | Path | None,
    env_id: str = "TwoPlateWing-v0",
    scenario: str | None = None,
    algo: str = "ppo",
    *,
    trust_config: bool = False,
) -> TrainConfig:
    """Read ``path`` (``None``: the shipped ``configs/<algo>.yml``) and return the validated configuration of
    ``env_id`` (and ``scenario``) for ``algo`` (``"ppo"``, ``"sac"``, ``"td3"`` or ``"ppo_lstm"``).

    Its dotted names must be in the allow-list of :mod:`agents.learning.names` (checked before any is
    imported) unless ``trust_config``: a trusted file may name, and so run, any code."""
    spec = algorithm(algo)
    path = config_path(path, spec.config_file)
    data = read_yaml(path)
    if not isinstance(data, Mapping):
        raise InvalidParameterError(f"{path}: the top level must map env ids to hyperparameters")
    if env_id not in data:
        raise InvalidParameterError(f"{path}: no entry for env {env_id!r}; entries: {sorted(data)}")
    base = _mapping(env_id, data[env_id])
    _validate_keys(base, algo, f"{path}: {env_id}", allow_scenario_keys=False)
    merged = copy.deepcopy(base)
    if scenario is not None:
        key = f"{env_id}/{scenario}"
        if key not in data:
            names = sorted(k.split("/", 1)[1] for k in data if isinstance(k, str) and k.startswith(env_id + "/"))
            raise InvalidParameterError(f"{path}: no scenario {scenario!r} for {env_id}; scenarios: {names}")
        extra = _mapping(key, data[key])
        _validate_keys(extra, algo, f"{path}: {key}", allow_scenario_keys=True)
        for name in ("policy_kwargs", "normalize", "env_kwargs"):
            if isinstance(extra.get(name), Mapping) and isinstance(merged.get(name), Mapping):
                merged[name] = {**merged[name], **extra.pop(name)}
        merged.update(extra)
    return _build(
        merged, algo, env_id, scenario, f"{path}: {env_id}" + (f"/{scenario}" if scenario else ""), trust_config
    )


def _build(
    merged: dict[str, Any], algo: str, env_id: str, scenario: str | None, where: str, trust_config: bool = False
) -> TrainConfig:
    """The :class:`TrainConfig` of a merged entry (every key and value checked, then its names resolved)."""
    _validate_keys({k: v for k, v in merged.items() if k not in SCENARIO_KEYS}, algo, where, allow_scenario_keys=False)
    for key in ("n_envs", "n_timesteps", "policy"):
        if key not in merged:
            raise InvalidParameterError(f"{where} needs {key!r}")
    n_envs = merged["n_envs"]
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise InvalidParameterError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    try:
        n_timesteps = int(float(merged["n_timesteps"]))
    except (TypeError, ValueError):
        raise InvalidParameterError(f"n_timesteps must be a number, got {merged['n_timesteps']!r}") from None
    if n_timesteps < 1:
        raise InvalidParameterError(f"n_timesteps must be >= 1, got {n_timesteps}")
    normalize = merged.get("normalize", False)
    if isinstance(normalize, bool):
        norm = {} if normalize else None
    elif isinstance(normalize, Mapping):
        norm = dict(normalize)
    else:
        raise InvalidParameterError(
            f"normalize must be a bool or a mapping (strings are not evaluated), got {normalize!r}"
        )
    frame_stack = merged.get("frame_stack")
    if frame_stack is not None:
        frame_stack = _count("frame_stack", frame_stack, 1)
    previous_action = merged.get("previous_action", False)
    if not isinstance(previous_action, bool):
        raise InvalidParameterError(f"{where}: previous_action must be true or false, got {previous_action!r}")
    history = _history(merged.get("history"), frame_stack, previous_action, where)
    noise_type, noise_std = merged.get("noise_type"), merged.get("noise_std")
    if noise_type is not None:
        noise_type = choice("noise_type", str(noise_type).strip(), NOISE_TYPES)
        if noise_std is None:
            raise InvalidParameterError(f"{where}: noise_type {noise_type!r} needs noise_std")
        noise_std = real("noise_std", noise_std, low=0.0)
    elif noise_std is not None:
        raise InvalidParameterError(f"{where}: noise_std needs noise_type ({' or '.join(NOISE_TYPES)})")
    hyper = {
        k: v for k, v in merged.items() if k not in _zoo_keys(algo) and k not in SCENARIO_KEYS and k not in FLUTTER_KEYS
    }
    check_arguments(algo, hyper, where)
    defaults = algorithm_arguments(algo)
    if algo == "ars":  # every candidate's episodes at once: one sub-environment each
        n_delta = _count("n_delta", hyper.get("n_delta", defaults["n_delta"]), 1)
        episodes = _count("n_eval_episodes", hyper.get("n_eval_episodes", defaults["n_eval_episodes"]), 1)
        if n_envs != 2 * n_delta * episodes:
            raise InvalidParameterError(
                f"{where}: n_envs must be 2 n_delta n_eval_episodes = 2 x {n_delta} x "
                f"{episodes} = {2 * n_delta * episodes} (each candidate's episodes fly "
                f"at once), got {n_envs}"
            )
    elif not ALGORITHMS[algo].off_policy:
        n_steps = hyper.get("n_steps", defaults["n_steps"])
        batch = hyper.get("batch_size", defaults["batch_size"])
        if n_steps * n_envs < 2:
            raise InvalidParameterError(f"{where}: n_steps * n_envs must be >= 2, got {n_steps} * {n_envs}")
        if batch < 2:
            raise InvalidParameterError(
                f"{where}: batch_size must be >= 2 (advantages are normalized per minibatch), got {batch}"
            )
    config = TrainConfig(
        env_id=env_id,
        scenario=scenario,
        n_envs=n_envs,
        n_timesteps=n_timesteps,
        policy=str(merged["policy"]),
        policy_kwargs=_mapping("policy_kwargs", merged.get("policy_kwargs")),
        normalize=norm,
        env_wrapper=_wrappers(merged.get("env_wrapper")),
        env_kwargs=_mapping("env_kwargs", merged.get("env_kwargs")),
        hyperparams=hyper,
        raw=merged,
        algo=algo,
        frame_stack=frame_stack,
        previous_action=previous_action,
        noise_type=noise_type,
        noise_std=noise_std,
        trust_config=bool(trust_config),
        history=history,
        distill=_distill(merged.get("distill"), where),
        privileged=_privileged(merged.get("privileged", False), where),
        schedule=_schedule(merged.get("schedule"), algo, where),
    )
    # every name against the allow-list before any is imported; then each imported (a bad class name fails here,
    # not after building environments)
    names = [(f"{where}: {entry}", path, kind) for entry, path, kind in config.names()]
    for what, path, kind in names:
        check_name(path, kind, what, trust=config.trust_config)
    for name, kwargs in config.env_wrapper:
        check_wrapper_arguments(kwargs, f"{where}: env_wrapper {name}", trust=config.trust_config)
    for what, path, kind in names:
        resolve_name(path, kind, what, trust=config.trust_config)
    return config
