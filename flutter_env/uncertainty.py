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
one; if none of them is valid, further candidates come from a generator seeded with that
episode's own uniforms (so the episode stays a function of its random numbers: the same
in the single and the vector environment), until one is valid. The environment's
construction estimates the share of valid draws (:func:`valid_share`) and refuses spreads
whose share is below :data:`MIN_VALID_SHARE`, naming them and the share; above it the
:data:`MAX_REDRAWS` further candidates all fail with a probability below ``1e-90``, so a
reset never fails. Parameters with a zero nominal value stay zero.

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

__all__ = [
    "CANDIDATES",
    "MAX_REDRAWS",
    "MIN_VALID_SHARE",
    "Fault",
    "Spread",
    "check_valid_share",
    "draw_param_table",
    "draw_params",
    "parse_bias",
    "parse_faults",
    "parse_uncertainty",
    "truncated_normal",
    "valid_share",
    "wings_of",
]

#: Candidate parameter sets drawn per episode; the first valid one is flown.
CANDIDATES = 8
#: Smallest share of valid wings among the draws that the environments accept (:func:`check_valid_share`).
MIN_VALID_SHARE = 0.05
#: Further candidates of an episode whose :data:`CANDIDATES` are all invalid (from its own uniforms):
#: at a valid share of 0.05 all of them fail with probability ``0.95^4096 < 1e-90``.
MAX_REDRAWS = 4096
#: Draws of :func:`valid_share`'s estimate (a standard error below 0.4 % of the share at 0.05).
SHARE_DRAWS = 4096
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
        return {"actuator": self.actuator, "kind": self.kind, "effectiveness": self.effectiveness, "at": list(self.at)}


def parse_faults(value: Any, actuated: Sequence[str]) -> tuple[Fault, ...]:
    """``None`` or one fault mapping (``actuator`` required; ``kind`` "stuck", ``effectiveness`` 0,
    ``at`` [0, 0] by default); returns ``()`` or a 1-tuple."""
    if value is None:
        return ()
    if isinstance(value, Fault):
        value = value.to_config()
    if not isinstance(value, Mapping):
        raise ParameterTypeError(
            f"faults must be None or a mapping {{actuator, kind, effectiveness, at}}, got {value!r}"
        )
    unknown = sorted(set(value) - {"actuator", "kind", "effectiveness", "at"})
    if unknown:
        raise InvalidParameterError(f"faults: unknown key(s) {unknown}; allowed: actuator, kind, effectiveness, at")
    name = choice("faults actuator", value.get("actuator"), tuple(actuated))
    kind = choice("faults kind", value.get("kind", "stuck"), ("stuck", "loss"))
    eff = real(
        "faults effectiveness",
        value.get("effectiveness", 0.0),
        low=0.0,
        high=1.0,
        high_open=True,
        what="remaining share of authority",
    )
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
    A row whose :data:`CANDIDATES` are all invalid continues with up to :data:`MAX_REDRAWS` candidates
    from a generator seeded with the row's own uniforms (:func:`_redraw`): the same row gives the same
    wing in any batch.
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
    for row in pending.tolist():
        table[row, columns] = _redraw(nominal, spreads, U[row])
    return table


def _candidates(nominal: WingParams, spreads: Sequence[tuple[str, Spread]], U: FloatArray) -> dict[str, Any]:
    """The numeric fields of candidate wings from uniforms ``U`` (n, len(spreads))."""
    values: dict[str, Any] = dict(nominal.numeric())
    for j, (name, spread) in enumerate(spreads):
        values[name] = values[name] * spread.factor(U[:, j])
    return values


def _redraw(nominal: WingParams, spreads: Sequence[tuple[str, Spread]], row: FloatArray) -> list[float]:
    """The drawn fields of the first valid of up to :data:`MAX_REDRAWS` further candidates of one row,
    from a generator seeded with the row's uniforms ``row`` (CANDIDATES, len(spreads))."""
    entropy = np.frombuffer(np.ascontiguousarray(row, dtype=np.float64).tobytes(), dtype=np.uint32)
    rng = np.random.default_rng(np.random.SeedSequence(entropy.tolist()))
    m = len(spreads)
    for _ in range(MAX_REDRAWS // CANDIDATES):
        values = _candidates(nominal, spreads, rng.random((CANDIDATES, m)))
        ok = valid_wings(values)
        if ok.any():
            first = int(np.argmax(ok))
            return [float(values[name][first]) for name, _ in spreads]
    raise InvalidParameterError(
        f"uncertainty spreads {_spreads_text(spreads)} are too wide: none of {CANDIDATES + MAX_REDRAWS} draws "
        "was a valid wing (e.g. a lift point off the chord); narrow them"
    )


def _spreads_text(spreads: Sequence[tuple[str, Spread]]) -> dict[str, Any]:
    return {n: s.to_config() for n, s in spreads}


def valid_share(
    nominal: WingParams, spreads: Sequence[tuple[str, Spread]], draws: int = SHARE_DRAWS, seed: int = 0
) -> float:
    """The share of valid wings (:func:`~flutter_env.params.valid_wings`) among ``draws`` single draws of
    the spreads around ``nominal`` (a fixed seed: the same estimate for the same spreads)."""
    if not spreads:
        return 1.0
    U = np.random.default_rng(seed).random((draws, len(spreads)))
    return float(valid_wings(_candidates(nominal, spreads, U)).mean())


def check_valid_share(nominal: WingParams, spreads: Sequence[tuple[str, Spread]]) -> float:
    """:func:`valid_share`, or ``InvalidParameterError`` naming the spreads and the share if it is below
    :data:`MIN_VALID_SHARE` (so wide that most draws are no wing, and resets could run out of redraws)."""
    share = valid_share(nominal, spreads)
    if share < MIN_VALID_SHARE:
        raise InvalidParameterError(
            f"uncertainty spreads {_spreads_text(spreads)} are too wide: an estimated {share:.1%} of the draws "
            f"around this wing are valid wings (e.g. the lift point stays on the chord), at least "
            f"{MIN_VALID_SHARE:.0%} are needed; narrow them"
        )
    return share


def wings_of(table: FloatArray, nominal: WingParams) -> list[WingParams]:
    """The :class:`WingParams` of the rows of a table of valid numeric fields (:func:`draw_param_table`)
    drawn around ``nominal`` (whose ``aero`` they share)."""
    return WingParams._from_table(table, nominal)
