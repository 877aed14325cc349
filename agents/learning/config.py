"""PPO hyperparameters from YAML in rl-baselines3-zoo's format, validated.

``configs/ppo.yml`` is keyed by environment id, exactly like rl-zoo3's
``hyperparams/ppo.yml`` (rl-zoo3 reads the ``TwoPlateWing-v0`` entry as it is,
with ``--gym-packages flutter_env``). Scenarios are entries named
``"<env id>/<scenario>"``; they hold only what differs from the env's entry
(and may set ``env_kwargs``, which rl-zoo3 takes from its command line instead).
rl-zoo3 never reads them.

Loading uses ``yaml.safe_load`` and evaluates no strings: ``policy_kwargs`` and
``normalize`` must be mappings (or ``normalize`` a bool); a class is named by
its dotted import path; schedules use rl-zoo's ``"lin_<value>"``. An unknown
key, an unknown PPO argument or a bad value is an error naming it.
"""

from __future__ import annotations

import copy
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.configs import config_path
from flutter_env.errors import InvalidParameterError, require

__all__ = ["TrainConfig", "load_config", "parse_schedule", "read_yaml", "resolve_class"]

#: rl-zoo3 keys that are not PPO arguments (and, for scenarios, ``env_kwargs``).
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "policy_kwargs", "normalize", "env_wrapper")
SCENARIO_KEYS = ("env_kwargs",)
_NOT_CONFIGURABLE = {"self", "policy", "env", "verbose", "seed", "device", "tensorboard_log", "_init_setup_model"}
_SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


def _ppo_arguments() -> set[str]:
    require("stable_baselines3", "train")
    from stable_baselines3 import PPO

    return set(inspect.signature(PPO.__init__).parameters) - _NOT_CONFIGURABLE


def resolve_class(path: str, what: str) -> Any:
    """Import ``"package.module.Name"`` (no evaluation of anything else)."""
    if not isinstance(path, str) or "." not in path:
        raise InvalidParameterError(f"{what} must be a dotted import path like 'package.module.Name', got {path!r}")
    module, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise InvalidParameterError(f"{what} {path!r} cannot be imported: {exc}") from None


