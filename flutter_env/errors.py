"""Exception classes of flutter-env.

Each subclasses a built-in exception, so callers can catch either the specific
class or the built-in one (``except ValueError`` keeps working).
"""

from __future__ import annotations

__all__ = [
    "USER_ERRORS",
    "ControlDesignError",
    "InvalidParameterError",
    "MissingDependencyError",
    "ParameterTypeError",
    "require",
]


class InvalidParameterError(ValueError):
    """A parameter, keyword or option has a value outside its allowed range."""


class ParameterTypeError(InvalidParameterError, TypeError):
    """A parameter has the wrong type (a string where a number belongs, say).

    Both a ``ValueError`` and a ``TypeError``, so that either ``except`` catches it.
    """


class ControlDesignError(ValueError):
    """A controller cannot be designed for the given model (e.g. not stabilizable)."""


class MissingDependencyError(ImportError):
    """An optional dependency is missing; the message carries the install command."""


def require(module: str, extra: str) -> None:
    """Raise :class:`MissingDependencyError` unless ``module`` can be imported.

    Parameters
    ----------
    module:
        Importable module name, e.g. ``"stable_baselines3"``.
    extra:
        The optional-dependency group of ``flutter-env`` that provides it.
    """
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise MissingDependencyError(
            f"{module} is required for this feature; install it with "
            f"`pip install torch==2.13.0 && pip install 'flutter-env[{extra}]'`"
        )


#: The exceptions that mean "the user asked for something invalid": a command line reports them as one
#: line, never a traceback.
USER_ERRORS: tuple[type[Exception], ...] = (InvalidParameterError, ControlDesignError, MissingDependencyError)
