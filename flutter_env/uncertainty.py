"""The wing the controller flies is not the one it was designed for: parameter draws, air-data bias, faults.

Parameter uncertainty, ``uncertainty={name: spread, ...}`` for numeric fields of
:class:`~flutter_env.params.WingParams`:

- ``spread`` a number ``s >= 0``: the episode's value is ``nominal * exp(s z)``, ``z`` a
  standard normal truncated at +-3 (drawn by inverse transform from one uniform, so
  every episode takes the same count of random numbers);
- ``[lo, hi]`` with ``0 < lo <= hi``: ``nominal * f``, ``f`` uniform between the factors.

Factors are positive, so a positive parameter stays positive. A draw that is not a valid
wing (a lift point off the chord, a non-positive-definite mass matrix, ...) is *redrawn*:
each episode draws :data:`CANDIDATES` candidate sets at once and flies the first valid
one; if none of them is valid the spreads are too wide and the episode start raises
``InvalidParameterError`` naming them. Parameters with a zero nominal value stay zero.

Air-data bias, ``flow_speed_bias``: the observed flow speed is ``u (1 + e)`` with a
per-episode relative error ``e``: a number ``s`` (``0 <= s < 1/3``) draws ``e = s z``, ``z``
truncated standard normal at +-3; ``[lo, hi]`` (``-1 < lo <= hi``) draws ``e`` uniformly.

Faults, ``faults={"actuator": "theta1", "kind": "stuck" | "loss", "effectiveness": 0.5,
"at": [t_lo, t_hi]}``: from a time drawn uniformly in
``[t_lo, t_hi]`` (nondimensional; the first step whose start is at or after it) that
actuator's input is frozen at the value it had on the step before (``stuck``), or scaled
by ``effectiveness`` in ``[0, 1)`` (``loss``: the remaining share of its authority).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.params import WingParams, valid_wings
from flutter_env.validate import choice, real, real_or_range

__all__ = ["CANDIDATES", "Fault", "Spread", "draw_param_table", "draw_params", "parse_bias", "parse_faults",
           "parse_uncertainty", "truncated_normal", "wings_of"]

#: Candidate parameter sets drawn per episode; the first valid one is flown.
CANDIDATES = 8
_TRUNC = 3.0
_P_LO, _P_HI = float(ndtr(-_TRUNC)), float(ndtr(_TRUNC))


def truncated_normal(uniforms: FloatArray) -> FloatArray:
    """Standard normals truncated at +-3 from uniforms in [0, 1) (inverse transform)."""
    return ndtri(_P_LO + (_P_HI - _P_LO) * np.asarray(uniforms, dtype=float))


@dataclass(frozen=True)
class Spread:
    """How one quantity is drawn: ``"lognormal"`` (``scale = s``) or ``"uniform"`` (``[low, high]``)."""

    kind: str
    scale: float = 0.0
    low: float = 0.0
    high: float = 0.0

    def factor(self, u: FloatArray) -> FloatArray:
        """Multiplicative factors from uniforms ``u`` (parameter uncertainty)."""
        if self.kind == "lognormal":
            return np.exp(self.scale * truncated_normal(u))
        return self.low + (self.high - self.low) * np.asarray(u)

    def error(self, u: FloatArray) -> FloatArray:
        """Additive relative errors from uniforms ``u`` (air-data bias)."""
        if self.kind == "lognormal":
            return self.scale * truncated_normal(u)
        return self.low + (self.high - self.low) * np.asarray(u)

    def to_config(self) -> float | list[float]:
        return self.scale if self.kind == "lognormal" else [self.low, self.high]


def parse_uncertainty(value: Any) -> tuple[tuple[str, Spread], ...]:
    """``None`` or ``{field: spread | [lo, hi]}`` -> ``((field, Spread), ...)`` in ``WingParams`` order."""
    if value is None:
        return ()
    if not isinstance(value, Mapping):
        raise ParameterTypeError(f"uncertainty must be None or a mapping {{parameter: spread}}, got {value!r}")
    names = WingParams.names()
    unknown = sorted(str(k) for k in value if k not in names)
    if unknown:
        raise InvalidParameterError(f"uncertainty: unknown parameter(s) {unknown}; known: {', '.join(names)}")
    out = []
    for name in names:
        if name not in value:
            continue
        spec = value[name]
        where = f"uncertainty[{name!r}]"
        if isinstance(spec, (list, tuple, np.ndarray)):
            lo, hi = real_or_range(where, list(spec), low=0.0, low_open=True, what="factors")
            out.append((name, Spread("uniform", low=lo, high=hi)))
        else:
            out.append((name, Spread("lognormal", scale=real(where, spec, low=0.0, high=2.0, what="log spread"))))
    return tuple(out)


def parse_bias(value: Any) -> Spread | None:
    """``flow_speed_bias``: ``0``/``None`` (none), a spread ``s`` in [0, 1/3), or ``[lo, hi]`` with -1 < lo."""
    if value is None:
        return None
    if isinstance(value, (list, tuple, np.ndarray)):
        lo, hi = real_or_range("flow_speed_bias", list(value), low=-1.0, low_open=True, what="relative error")
        return None if lo == hi == 0.0 else Spread("uniform", low=lo, high=hi)
    s = real("flow_speed_bias", value, low=0.0, high=1.0 / 3.0, high_open=True, what="relative spread")
    return None if s == 0.0 else Spread("lognormal", scale=s)


@dataclass(frozen=True)
class Fault:
    """One actuator fault (see the module docstring)."""

    actuator: str
    index: int  # column of the actuator in the env's action
    kind: str
    effectiveness: float
    at: tuple[float, float]

    def to_config(self) -> dict[str, Any]:
        return {"actuator": self.actuator, "kind": self.kind, "effectiveness": self.effectiveness,
                "at": list(self.at)}  # fmt: skip


def parse_faults(value: Any, actuated: Sequence[str]) -> tuple[Fault, ...]:
    """``None`` or one fault mapping (``actuator`` required; ``kind`` "stuck", ``effectiveness`` 0,
    ``at`` [0, 0] by default); returns ``()`` or a 1-tuple."""
    if value is None:
        return ()
    if isinstance(value, Fault):
        value = value.to_config()
    if not isinstance(value, Mapping):
        raise ParameterTypeError(f"faults must be None or a mapping {{actuator, kind, effectiveness, at}}, "
                                 f"got {value!r}")  # fmt: skip
    unknown = sorted(set(value) - {"actuator", "kind", "effectiveness", "at"})
    if unknown:
        raise InvalidParameterError(f"faults: unknown key(s) {unknown}; allowed: actuator, kind, effectiveness, at")
    name = choice("faults actuator", value.get("actuator"), tuple(actuated))
    kind = choice("faults kind", value.get("kind", "stuck"), ("stuck", "loss"))
    eff = real("faults effectiveness", value.get("effectiveness", 0.0), low=0.0, high=1.0, high_open=True,
               what="remaining share of authority")  # fmt: skip
    at = real_or_range("faults at", value.get("at", [0.0, 0.0]), low=0.0, what="fault time")
    return (Fault(name, list(actuated).index(name), kind, eff, at),)


def draw_params(nominal: WingParams, spreads: Sequence[tuple[str, Spread]], uniforms: FloatArray) -> list[WingParams]:
    """One valid :class:`WingParams` per row of ``uniforms`` (k, CANDIDATES * len(spreads)).

    Row ``i`` holds :data:`CANDIDATES` candidate draws, checked together (:func:`valid_wings`: the
    checks of ``WingParams``); the first valid one is taken.
    """
    return wings_of(draw_param_table(nominal, spreads, uniforms), nominal)


def draw_param_table(nominal: WingParams, spreads: Sequence[tuple[str, Spread]], uniforms: FloatArray) -> FloatArray:
    """:func:`draw_params` as a table (k, 15) of the numeric fields in the order of :meth:`WingParams.names`.

    The candidates are made and checked in turn, each only for the rows without a valid one yet (the
    first is nearly always valid), which takes the same first valid candidate as checking all at once.
    """
    k = uniforms.shape[0]
    m = len(spreads)
    U = uniforms.reshape(k, CANDIDATES, m)
    base = nominal.numeric()
    names = WingParams.names()
    columns = [names.index(name) for name, _ in spreads]
    table = np.empty((k, len(names)))
    table[:] = list(base.values())  # (the fields not drawn: the nominal's, checked as scalars below)
    pending = np.arange(k)
    for c in range(CANDIDATES):
        if pending.size == 0:
            break
        values: dict[str, Any] = dict(base)
        for j, (name, spread) in enumerate(spreads):
            values[name] = base[name] * spread.factor(U[pending, c, j])
        ok = valid_wings(values)
        rows = pending[ok]
        for (name, _), col in zip(spreads, columns, strict=True):
            table[rows, col] = values[name][ok]
        pending = pending[~ok]
    if pending.size == 0:
        return table
    raise InvalidParameterError(
        f"uncertainty spreads {dict((n, s.to_config()) for n, s in spreads)} are too wide: none of "
        f"{CANDIDATES} draws was a valid wing (e.g. a lift point off the chord); narrow them")


def wings_of(table: FloatArray, nominal: WingParams) -> list[WingParams]:
    """The :class:`WingParams` of the rows of a table of valid numeric fields (:func:`draw_param_table`)
    drawn around ``nominal`` (whose ``aero`` they share)."""
    return WingParams._from_table(table, nominal)