def parse_schedule(key: str, value: Any) -> float | Callable[[float], float]:
    """A number, or rl-zoo's ``"lin_<initial>"``: ``initial * progress_remaining``."""
    if isinstance(value, bool):
        raise InvalidParameterError(f"{key} must be a number or 'lin_<value>', got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            initial = float(value[4:])
        except ValueError:
            raise InvalidParameterError(f"{key} must be a number or 'lin_<value>', got {value!r}") from None
        return _Linear(initial)
    raise InvalidParameterError(f"{key} must be a number or 'lin_<value>', got {value!r}")


class _Linear:
    """``initial * progress_remaining`` (picklable, unlike a lambda)."""

    def __init__(self, initial: float) -> None:
        self.initial = initial

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * progress_remaining

    def __repr__(self) -> str:
        return f"lin_{self.initial}"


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
    ppo:
        PPO's own arguments as written (schedules still as strings).
    raw:
        The merged entry as read, for the run folder.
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
    ppo: dict[str, Any]
    raw: dict[str, Any] = field(repr=False)

    def ppo_kwargs(self) -> dict[str, Any]:
        """PPO arguments with schedules turned into callables."""
        out = dict(self.ppo)
        for key in _SCHEDULE_KEYS:
            if key in out and out[key] is not None:
                out[key] = parse_schedule(key, out[key])
        return out

    def policy_class(self) -> Any:
        return self.policy if "." not in self.policy else resolve_class(self.policy, "policy")

    def resolved_policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` with class names (``activation_fn``, ...) imported."""
        out = copy.deepcopy(self.policy_kwargs)
        for key in ("activation_fn", "features_extractor_class", "optimizer_class"):
            if key in out:
                out[key] = resolve_class(out[key], f"policy_kwargs.{key}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration, as plain data (what a run folder records)."""
        return {
            "env_id": self.env_id,
            "scenario": self.scenario,
            "n_envs": self.n_envs,
            "n_timesteps": self.n_timesteps,
            "policy": self.policy,
            "policy_kwargs": copy.deepcopy(self.policy_kwargs),
            "normalize": copy.deepcopy(self.normalize),
            "env_wrapper": [{name: dict(kw)} for name, kw in self.env_wrapper],
            "env_kwargs": copy.deepcopy(self.env_kwargs),
            **copy.deepcopy(self.ppo),
        }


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
            (name, kwargs), = item.items()
            out.append((str(name), _mapping(f"env_wrapper {name}", kwargs)))
        else:
            raise InvalidParameterError(f"env_wrapper entries must be a name or {{name: kwargs}}, got {item!r}")
    return out


def _validate(entry: dict[str, Any], where: str, allow_scenario_keys: bool) -> None:
    allowed = set(ZOO_KEYS) | _ppo_arguments() | (set(SCENARIO_KEYS) if allow_scenario_keys else set())
    unknown = sorted(set(entry) - allowed)
    if unknown:
        hint = (" (env_kwargs belongs in a scenario entry; rl-zoo3 takes it from --env-kwargs)"
                if "env_kwargs" in unknown else "")  # fmt: skip
        raise InvalidParameterError(f"{where}: unknown key(s) {unknown}; allowed are rl-zoo keys {list(ZOO_KEYS)}"
                                    f", PPO arguments and, in scenarios, {list(SCENARIO_KEYS)}{hint}")  # fmt: skip


def read_yaml(path: Path) -> Any:
    """``yaml.safe_load`` of a file; a syntax error is an ``InvalidParameterError`` naming the file and line."""
    require("yaml", "train")
    import yaml

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InvalidParameterError(f"{path} is not valid YAML: {' '.join(str(exc).split())}") from None


def load_config(path: str | Path | None, env_id: str = "TwoPlateWing-v0", scenario: str | None = None) -> TrainConfig:
    """Read ``path`` (``None``: the shipped ``configs/ppo.yml``) and return the validated configuration of
    ``env_id`` (and ``scenario``)."""
    path = config_path(path, "ppo.yml")
    data = read_yaml(path)
    if not isinstance(data, Mapping):
        raise InvalidParameterError(f"{path}: the top level must map env ids to hyperparameters")
    if env_id not in data:
        raise InvalidParameterError(f"{path}: no entry for env {env_id!r}; entries: {sorted(data)}")
    base = _mapping(env_id, data[env_id])
    _validate(base, f"{path}: {env_id}", allow_scenario_keys=False)
    merged = copy.deepcopy(base)
    if scenario is not None:
        key = f"{env_id}/{scenario}"
        if key not in data:
            names = sorted(k.split("/", 1)[1] for k in data if isinstance(k, str) and k.startswith(env_id + "/"))
            raise InvalidParameterError(f"{path}: no scenario {scenario!r} for {env_id}; scenarios: {names}")
        extra = _mapping(key, data[key])
        _validate(extra, f"{path}: {key}", allow_scenario_keys=True)
        for name in ("policy_kwargs", "normalize", "env_kwargs"):
            if isinstance(extra.get(name), Mapping) and isinstance(merged.get(name), Mapping):
                merged[name] = {**merged[name], **extra.pop(name)}
        merged.update(extra)
    for key in ("n_envs", "n_timesteps", "policy"):
        if key not in merged:
            raise InvalidParameterError(f"{path}: {env_id} needs {key!r}")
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
        raise InvalidParameterError(f"normalize must be a bool or a mapping (strings are not evaluated), "
                                    f"got {normalize!r}")  # fmt: skip
    ppo = {k: v for k, v in merged.items() if k not in ZOO_KEYS and k not in SCENARIO_KEYS}
    for key in _SCHEDULE_KEYS:
        if key in ppo and ppo[key] is not None:
            parse_schedule(key, ppo[key])  # validates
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
        ppo=ppo,
        raw=merged,
    )
    config.policy_class()  # a bad class name fails here, not after building environments
    config.resolved_policy_kwargs()
    for name, _ in config.env_wrapper:
        resolve_class(name, "env_wrapper")
    return config
