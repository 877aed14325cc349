"""Actuators between the action and the structure: delay, rate limit, first-order lag.

``actuator={"bandwidth": wa, "rate_limit": r, "delay": d}`` (each key optional; ``wa`` and
``r`` a number or one per actuator). The path of a command, every step ``k``::

    tau_cmd[k] = max_torque * clip(action[k], -1, 1)          commanded (the reward's torque)
    c[k]       = tau_cmd[k - d]                              delay of d steps (zero before)
    v[k]       = v[k-1] + clip(c[k] - v[k-1], -r dt, r dt)     rate limit (input of the actuator)
    tau'       = wa (v[k] - tau)                             first-order lag, within the step

``v`` is held over the step; the lag is integrated exactly, as part of the zero-order
hold of the structure (its state is the applied torque ``tau``). Without a lag the
applied torque is ``v`` itself, held over the step. The delay is a chain of ``d`` states
(the commands not yet applied); the rate limit is a nonlinearity like the torque limit
and is not part of the linear model (:meth:`~flutter_env.plant.kernel.Kernel.linear_model`),
which is exact when it does not bind.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.validate import integer, reals

__all__ = ["MAX_DELAY", "Actuator", "lagged_state_space", "parse_actuator"]

#: The longest delay (steps).
MAX_DELAY = 50


@dataclass(frozen=True)
class Actuator:
    """Validated actuator dynamics: ``bandwidth`` and ``rate_limit`` (n,) arrays or ``None``, ``delay`` steps."""

    bandwidth: FloatArray | None = None
    rate_limit: FloatArray | None = None
    delay: int = 0

    @property
    def lag(self) -> bool:
        return self.bandwidth is not None

    def to_config(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.bandwidth is not None:
            out["bandwidth"] = self.bandwidth.tolist()
        if self.rate_limit is not None:
            out["rate_limit"] = self.rate_limit.tolist()
        if self.delay:
            out["delay"] = self.delay
        return out


def parse_actuator(value: Any, n: int) -> Actuator | None:
    """``None`` or a mapping with ``bandwidth`` (> 0), ``rate_limit`` (> 0) and ``delay`` (0..50 steps)."""
    if value is None:
        return None
    if isinstance(value, Actuator):
        value = value.to_config()
    if not isinstance(value, Mapping):
        raise ParameterTypeError(f"actuator must be None or a mapping with bandwidth, rate_limit, delay, got {value!r}")
    unknown = sorted(set(value) - {"bandwidth", "rate_limit", "delay"})
    if unknown:
        raise InvalidParameterError(f"actuator: unknown key(s) {unknown}; allowed: bandwidth, rate_limit, delay")
    bw = value.get("bandwidth")
    rl = value.get("rate_limit")
    out = Actuator(
        bandwidth=None if bw is None else reals("actuator bandwidth", bw, n, low=0.0, low_open=True, what="actuator"),
        rate_limit=None if rl is None else reals("actuator rate_limit", rl, n, low=0.0, low_open=True, what="actuator"),
        delay=integer("actuator delay", value.get("delay", 0), low=0, high=MAX_DELAY, what="steps"),
    )
    if out.bandwidth is not None and np.any(out.bandwidth > 1e4):
        raise InvalidParameterError(f"actuator bandwidth must be <= 1e4 (nondimensional), got {bw!r}")
    if out.bandwidth is None and out.rate_limit is None and out.delay == 0:
        return None
    return out


def lagged_state_space(
    A: FloatArray, B: FloatArray, G: FloatArray, bandwidth: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The structure with first-order actuators, ``[x; tau]' = Al [x; tau] + Bl v + Gl w``.

    ``tau' = wa (v - tau)``: ``Al = [[A, B], [0, -diag(wa)]]``, ``Bl = [0; diag(wa)]``, ``Gl = [G; 0]``.
    Leading batch axes of ``A``, ``B``, ``G`` (one wing each) carry through.
    """
    *batch, nx, n = B.shape
    wa = np.diag(bandwidth)
    Al = np.zeros((*batch, nx + n, nx + n))
    Al[..., :nx, :nx] = A
    Al[..., :nx, nx:] = B
    Al[..., nx:, nx:] = -wa
    Bl = np.zeros((*batch, nx + n, n))
    Bl[..., nx:, :] = wa
    Gl = np.zeros((*batch, nx + n, G.shape[-1]))
    Gl[..., :nx, :] = G
    return Al, Bl, Gl
