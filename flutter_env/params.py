"""Nondimensional parameters of the two-plate wing (Langthjem & Sugiyama 2011, eq. 15).

All quantities are nondimensional as in eq. (15) of the paper: lengths by the
inner plate's span ``l1``, stiffnesses and torques by the reference stiffness
``k0``, time by ``1/omega0`` and the flow speed by ``l1 * omega0``.

The two presets reproduce Section 5 of the paper exactly::

    >>> from flutter_env.params import get_preset
    >>> p = get_preset("fig2")
    >>> p.k1, p.g1
    (0.1, 1.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flutter_env.errors import InvalidParameterError
from flutter_env.model import UNSTEADY_DEFAULTS
from flutter_env.validate import choice, real

__all__ = [
    "AERO_LAWS",
    "PRESETS",
    "DimensionalScales",
    "UnsteadyLift",
    "WingParams",
    "from_dimensional",
    "get_preset",
    "stacked_fields",
    "valid_wings",
]


#: The lift laws (see :mod:`flutter_env.model`): the paper's (2)-(3) as printed, the
#: quasi-steady law with the physical sign of the plunge-rate term, and that law's lift lagged
#: by Wagner's function (two lag states per plate, :class:`UnsteadyLift`).
AERO_LAWS = ("paper", "quasi-steady", "unsteady")


@dataclass(frozen=True)
class UnsteadyLift:
    """Settings of the unsteady lift law (``aero="unsteady"``, see :mod:`flutter_env.model`).

    Wagner's indicial function in R. T. Jones' two-term form,
    ``phi(s) = 1 - A1 exp(-b1 s) - A2 exp(-b2 s)``, ``s`` the reduced time in semi-chords
    travelled (nondimensional: ``s = 2 u tau / (a + b)``). The defaults are Jones' constants.

    Attributes
    ----------
    A1, A2:
        Amplitudes of the two lag terms, ``>= 0`` with ``A1 + A2 <= 1`` (so that
        ``phi(0) = 1 - A1 - A2 >= 0`` and ``phi`` rises monotonically to 1). Defaults 0.165, 0.335.
    b1, b2:
        Their rates per semi-chord travelled, ``> 0``. Defaults 0.0455, 0.3.
    downwash_x:
        Chordwise position ``x`` (the axis of Fig. 1, torsion axis at 0, leading edge at
        ``-a``, trailing edge at ``b``) whose normal velocity sets each plate's angle of attack,
        ``-a <= downwash_x <= b`` (checked by :class:`WingParams`). Default 0: the torsion axis,
        as in the paper's and the quasi-steady law (their lift has no pitch-rate term); thin
        airfoil theory's three-quarter-chord point is ``x = b - (a + b) / 4``. The lift itself
        acts where the wing puts it, at ``x = -xi``, ``y = gamma1, gamma2``.
    apparent_mass:
        Add the non-circulatory (apparent-mass) forces of thin-airfoil theory (default ``False``):
        the added mass and damping of :func:`flutter_env.model.apparent_mass_matrices`.
    lift_slope:
        The lift-curve slope ``C`` of eqs. (2)-(3) contained in ``chi``, ``> 0``, default ``2 pi``
        (thin airfoil, as Wagner's function assumes). Used by ``apparent_mass`` only: the air
        density enters the apparent mass as ``2 pi chi / C`` in the units of eq. (15).
    """

    A1: float = UNSTEADY_DEFAULTS["A1"]
    b1: float = UNSTEADY_DEFAULTS["b1"]
    A2: float = UNSTEADY_DEFAULTS["A2"]
    b2: float = UNSTEADY_DEFAULTS["b2"]
    downwash_x: float = UNSTEADY_DEFAULTS["downwash_x"]
    apparent_mass: bool = UNSTEADY_DEFAULTS["apparent_mass"]
    lift_slope: float = UNSTEADY_DEFAULTS["lift_slope"]

    def __post_init__(self) -> None:
        if not isinstance(self.apparent_mass, (bool, np.bool_)):
            raise InvalidParameterError(f"unsteady.apparent_mass must be True or False, got {self.apparent_mass!r}")
        object.__setattr__(self, "apparent_mass", bool(self.apparent_mass))
        for name in ("A1", "b1", "A2", "b2", "downwash_x", "lift_slope"):
            object.__setattr__(self, name, real(f"unsteady.{name}", getattr(self, name)))
        real("unsteady.lift_slope", self.lift_slope, low=0.0, low_open=True, what="lift-curve slope C per rad")
        for name in ("A1", "A2"):
            real(f"unsteady.{name}", getattr(self, name), low=0.0, high=1.0, what="lag amplitude")
        for name in ("b1", "b2"):
            real(f"unsteady.{name}", getattr(self, name), low=0.0, low_open=True, what="lag rate per semi-chord")
        real("unsteady.A1 + unsteady.A2", self.A1 + self.A2, high=1.0, what="phi(0) = 1 - A1 - A2 >= 0")

    def indicial(self, s: Any) -> Any:
        """Wagner's function ``phi(s)`` in Jones' form at reduced times ``s >= 0``."""
        s = np.asarray(s, dtype=float)
        return 1.0 - self.A1 * np.exp(-self.b1 * s) - self.A2 * np.exp(-self.b2 * s)

    def theodorsen(self, k: Any) -> Any:
        """The frequency response of :meth:`indicial`: Jones' approximation of Theodorsen's ``C(k)``,
        ``1 - A1 i k / (i k + b1) - A2 i k / (i k + b2)``, at reduced frequencies ``k = omega (a + b) / (2 u)``."""
        ik = 1j * np.asarray(k, dtype=float)
        return 1.0 - self.A1 * ik / (ik + self.b1) - self.A2 * ik / (ik + self.b2)

    def to_dict(self) -> dict[str, float | bool]:
        """The fields as a plain ``dict``."""
        return dataclasses.asdict(self)


def _check_range(
    name: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    what: str = "",
) -> None:
    real(name, value, low=low, high=high, low_open=low_open, what=what)


@dataclass(frozen=True)
class WingParams:
    """Nondimensional parameters of eqs. (15)-(16).

    Every field is nondimensional (see eq. 15). Construction validates every
    value and raises :class:`~flutter_env.errors.InvalidParameterError` (a
    ``ValueError``) naming the field; unknown names are a ``TypeError``.
    Use :func:`dataclasses.replace` (or :meth:`replace`) for variations.

    Attributes
    ----------
    l:
        Span ratio ``l2 / l1`` of the outer to the inner plate, > 0.
    a, b:
        Distances from the torsion axis (the y-axis) to the leading and the
        trailing edge, >= 0, with chord ``a + b > 0``.
    gamma1, gamma2:
        Spanwise positions of the lift forces on the inner and the outer plate,
        measured from each plate's root: ``0 <= gamma1 <= 1``, ``0 <= gamma2 <= l``.
    xi:
        Chordwise position of the lift forces, at ``x = -xi`` (ahead of the
        axis for ``xi > 0``): ``-b <= xi <= a`` so that it lies on the chord.
    chi:
        Aerodynamic load factor ``C rho (l1 omega0)^2 l1^3 / (2 k0)``, >= 0.
    c1, c2, d1, d2:
        Bending (c) and torsional (d) dashpot constants, >= 0.
    k1, k2, g1, g2:
        Bending (k) and torsional (g) spring constants, > 0.
    aero:
        The lift law: ``"paper"`` (eqs. 2-3 as printed, the default),
        ``"quasi-steady"`` (the plunge-rate term with the physical sign) or ``"unsteady"``
        (the quasi-steady lift lagged by Wagner's function, two lag states per plate; see
        :mod:`flutter_env.model`). Not a number: :meth:`names` lists the numeric fields.
    unsteady:
        The :class:`UnsteadyLift` settings (Jones' constants by default; a mapping of its
        fields is accepted); used by ``aero="unsteady"`` only, shown and exported only then.
    """

    l: float
    a: float
    b: float
    gamma1: float
    gamma2: float
    xi: float
    chi: float
    c1: float
    c2: float
    d1: float
    d2: float
    k1: float
    k2: float
    g1: float
    g2: float
    aero: str = "paper"
    unsteady: UnsteadyLift = dataclasses.field(default=UnsteadyLift(), repr=False)

    def __post_init__(self) -> None:
        for name in self.names():
            object.__setattr__(self, name, real(name, getattr(self, name)))
        choice("aero", self.aero, AERO_LAWS)
        if isinstance(self.unsteady, Mapping):
            object.__setattr__(self, "unsteady", UnsteadyLift(**self.unsteady))
        elif not isinstance(self.unsteady, UnsteadyLift):
            raise InvalidParameterError(
                f"unsteady must be an UnsteadyLift or a mapping of its fields, got {self.unsteady!r}"
            )
        for name, value, low, high, low_open, what in _constraints(self.numeric()):
            _check_range(name, value, low, high, low_open=low_open, what=what)
        _check_range("unsteady.downwash_x", self.unsteady.downwash_x, -self.a, self.b, what="on the chord, -a..b")
        # Deferred import: model imports this module.
        from flutter_env.model import mass_matrix

        try:
            np.linalg.cholesky(mass_matrix(self))
        except np.linalg.LinAlgError:
            raise InvalidParameterError(
                f"the mass matrix of eq. (16) must be positive definite; it is not for {self}"
            ) from None

    @classmethod
    def _from_table(cls, table: NDArray[np.float64], base: WingParams) -> list[WingParams]:
        """Wings from a table (k, 15) of numeric fields (in the order of :meth:`names`) that
        :func:`valid_wings` has already checked (no second check); ``aero`` and every column equal to
        ``base``'s field throughout are ``base``'s, so only the other columns are set one by one."""
        base_row = np.array([getattr(base, name) for name in _NAMES])
        own = np.flatnonzero((table != base_row).any(axis=0))
        fields_ = [base.__dict__.copy() for _ in range(len(table))]
        for j in own.tolist():
            name = _NAMES[j]
            for d, v in zip(fields_, table[:, j].tolist(), strict=True):
                d[name] = v
        new, set_ = object.__new__, object.__setattr__
        out = []
        for d in fields_:
            obj = new(cls)
            set_(obj, "__dict__", d)
            out.append(obj)
        return out

    def replace(self, **changes: float) -> WingParams:
        """Return a copy with some fields changed (validated; unknown names: ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        fields_ = ", ".join(f"{name}={getattr(self, name)!r}" for name in (*self.names(), "aero"))
        extra = f", unsteady={self.unsteady!r}" if self.aero == "unsteady" else ""
        return f"{type(self).__name__}({fields_}{extra})"

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain ``dict`` (JSON-serializable), ``aero`` included (and, for
        ``aero="unsteady"``, the ``unsteady`` settings as a dict)."""
        out: dict[str, Any] = {name: getattr(self, name) for name in (*self.names(), "aero")}
        if self.aero == "unsteady":
            out["unsteady"] = self.unsteady.to_dict()
        return out

    def numeric(self) -> dict[str, float]:
        """The numeric fields (everything but ``aero``), in the order of eq. (15)."""
        return {name: getattr(self, name) for name in self.names()}

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The numeric field names, in the order of eq. (15) (``aero`` and ``unsteady`` are not among them)."""
        return tuple(f.name for f in fields(cls) if f.name not in ("aero", "unsteady"))


_NAMES = WingParams.names()


def _constraints(v: Mapping[str, Any]) -> list[tuple[str, Any, float | Any, float | Any | None, bool, str]]:
    """The ranges of the fields: ``(name, value, low, high, low_open, what)``; values may be arrays."""
    out: list[tuple[str, Any, Any, Any, bool, str]] = [
        ("l", v["l"], 0.0, None, True, "span ratio l2/l1"),
        ("a", v["a"], 0.0, None, False, "axis to leading edge"),
        ("b", v["b"], 0.0, None, False, "axis to trailing edge"),
        ("a + b", v["a"] + v["b"], 0.0, None, True, "chord"),
        ("gamma1", v["gamma1"], 0.0, 1.0, False, "lift point on the inner plate"),
        ("gamma2", v["gamma2"], 0.0, v["l"], False, "lift point on the outer plate, l"),
        ("xi", v["xi"], -v["b"], v["a"], False, "lift point on the chord, -b..a"),
        ("chi", v["chi"], 0.0, None, False, "aerodynamic load factor"),
    ]
    out += [(n, v[n], 0.0, None, False, "damping") for n in ("c1", "c2", "d1", "d2")]
    out += [(n, v[n], 0.0, None, True, "stiffness") for n in ("k1", "k2", "g1", "g2")]
    return out


def valid_wings(values: Mapping[str, Any]) -> NDArray[np.bool_]:
    """Elementwise: do arrays of field values (one common shape) make valid wings (the checks of
    :class:`WingParams`: finite, every range, a positive definite mass matrix)?"""
    from flutter_env.model import mass_matrix

    v = {n: np.asarray(values[n], dtype=float) for n in WingParams.names()}
    ok = np.ones(np.broadcast_shapes(*(x.shape for x in v.values())), dtype=bool)
    for x in v.values():
        ok &= np.isfinite(x)
    for _, value, low, high, low_open, _ in _constraints(v):
        ok &= (value > low) if low_open else (value >= low)
        if high is not None:
            ok &= value <= high
    mass = {n: v[n] for n in ("l", "a", "b")}
    if all(x.size and x.min() == x.max() for x in mass.values()):  # one mass matrix for all: check it once
        mass = {n: x.reshape(-1)[:1] for n, x in mass.items()}
    with np.errstate(invalid="ignore"):
        smallest = np.linalg.eigvalsh(mass_matrix(mass))[..., 0]
    if smallest.shape != ok.shape:
        smallest = np.broadcast_to(smallest.reshape(-1)[0], ok.shape)
    return ok & (smallest > 0)


_SECTION5 = dict(l=1.0, a=0.25, b=0.25, gamma1=0.5, gamma2=0.5, xi=0.125, chi=1.0, c1=0.1, c2=0.1, d1=0.1, d2=0.1)

#: The paper's Section 5 parameter sets, keyed by the figure they produce.
PRESETS: Mapping[str, WingParams] = MappingProxyType(
    {
        "fig2": WingParams(**_SECTION5, k1=0.1, k2=0.05, g1=1.0, g2=0.5),
        "fig3": WingParams(**_SECTION5, k1=1.0, k2=0.5, g1=0.1, g2=0.05),
    }
)


def get_preset(name: str | WingParams, **overrides: float | str) -> WingParams:
    """Return a preset (``"fig2"`` or ``"fig3"``), optionally with fields changed.

    A :class:`WingParams` passes through (with ``overrides`` applied).
    """
    if isinstance(name, WingParams):
        base = name
    elif isinstance(name, str) and name in PRESETS:
        base = PRESETS[name]
    else:
        raise InvalidParameterError(f"params must be one of {sorted(PRESETS)} or a WingParams, got {name!r}")
    return base.replace(**overrides) if overrides else base


@dataclass(frozen=True)
class DimensionalScales:
    """The nondimensional parameters of a dimensional wing, with the scales of eq. (15).

    Attributes
    ----------
    params:
        The nondimensional parameter set.
    omega0:
        Reference frequency ``sqrt(k0 / (m l1^3 (a + b)))`` in rad/s.
    length_scale:
        ``l1`` in m.
    torque_scale:
        ``k0`` in N m (per rad); nondimensional torques are ``torque / k0``.
    """

    params: WingParams
    omega0: float
    length_scale: float
    torque_scale: float

    @property
    def time_scale(self) -> float:
        """Seconds per unit of nondimensional time ``tau``: ``1 / omega0``."""
        return 1.0 / self.omega0

    @property
    def speed_scale(self) -> float:
        """Metres per second per unit of nondimensional flow speed ``u``: ``l1 omega0``."""
        return self.length_scale * self.omega0

    def flow_speed(self, airspeed: float) -> float:
        """Nondimensional flow speed ``u = U / (l1 omega0)`` of an airspeed ``U`` in m/s."""
        return real("airspeed", airspeed) / self.speed_scale

    def airspeed(self, u: float) -> float:
        """Airspeed ``U`` in m/s of a nondimensional flow speed ``u``."""
        return real("u", u) * self.speed_scale

    def seconds(self, tau: float) -> float:
        """Time in seconds of a nondimensional time ``tau``."""
        return real("tau", tau) * self.time_scale


def from_dimensional(
    *,
    m: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
    k0: float,
    k1: float,
    k2: float,
    g1: float,
    g2: float,
    c1: float,
    c2: float,
    d1: float,
    d2: float,
    C: float,
    rho: float,
    xi: float,
    gamma1: float,
    gamma2: float,
    aero: str = "paper",
) -> DimensionalScales:
    """Apply eq. (15) to dimensional quantities (SI units).

    Parameters
    ----------
    m:
        The paper's plate mass parameter in kg/m^2. Eq. (4) writes the kinetic
        energy as ``m * integral(v^2)`` without the usual factor 1/2, and eqs.
        (5), (11)-(16) follow it; so ``m`` is *half* the areal mass density.
        Pass ``areal_density / 2`` for a physical plate.
    l1, l2:
        Spans of the inner and the outer plate, m.
    a, b:
        Torsion axis to leading and trailing edge, m.
    k0:
        Reference stiffness, N m/rad.
    k1, k2, g1, g2:
        Bending and torsion spring constants, N m/rad.
    c1, c2, d1, d2:
        Bending and torsion dashpot constants, N m s/rad.
    C:
        Lift proportionality constant of eqs. (2)-(3) (per rad).
    rho:
        Air density, kg/m^3.
    xi, gamma1, gamma2:
        Chordwise and spanwise positions of the lift forces, m.
    aero:
        The lift law, as :attr:`WingParams.aero`.

    Returns
    -------
    DimensionalScales
        The nondimensional :class:`WingParams` and the scales to convert back.
    """
    values = dict(
        m=m,
        l1=l1,
        l2=l2,
        a=a,
        b=b,
        k0=k0,
        k1=k1,
        k2=k2,
        g1=g1,
        g2=g2,
        c1=c1,
        c2=c2,
        d1=d1,
        d2=d2,
        C=C,
        rho=rho,
        xi=xi,
        gamma1=gamma1,
        gamma2=gamma2,
    )
    v = {name: real(name, value) for name, value in values.items()}
    for name in ("m", "l1", "l2", "k0", "rho"):
        _check_range(name, v[name], 0.0, low_open=True)
    _check_range("C", v["C"], 0.0)
    _check_range("a + b", v["a"] + v["b"], 0.0, low_open=True, what="chord, m")
    l1v = v["l1"]
    chord = v["a"] + v["b"]
    omega0 = math.sqrt(v["k0"] / (v["m"] * l1v**3 * chord))  # eq. (15)
    chi = 0.5 * v["C"] * v["rho"] * (l1v * omega0) ** 2 * l1v**3 / v["k0"]  # eq. (15)
    params = WingParams(
        l=v["l2"] / l1v,
        a=v["a"] / l1v,
        b=v["b"] / l1v,
        gamma1=v["gamma1"] / l1v,
        gamma2=v["gamma2"] / l1v,
        xi=v["xi"] / l1v,
        chi=chi,
        c1=v["c1"] * omega0 / v["k0"],
        c2=v["c2"] * omega0 / v["k0"],
        d1=v["d1"] * omega0 / v["k0"],
        d2=v["d2"] * omega0 / v["k0"],
        k1=v["k1"] / v["k0"],
        k2=v["k2"] / v["k0"],
        g1=v["g1"] / v["k0"],
        g2=v["g2"] / v["k0"],
        aero=aero,
    )
    return DimensionalScales(params, omega0, l1v, v["k0"])


def stacked_fields(wings: list[WingParams], table: NDArray[np.float64] | None = None) -> dict[str, Any]:
    """The fields of ``wings`` as arrays ``(k,)``, one entry per wing, the form
    :func:`flutter_env.model.first_order_columns` takes; ``table`` ``(k, len(WingParams.names()))`` their
    numeric fields if already at hand. ``aero`` and ``unsteady`` are the first wing's (the draws of
    :mod:`flutter_env.uncertainty` change numeric fields only)."""
    names = WingParams.names()
    if table is None:
        table = np.array([[getattr(p, n) for n in names] for p in wings], dtype=float).reshape(len(wings), len(names))
    out: dict[str, Any] = {n: table[:, j] for j, n in enumerate(names)}
    out["aero"] = wings[0].aero
    out["unsteady"] = wings[0].unsteady
    return out
