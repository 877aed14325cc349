"""The default config files, shipped inside the package (``agents/configs/*.yml``).

The top-level ``configs/`` of a checkout is a link to the same folder, so that
``rl_zoo3 --conf-file configs/ppo.yml`` and ``flutter-env train --config configs/ppo.yml`` read
the very files the installed package reads when no ``--config`` is given.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import Any

from flutter_env.errors import InvalidParameterError

__all__ = ["config_path", "default_configs", "load_yaml"]

#: YAML 1.2's float (core schema) with an exponent and no dot, ``1e-3``, which YAML 1.1 reads as a string.
_FLOAT_12 = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)$")


def load_yaml(text: str) -> Any:
    """``text`` parsed as YAML with PyYAML's safe loader (no tags that build objects, nothing evaluated)
    and YAML 1.2's floats: ``learning_rate: 1e-3`` is a number, as in rl-zoo's files, where YAML 1.1
    reads a string. Every config, command-line value and run file of the project is read with it."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))
    return yaml.load(text, Loader=Loader)


def default_configs() -> dict[str, Path]:
    """Name -> path of every shipped config file."""
    folder = resources.files("agents") / "configs"
    return {p.name: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".yml")}


def config_path(path: str | Path | None, default: str) -> Path:
    """``path`` if given (it must exist), else the shipped ``default`` (e.g. ``"ppo.yml"``)."""
    if path is None:
        shipped = default_configs()
        if default not in shipped:
            raise InvalidParameterError(f"no shipped config {default!r}; shipped: {sorted(shipped)}")
        return shipped[default]
    p = Path(path)
    if not p.is_file():
        hint = f"; the shipped one is {default} (leave --config out)" if p.name == default else ""
        raise InvalidParameterError(f"config file {p} does not exist{hint}")
    return p
