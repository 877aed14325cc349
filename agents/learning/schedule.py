"""A gain scheduled on the observed flow speed: features ``kron(x, basis(u))`` for one linear policy.

One linear function of the history input (:mod:`agents.learning.memory`) reproduces a linear
controller designed at one flow speed exactly (its ARX form), but not the LQG of several speeds.
A linear policy of the scheduled features

.. math::

    f(x, u) = x \\otimes b(u), \\qquad a = W f(x, u) = \\sum_j b_j(u)\\, W_j x

has the gain ``G(u) = sum_j b_j(u) W_j``: a gain per basis function, blended by the observed speed
``u`` (the flow-speed entry of the newest reading). The config key
``schedule: {basis, size}`` gives ARS's :class:`~agents.learning.ars.ScaledLinearPolicy` this input;
training fills in the speed range (the training env's drawn flow speeds) and where the speed is:

=========== =========================================================================================
``basis``   ``b(u)`` over ``size`` nodes ``u_0 < ... < u_{size-1}`` evenly spaced on ``[low, high]``
=========== =========================================================================================
``hat``     piecewise-linear interpolation between the nodes (hat functions; ``b(u_j) = e_j``)
``nearest`` the node nearest ``u`` (one-hot), the rule of
            :class:`~agents.controllers.lqg.ScheduledLQGController` on the same grid
``poly``    ``1, s, s^2, ..., s^{size-1}`` of ``s = (2 u - low - high) / (high - low)`` in ``[-1, 1]``
=========== =========================================================================================

The speed is clamped to ``[low, high]`` first (outside the range the nearest end's gain). At a node
of ``hat`` and ``nearest`` the gain is that node's ``W_j`` alone, so a policy fitted to an expert
designed at the nodes is that expert there. The deployed policy computes the features from its own
observation (the history of the env's readings and its own actions): nothing privileged enters.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flutter_env.errors import InvalidParameterError

__all__ = ["BASES", "MAX_SIZE", "Schedule"]

#: The basis names.
BASES = ("hat", "nearest", "poly")
#: The most basis functions accepted.
MAX_SIZE = 64


@dataclass(frozen=True)
class Schedule:
    """The basis ``b(u)`` of the scheduled features (module docstring): ``basis``, ``size`` and the speed range."""

    basis: str = "hat"
    size: int = 3
    low: float | None = None
    high: float | None = None

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise InvalidParameterError(f"schedule basis must be one of {list(BASES)}, got {self.basis!r}")
        low_size = 1 if self.basis == "poly" else 2
        size = self.size
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not low_size <= int(size) <= MAX_SIZE:
            raise InvalidParameterError(f"schedule size must be an integer in {low_size}..{MAX_SIZE}, got {size!r}")
        for name in ("low", "high"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
                raise InvalidParameterError(f"schedule {name} must be a finite number, got {v!r}")
        if (self.low is None) != (self.high is None):
            raise InvalidParameterError("schedule needs both low and high (the speed range) or neither")
        if self.low is not None and not float(self.low) < float(self.high):  # type: ignore[arg-type]
            raise InvalidParameterError(f"schedule low must be < high, got low={self.low!r}, high={self.high!r}")

    @classmethod
    def parse(cls, value: Any) -> Schedule | None:
        """The config's ``schedule`` (``None``, a mapping ``{basis, size[, low, high]}`` or a schedule)."""
        if value is None or isinstance(value, Schedule):
            return value
        if not isinstance(value, Mapping):
            raise InvalidParameterError(f"schedule must be a mapping {{basis: hat, size: 3}}, got {value!r}")
        allowed = ("basis", "size", "low", "high")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise InvalidParameterError(f"schedule: unknown key(s) {unknown}; allowed are {list(allowed)}")
        return cls(**dict(value))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"basis": self.basis, "size": int(self.size)}
        if self.low is not None:
            out.update(low=float(self.low), high=float(self.high))  # type: ignore[arg-type]
        return out

    def with_range(self, low: float, high: float) -> Schedule:
        """This schedule over ``[low, high]`` (kept if it has its own range)."""
        if self.low is not None:
            return self
        if not float(low) < float(high):
            raise InvalidParameterError(
                f"schedule needs a range of flow speeds (the training env draws none: {low} .. {high}); "
                "set flow_speed to [low, high] or give schedule low and high"
            )
        return Schedule(self.basis, int(self.size), float(low), float(high))

    @property
    def nodes(self) -> np.ndarray:
        """The ``size`` nodes on ``[low, high]``."""
        if self.low is None:
            raise InvalidParameterError("the schedule has no speed range yet (low, high)")
        return np.linspace(float(self.low), float(self.high), int(self.size))  # type: ignore[arg-type]

    def values(self, u: Any) -> np.ndarray:
        """``b(u)`` for speeds ``u`` (n,): (n, size), float64."""
        nodes = self.nodes
        u = np.clip(np.asarray(u, dtype=np.float64).reshape(-1), nodes[0], nodes[-1])
        if self.basis == "poly":
            s = (2.0 * u - nodes[0] - nodes[-1]) / (nodes[-1] - nodes[0])
            return s[:, None] ** np.arange(int(self.size))[None, :]
        if self.basis == "nearest":
            out = np.zeros((u.size, nodes.size))
            out[np.arange(u.size), np.abs(u[:, None] - nodes[None, :]).argmin(axis=1)] = 1.0
            return out
        h = nodes[1] - nodes[0]
        return np.maximum(0.0, 1.0 - np.abs(u[:, None] - nodes[None, :]) / h)

    def features(self, x: Any, u: Any) -> np.ndarray:
        """``kron(x_i, b(u_i))`` row by row: (n, d * size), entry ``k * size + j`` is ``x_k b_j(u)``."""
        x = np.asarray(x, dtype=np.float64)
        b = self.values(u)
        if x.ndim != 2 or b.shape[0] != x.shape[0]:
            raise InvalidParameterError(f"features need x (n, d) and n speeds, got {x.shape} and {b.shape[0]}")
        return (x[:, :, None] * b[:, None, :]).reshape(x.shape[0], -1)

    def gains(self, W: Any, u: Any) -> np.ndarray:
        """The gain ``G(u) = sum_j b_j(u) W_j`` of a weight matrix ``W`` (n_act, d * size) or a stack of them
        (N, n_act, d * size) with one speed per matrix: (n, n_act, d)."""
        W = np.asarray(W, dtype=np.float64)
        W = W[None] if W.ndim == 2 else W
        b = self.values(u)
        n_act, k = W.shape[1], W.shape[2] // int(self.size)
        if W.shape[0] not in (1, b.shape[0]):
            raise InvalidParameterError(f"gains need one weight matrix or one per speed, got {W.shape[0]}")
        return np.einsum("naij,nj->nai", W.reshape(W.shape[0], n_act, k, int(self.size)), b)
