"""The scalar and small-array validators shared by the model, the environment, the analysis and the CLI.

Every check names the thing it checks and says both what is allowed and what it got:
``"dt must be > 0 (step length), got 0"``. A value of the wrong *type* raises
:class:`~flutter_env.errors.ParameterTypeError` (a ``TypeError`` and a ``ValueError``);
a value of the right type outside its range raises
:class:`~flutter_env.errors.InvalidParameterError` (a ``ValueError``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flutter_env.errors import InvalidParameterError, ParameterTypeError

__all__ = ["boolean", "choice", "integer", "numbers_only", "real", "real_or_range", "reals", "sorted_pair"]


def _is_real(value: Any) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Real)


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"> {low:g}" if low_open else f">= {low:g}")
    if high is not None:
        parts.append(f"< {high:g}" if high_open else f"<= {high:g}")
    return " and ".join(parts)


def real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    what: str = "",
) -> float:
    """``value`` as a finite float within the bounds, or an error naming ``name``.

    Parameters
    ----------
    name:
        How the value is called in the message (a keyword, a field, ``options['state']``...).
    low, high:
        Bounds (``None``: unbounded); ``low_open``/``high_open`` exclude them.
    what:
        A few words on the quantity, put in brackets after the allowed range.
    """
    if not _is_real(value):
        raise ParameterTypeError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidParameterError(f"{name} must be finite, got {v}")
    bad_low = low is not None and (v <= low if low_open else v < low)
    bad_high = high is not None and (v >= high if high_open else v > high)
    if bad_low or bad_high:
        suffix = f" ({what})" if what else ""
        raise InvalidParameterError(f"{name} must be {_bounds_text(low, high, low_open, high_open)}{suffix}, got {v:g}")
    return v


def integer(name: str, value: Any, *, low: int | None = None, high: int | None = None, what: str = "") -> int:
    """``value`` as an ``int`` within the bounds (``bool`` is not an integer here)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ParameterTypeError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        suffix = f" ({what})" if what else ""
        raise InvalidParameterError(
            f"{name} must be an integer {_bounds_text(low, high, False, False)}{suffix}, got {v}"
        )
    return v


def _numbers_inside(value: Any) -> bool:
    """Is ``value`` a real number, a numeric (not boolean) array, or a (nested) list/tuple of those?"""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf" or (value.dtype.kind == "O" and all(map(_numbers_inside, value.flat)))
    if isinstance(value, (list, tuple)):
        return all(_numbers_inside(v) for v in value)
    return _is_real(value)


def numbers_only(name: str, value: Any, expected: str) -> None:
    """Refuse anything but numbers (and nested lists, tuples or arrays of them) before a float conversion:
    ``np.array(value, dtype=float)`` alone would take ``"0.1"`` and ``True`` (as 1.0).

    Raises :class:`~flutter_env.errors.ParameterTypeError` ``"{name} must be {expected}, got ..."``.
    """
    if not _numbers_inside(value):
        raise ParameterTypeError(f"{name} must be {expected} (not strings or booleans), got {value!r}")


def boolean(name: str, value: Any) -> bool:
    """``value`` as a ``bool`` (a Python or numpy bool only); anything else is a ``TypeError`` naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterTypeError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, options: Sequence[Any]) -> Any:
    """``value`` if it is one of ``options`` (a boolean only where an option is one: ``True == 1``)."""
    if isinstance(value, (bool, np.bool_)) and not any(isinstance(o, (bool, np.bool_)) for o in options):
        raise InvalidParameterError(f"{name} must be one of {list(options)}, got {value!r}")
    try:
        ok = value in options
    except TypeError:  # unhashable
        ok = False
    if not ok:
        raise InvalidParameterError(f"{name} must be one of {list(options)}, got {value!r}")
    return value


def real_or_range(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    what: str = "",
) -> tuple[float, float]:
    """A number ``v`` (returned as ``(v, v)``) or a ``(low, high)`` pair with ``low <= high``, both checked."""
    if isinstance(value, (tuple, list, np.ndarray)):
        if len(value) != 2:
            raise InvalidParameterError(f"{name} must be a number or a (low, high) pair, got {value!r}")
        lo = real(f"{name} low", value[0], low=low, high=high, low_open=low_open, what=what)
        hi = real(f"{name} high", value[1], low=low, high=high, low_open=low_open, what=what)
        if hi < lo:
            raise InvalidParameterError(f"{name} must have low <= high, got {value!r}")
        return lo, hi
    if not _is_real(value):
        raise ParameterTypeError(f"{name} must be a number or a (low, high) pair, got {value!r}")
    v = real(name, value, low=low, high=high, low_open=low_open, what=what)
    return v, v


def sorted_pair(name: str, value: Any, *, low: float | None = None, high: float | None = None) -> tuple[float, float]:
    """A ``(low, high)`` pair (a list or tuple of two numbers) with ``low <= high``."""
    if not isinstance(value, (tuple, list, np.ndarray)) or len(value) != 2:
        raise InvalidParameterError(f"{name} must be a (low, high) pair, got {value!r}")
    lo, hi = real_or_range(name, list(value), low=low, high=high)
    return lo, hi


def reals(
    name: str,
    value: Any,
    n: int,
    *,
    low: float | None = None,
    low_open: bool = False,
    what: str = "",
) -> NDArray[np.float64]:
    """A number (repeated ``n`` times) or a sequence of ``n`` numbers, each finite and above ``low``."""
    if isinstance(value, (str, bytes)) or value is None:
        raise ParameterTypeError(f"{name} must be a number or {n} numbers, got {value!r}")
    numbers_only(name, value, f"a number or {n} numbers")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterTypeError(f"{name} must be a number or {n} numbers, got {value!r}") from None
    if arr.ndim == 0:
        if not _is_real(value) and not isinstance(value, np.ndarray):
            raise ParameterTypeError(f"{name} must be a number or {n} numbers, got {value!r}")
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InvalidParameterError(f"{name} must be a number or one per {what or 'entry'} ({n}), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"{name} must be finite, got {value!r}")
    if low is not None and np.any(arr <= low if low_open else arr < low):
        op = ">" if low_open else ">="
        raise InvalidParameterError(f"{name} must be {op} {low:g}, got {value!r}")
    return arr
