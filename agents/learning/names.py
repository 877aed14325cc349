"""Dotted names in configuration files (``package.module.Name``), resolved only within an allow-list.

A training config names classes by their import path: its ``policy``, its ``env_wrapper``
entries, the classes and activation functions in ``policy_kwargs`` (``activation_fn``,
``features_extractor_class``, ``optimizer_class``, any ``*_class`` or ``*_fn``), and the
buffer classes of the algorithm. Importing a module runs its code, and the trainer calls
what it names, so a config file is code unless its names are restricted. Every dotted name
of a config is resolved here, by :func:`resolve_name`, and only if it passes two checks:

1. *before anything is imported*: the path is plain identifiers (none starting with ``_``)
   under one of the allowed packages of its kind (:data:`KINDS`: Gymnasium's wrappers,
   Stable-Baselines3's and sb3-contrib's classes, ``torch.nn`` and ``torch.optim``, and
   flutter-env's own ``agents`` and ``flutter_env``);
2. after the import: the object is a class of the kind's base class (a ``gymnasium.Wrapper``
   for ``env_wrapper``, an SB3 ``BasePolicy`` for ``policy``, a ``torch.nn.Module`` for
   ``activation_fn``, ...), defined in an allowed package (not merely re-exported by one).

Anything else is an :class:`UntrustedNameError` naming the entry and the opt-in:
``trust_config=True`` in the Python API, ``--trust-config`` on ``flutter-env train``,
``tune`` and ``benchmark``. A trusted config may name any importable callable; it then runs
whatever it names, with your permissions. The trust model of config files and run folders
is described in one place, ``docs/guide/trust.md``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from flutter_env.errors import InvalidParameterError

__all__ = [
    "KINDS",
    "TRUST_HINT",
    "NameKind",
    "UntrustedNameError",
    "check_name",
    "check_wrapper_arguments",
    "name_kind",
    "resolve_name",
]

#: How to opt in, in every refusal.
TRUST_HINT = (
    "if you trust the file, pass --trust-config (Python: trust_config=True); a trusted config runs the "
    "code it names (see docs/guide/trust.md)"
)

_PROJECT = ("agents", "flutter_env")


@dataclass(frozen=True)
class NameKind:
    """Where names of one kind may point (untrusted): packages, and the base class of what they name."""

    description: str
    roots: tuple[str, ...]
    base: str | None = None  # "module:Class"; None: any class

    def allows(self, path: str) -> bool:
        return any(path == root or path.startswith(root + ".") for root in self.roots)


_SB3 = ("stable_baselines3", "sb3_contrib")
#: The kinds of names a config holds, and what each may name without ``trust_config``.
_WRAPPER_ROOTS = ("gymnasium.wrappers", "stable_baselines3.common", "sb3_contrib.common.wrappers", *_PROJECT)
KINDS: dict[str, NameKind] = {
    "env_wrapper": NameKind("a Gymnasium wrapper class", _WRAPPER_ROOTS, "gymnasium:Wrapper"),
    "policy": NameKind(
        "a Stable-Baselines3 policy class", (*_SB3, *_PROJECT), "stable_baselines3.common.policies:BasePolicy"
    ),
    "activation_fn": NameKind("a torch.nn module class", ("torch.nn", *_PROJECT), "torch.nn:Module"),
    "features_extractor_class": NameKind("a torch.nn module class", (*_SB3, "torch.nn", *_PROJECT), "torch.nn:Module"),
    "optimizer_class": NameKind("a torch optimizer class", ("torch.optim", *_PROJECT), "torch.optim:Optimizer"),
    "buffer_class": NameKind(
        "a Stable-Baselines3 buffer class", (*_SB3, *_PROJECT), "stable_baselines3.common.buffers:BaseBuffer"
    ),
    "class": NameKind("a class", ("gymnasium", "torch.nn", "torch.optim", *_SB3, *_PROJECT)),
}


class UntrustedNameError(InvalidParameterError):
    """A config names something outside the allow-list of its kind (and was not trusted)."""


def name_kind(key: str) -> str:
    """The kind (a key of :data:`KINDS`) of the dotted name held by ``key`` (``policy_kwargs`` keys too)."""
    if key in KINDS:
        return key
    if key.endswith("buffer_class"):
        return "buffer_class"
    return "class"


def _kind(kind: str) -> NameKind:
    if kind not in KINDS:
        raise InvalidParameterError(f"unknown kind of name {kind!r}; kinds: {sorted(KINDS)}")
    return KINDS[kind]


def check_name(path: Any, kind: str, what: str, *, trust: bool = False) -> str:
    """``path`` if it may be imported as a name of ``kind`` (nothing is imported here).

    ``what`` names the entry in the error (``"tune.yml: TwoPlateWing-v0: env_wrapper"``).
    """
    spec = _kind(kind)
    if not isinstance(path, str) or "." not in path:
        raise InvalidParameterError(f"{what} must be a dotted import path like 'package.module.Name', got {path!r}")
    parts = path.split(".")
    if not all(p.isidentifier() for p in parts):
        raise InvalidParameterError(f"{what} {path!r} is not a dotted import path (identifiers joined by dots)")
    if trust:
        return path
    if any(p.startswith("_") for p in parts) or not spec.allows(path):
        raise UntrustedNameError(
            f"{what} {path!r} is outside the names a config may use without trust "
            f"({spec.description} of {', '.join(spec.roots)}); nothing was imported; "
            f"{TRUST_HINT}"
        )
    return path


def _base(spec: NameKind) -> type | None:
    if spec.base is None:
        return None
    module, _, name = spec.base.partition(":")
    return getattr(importlib.import_module(module), name)


def resolve_name(path: Any, kind: str, what: str, *, trust: bool = False) -> Any:
    """Import the object ``path`` names, after :func:`check_name`; untrusted, it must be a class of ``kind``."""
    spec = _kind(kind)
    check_name(path, kind, what, trust=trust)
    module, _, name = path.rpartition(".")
    try:
        obj = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise InvalidParameterError(f"{what} {path!r} cannot be imported: {exc}") from None
    if trust:
        if not callable(obj):
            raise InvalidParameterError(f"{what} {path!r} is not callable (a {type(obj).__name__})")
        return obj
    base = _base(spec)
    defined = getattr(obj, "__module__", None) or ""
    if (
        not isinstance(obj, type)
        or (base is not None and not issubclass(obj, base))
        or not spec.allows(defined + "." + obj.__name__)
    ):
        got = f"a class of {defined}" if isinstance(obj, type) else f"a {type(obj).__name__}"
        raise UntrustedNameError(
            f"{what} {path!r} is not {spec.description} of {', '.join(spec.roots)} (it is {got}); {TRUST_HINT}"
        )
    return obj


def check_wrapper_arguments(kwargs: Any, what: str, *, trust: bool = False) -> None:
    """Refuse strings among the keyword arguments of a named class (a wrapper's), unless ``trust``.

    An allowed class may still act on what its arguments name: SB3's ``Monitor(filename=...)`` writes
    a file, Gymnasium's ``RecordVideo(video_folder=...)`` a folder, wherever the config says. Numbers,
    booleans and ``None`` (also in lists and mappings) are data; a string can be a path or a name, so
    it needs the same trust as a name outside the allow-list.
    """
    if trust:
        return

    def strings(v: Any, at: str) -> list[str]:
        if isinstance(v, str):
            return [at]
        if isinstance(v, dict):
            return [x for k, val in v.items() for x in strings(val, f"{at}.{k}")]
        if isinstance(v, (list, tuple)):
            return [x for i, val in enumerate(v) for x in strings(val, f"{at}[{i}]")]
        return []

    found = [x for k, v in (kwargs or {}).items() for x in strings(v, str(k))]
    if found:
        raise UntrustedNameError(
            f"{what}: the argument(s) {found} are strings, which a config may give a wrapper only with trust "
            f"(a string can name a file or code for the wrapper to use); nothing was imported; {TRUST_HINT}"
        )
