"""flutter-env: the two-plate wing of Langthjem & Sugiyama (2011) as a control benchmark.

Importing the package registers the Gymnasium environment ``TwoPlateWing-v0``
(string entry points, so ``gymnasium.make("flutter_env:TwoPlateWing-v0")``
works without a prior import and inside subprocess vector workers).
"""

from gymnasium.envs.registration import register, registry

from flutter_env.errors import ControlDesignError, InvalidParameterError, MissingDependencyError
from flutter_env.params import PRESETS, WingParams, from_dimensional, get_preset

__all__ = [
    "ENV_ID",
    "PRESETS",
    "ControlDesignError",
    "InvalidParameterError",
    "MissingDependencyError",
    "WingParams",
    "__version__",
    "from_dimensional",
    "get_preset",
]


def _version() -> str:
    """The installed distribution's version; an uninstalled checkout reads its ``pyproject.toml``."""
    import re
    from importlib.metadata import PackageNotFoundError, version
    from pathlib import Path

    try:
        return version("flutter-env")
    except PackageNotFoundError:
        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        found = re.search(r'^version = "([^"]+)"', pyproject.read_text(), re.M) if pyproject.is_file() else None
        return found.group(1) if found else "unknown"


__version__ = _version()
ENV_ID = "TwoPlateWing-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="flutter_env.env:TwoPlateWingEnv",
        vector_entry_point="flutter_env.vector_env:TwoPlateWingVectorEnv",
        max_episode_steps=1000,
    )
