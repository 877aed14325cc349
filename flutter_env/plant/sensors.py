"""What the controller can measure: accelerometers on the plates, strain gauges at the springs, rate gyros.

A sensor is a mapping (as in a config file):

- ``{"type": "accel", "plate": 1 | 2, "x": x, "y": y}``: vertical acceleration (positive
  upwards, nondimensional: ``l1 omega0^2``) of the point ``(x, y)`` of a plate, ``x`` on the
  chord ``-a..b`` (leading edge at ``-a``), ``y`` along the plate's own span, ``0..1`` on the
  inner plate and ``0..l`` on the outer one (lengths by ``l1``). The vertical displacement
  of that point is ``x theta1 + y phi1`` (inner plate) and ``x theta2 + phi1 + y phi2``
  (outer plate; eq. 4 and the positions behind eq. 10), so its acceleration is a row
  ``c`` applied to ``q''``, which the equations of motion give exactly::

      q'' = -M^-1 K(u) q - M^-1 C(u) q' + M^-1 B_tau tau + M^-1 b_w(u) w

  An accelerometer therefore feeds the torque ``tau`` and the gust ``w`` held over the
  step through.
- ``{"type": "angle", "dof": "phi1"}``: a strain gauge, the spring's angle (rad).
- ``{"type": "rate", "dof": "theta2"}``: a rate gyro, the angle's rate (rad per unit time).

:func:`output_matrices` turns a list of sensors into ``y = Cx x + Dtau tau + Dw w``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.model import DOF_NAMES, N_DOF, N_STATE
from flutter_env.params import WingParams
from flutter_env.validate import choice, real

__all__ = ["SENSOR_TYPES", "Sensor", "default_sensors", "output_matrices", "parse_sensors"]

SENSOR_TYPES = ("accel", "angle", "rate")


@dataclass(frozen=True)
class Sensor:
    """One measured channel (see the module docstring)."""

    type: str
    dof: str | None = None
    plate: int | None = None
    x: float | None = None
    y: float | None = None

    @property
    def name(self) -> str:
        if self.type == "accel":
            return f"accel{self.plate}({self.x:g},{self.y:g})"
        return f"{self.type}_{self.dof}"

    def to_dict(self) -> dict[str, Any]:
        if self.type == "accel":
            return {"type": "accel", "plate": self.plate, "x": self.x, "y": self.y}
        return {"type": self.type, "dof": self.dof}


def default_sensors(params: WingParams) -> tuple[Sensor, ...]:
    """Four accelerometers: leading and trailing edge of each plate's outer end."""
    return (
        Sensor("accel", plate=1, x=-params.a, y=1.0),
        Sensor("accel", plate=1, x=params.b, y=1.0),
        Sensor("accel", plate=2, x=-params.a, y=params.l),
        Sensor("accel", plate=2, x=params.b, y=params.l),
    )


def _sensor(spec: Any, params: WingParams, i: int) -> Sensor:
    where = f"sensors[{i}]"
    if isinstance(spec, Sensor):
        spec = spec.to_dict()
    if not isinstance(spec, Mapping):
        raise ParameterTypeError(f"{where} must be a mapping with 'type', got {spec!r}")
    spec = dict(spec)
    kind = choice(f"{where} type", spec.pop("type", None), SENSOR_TYPES)
    if kind == "accel":
        unknown = sorted(set(spec) - {"plate", "x", "y"})
        if unknown or not {"plate", "x", "y"} <= set(spec):
            raise InvalidParameterError(
                f"{where}: an accelerometer takes exactly 'plate', 'x' and 'y', got {sorted(spec)}"
            )
        plate = choice(f"{where} plate", spec["plate"], (1, 2))
        x = real(f"{where} x", spec["x"], low=-params.a, high=params.b, what="on the chord, -a..b")
        span = 1.0 if plate == 1 else params.l
        y = real(f"{where} y", spec["y"], low=0.0, high=span, what=f"along plate {plate}, 0..{span:g}")
        return Sensor("accel", plate=int(plate), x=x, y=y)
    unknown = sorted(set(spec) - {"dof"})
    if unknown or "dof" not in spec:
        raise InvalidParameterError(
            f"{where}: a{'n' if kind == 'angle' else ''} {kind} sensor takes exactly 'dof', got {sorted(spec)}"
        )
    return Sensor(kind, dof=choice(f"{where} dof", spec["dof"], DOF_NAMES))


def parse_sensors(value: Any, params: WingParams) -> tuple[Sensor, ...]:
    """``None`` (the default four accelerometers) or a non-empty list of sensor mappings."""
    if value is None:
        return default_sensors(params)
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
        raise ParameterTypeError(f"sensors must be a list of sensor mappings, got {value!r}")
    if len(value) == 0:
        raise InvalidParameterError("sensors must name at least one sensor")
    return tuple(_sensor(v, params, i) for i, v in enumerate(value))


def _accel_row(sensor: Sensor) -> FloatArray:
    """``c`` with the point's vertical acceleration ``= c . q''``."""
    c = np.zeros(N_DOF)
    x, y = float(sensor.x), float(sensor.y)  # type: ignore[arg-type]
    if sensor.plate == 1:
        c[DOF_NAMES.index("phi1")], c[DOF_NAMES.index("theta1")] = y, x
    else:
        c[DOF_NAMES.index("phi1")], c[DOF_NAMES.index("phi2")], c[DOF_NAMES.index("theta2")] = 1.0, y, x
    return c


def output_matrices(
    sensors: Sequence[Sensor], A: FloatArray, B: FloatArray, G: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(Cx, Dtau, Dw)`` of ``y = Cx x + Dtau tau + Dw w`` for the continuous model ``x' = A x + B tau + G w``.

    ``A`` (..., nx, nx), ``B`` (..., nx, n), ``G`` (..., nx, 1) with common leading batch axes (``nx`` 8, or 12
    with the lag states of ``aero="unsteady"``: the lift's effect reaches an accelerometer through ``q''``, the lag
    states themselves are not measured); returns ``Cx`` (..., p, nx), ``Dtau`` (..., p, n), ``Dw`` (..., p, 1).
    Accelerometer rows are ``c`` applied to the ``q''`` rows of the model.
    """
    batch = A.shape[:-2]
    p, n = len(sensors), B.shape[-1]
    nx = A.shape[-1]
    Cx, Dt, Dw = np.zeros((*batch, p, nx)), np.zeros((*batch, p, n)), np.zeros((*batch, p, 1))
    qdd = slice(N_DOF, N_STATE)  # (the rows of q'' = d/dtau q')
    for i, s in enumerate(sensors):
        if s.type == "accel":
            c = _accel_row(s)
            Cx[..., i, :] = c @ A[..., qdd, :]
            Dt[..., i, :] = c @ B[..., qdd, :]
            Dw[..., i, :] = c @ G[..., qdd, :]
        elif s.type == "angle":
            Cx[..., i, DOF_NAMES.index(s.dof)] = 1.0  # type: ignore[arg-type]
        else:
            Cx[..., i, N_DOF + DOF_NAMES.index(s.dof)] = 1.0  # type: ignore[arg-type]
    return Cx, Dt, Dw
