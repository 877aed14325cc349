"""A gain scheduled on the observed flow speed (and the step in the episode): features ``kron(x, b(u))``.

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
``none``    ``1`` (``size`` 1): the gain does not depend on the speed (an env of one flow speed)
=========== =========================================================================================

The speed is clamped to ``[low, high]`` first (outside the range the nearest end's gain). At a node
of ``hat`` and ``nearest`` the gain is that node's ``W_j`` alone, so a policy fitted to an expert designed at the
nodes is that expert there.

``time: {knots: [t_0, ..., t_{m-1}]}`` (increasing step indices, ``t_0 >= 0``) schedules the gain on the
step ``t`` within the episode as well: the features are ``kron(x, b(u), c(t))`` with ``c`` the hat
functions over the knots (``c(t_i) = e_i``, linear in between, the last knot's gain from ``t_{m-1}``
on), so the gain ``G(u, t) = sum_{j,i} b_j(u) c_i(t) W_{ji}`` can follow a transient Kalman filter's
time-varying gain early in the episode and its steady gain later. Knots ``0, 1, ..., K`` are a gain
of its own for each of the first ``K`` steps, log-spaced knots a gain per octave. The step is the
history's clock (``history: {..., clock: true}``, :mod:`agents.learning.memory`), which the policy's
memory counts from its episode's first reading. The deployed policy computes the features from its
own observation (the history of the env's readings, its own actions and its step count): nothing
privileged enters.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flutter_env.errors import InvalidParameterError

__all__ = ["BASES", "MAX_SIZE", "Schedule", "blend_rows"]

#: The basis names.
BASES = ("hat", "nearest", "poly", "none")
#: The most basis functions accepted.
MAX_SIZE = 64


@dataclass(frozen=True)
class Schedule:
    """The basis ``b(u)`` of the scheduled features (module docstring): ``basis``, ``size`` and the speed range;
    ``time``: the knots of the basis ``c(t)`` over the step in the episode (``None``: no time schedule)."""

    basis: str = "hat"
    size: int = 3
    low: float | None = None
    high: float | None = None
    time: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise InvalidParameterError(f"schedule basis must be one of {list(BASES)}, got {self.basis!r}")
        low_size = 1 if self.basis == "poly" else 2
        high_size = 1 if self.basis == "none" else MAX_SIZE
        low_size = min(low_size, high_size)
        size = self.size
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not low_size <= int(size) <= high_size:
            raise InvalidParameterError(f"schedule size must be an integer in {low_size}..{high_size}, got {size!r}")
        if self.time is not None:
            knots = np.asarray(self.time, dtype=np.float64).reshape(-1)
            if (
                not 2 <= knots.size <= MAX_SIZE
                or not np.all(np.isfinite(knots))
                or knots[0] < 0
                or np.any(np.diff(knots) <= 0)
            ):
                raise InvalidParameterError(
                    f"schedule time knots must be 2..{MAX_SIZE} increasing step indices >= 0, got {self.time!r}"
                )
            object.__setattr__(self, "time", tuple(float(k) for k in knots))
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
        allowed = ("basis", "size", "low", "high", "time")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise InvalidParameterError(f"schedule: unknown key(s) {unknown}; allowed are {list(allowed)}")
        kwargs = dict(value)
        if kwargs.get("basis") == "none":
            kwargs.setdefault("size", 1)
        time = kwargs.pop("time", None)
        if time is not None:
            if not isinstance(time, Mapping) or set(time) != {"knots"} or isinstance(time["knots"], (str, bytes)):
                raise InvalidParameterError(
                    f"schedule time must be a mapping {{knots: [0, 1, 2, 4, ...]}}, got {time!r}"
                )
            try:
                kwargs["time"] = tuple(time["knots"])
            except TypeError:
                raise InvalidParameterError(
                    f"schedule time knots must be a list of step indices, got {time!r}"
                ) from None
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"basis": self.basis, "size": int(self.size)}
        if self.low is not None:
            out.update(low=float(self.low), high=float(self.high))  # type: ignore[arg-type]
        if self.time is not None:
            out["time"] = {"knots": list(self.time)}
        return out

    @property
    def scheduled_on_speed(self) -> bool:
        """Whether the gain depends on the observed flow speed (every basis but ``none``)."""
        return self.basis != "none"

    @property
    def width(self) -> int:
        """Basis functions per input entry: ``size`` times the number of time knots (1 without ``time``)."""
        return int(self.size) * (1 if self.time is None else len(self.time))

    def with_range(self, low: float, high: float) -> Schedule:
        """This schedule over ``[low, high]`` (kept if it has its own range or does not depend on the speed)."""
        if self.low is not None or not self.scheduled_on_speed:
            return self
        if not float(low) < float(high):
            raise InvalidParameterError(
                f"schedule needs a range of flow speeds (the training env draws none: {low} .. {high}); "
                "set flow_speed to [low, high] or give schedule low and high"
            )
        return Schedule(self.basis, int(self.size), float(low), float(high), self.time)

    @property
    def nodes(self) -> np.ndarray:
        """The ``size`` nodes on ``[low, high]``."""
        if self.low is None:
            raise InvalidParameterError("the schedule has no speed range yet (low, high)")
        return np.linspace(float(self.low), float(self.high), int(self.size))  # type: ignore[arg-type]

    def time_values(self, t: Any) -> np.ndarray:
        """``c(t)`` for steps ``t`` (n,): (n, knots), float64 (the hat functions over the knots, clamped)."""
        if self.time is None:
            raise InvalidParameterError("the schedule has no time knots (time: {knots: [...]})")
        knots = np.asarray(self.time)
        t = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), knots[0], knots[-1])
        i = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
        w = (t - knots[i]) / (knots[i + 1] - knots[i])
        out = np.zeros((t.size, knots.size))
        rows = np.arange(t.size)
        out[rows, i] = 1.0 - w
        out[rows, i + 1] += w
        return out

    def values(self, u: Any, t: Any = None) -> np.ndarray:
        """``b(u)`` for speeds ``u`` (n,): (n, size), float64; with ``time``, ``kron(b(u), c(t))`` for the steps
        ``t`` (n,) as well: (n, width), entry ``j * knots + i`` is ``b_j(u) c_i(t)``."""
        b = self._speed_values(u)
        if self.time is None:
            return b
        if t is None:
            raise InvalidParameterError("a schedule with time knots needs the steps t")
        c = self.time_values(t)
        if c.shape[0] != b.shape[0]:
            raise InvalidParameterError(f"values need as many steps as speeds, got {c.shape[0]} and {b.shape[0]}")
        return (b[:, :, None] * c[:, None, :]).reshape(b.shape[0], -1)

    def _speed_values(self, u: Any) -> np.ndarray:
        if not self.scheduled_on_speed:
            return np.ones((np.asarray(u).reshape(-1).size, 1))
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

    def features(self, x: Any, u: Any, t: Any = None) -> np.ndarray:
        """``kron(x_i, b(u_i))`` (with ``time``: ``kron(x_i, b(u_i), c(t_i))``) row by row: (n, d * width), entry
        ``k * width + j`` is ``x_k`` times basis function ``j`` of :meth:`values`."""
        x = np.asarray(x, dtype=np.float64)
        b = self.values(u, t)
        if x.ndim != 2 or b.shape[0] != x.shape[0]:
            raise InvalidParameterError(f"features need x (n, d) and n speeds, got {x.shape} and {b.shape[0]}")
        return (x[:, :, None] * b[:, None, :]).reshape(x.shape[0], -1)

    def gains(self, W: Any, u: Any, t: Any = None) -> np.ndarray:
        """The gain ``G(u) = sum_j b_j(u) W_j`` (with ``time``: ``G(u, t)``) of a weight matrix ``W``
        (n_act, d * width) or a stack of them (N, n_act, d * width) with one speed (and step) per matrix:
        (n, n_act, d)."""
        return self.blend(W, self.values(u, t))

    def blend(self, W: Any, b: Any) -> np.ndarray:
        """:meth:`gains` for basis values ``b`` (n, width) (rows of :meth:`values`)."""
        W = np.asarray(W, dtype=np.float64)
        W = W[None] if W.ndim == 2 else W
        b = np.asarray(b, dtype=np.float64)
        n_act, k = W.shape[1], W.shape[2] // self.width
        if W.shape[0] not in (1, b.shape[0]):
            raise InvalidParameterError(f"gains need one weight matrix or one per speed, got {W.shape[0]}")
        return np.einsum("naij,nj->nai", W.reshape(W.shape[0], n_act, k, self.width), b)


def blend_rows(W: np.ndarray, candidate: np.ndarray, b: np.ndarray, width: int) -> np.ndarray:
    """:meth:`Schedule.blend` of ``W[candidate]`` and ``b`` from the nonzero basis values of each row only:
    (rows, n_act, n_obs).

    A row's basis values are mostly zero (the nearest node's speed function, two hat functions of the clock), so
    the gain is gathered from those few weight columns instead of copying and contracting all ``width`` of them
    for every row at every step (with 11 speed nodes and 21 time knots, 231 columns where 2 are nonzero).

    ``W`` (n_cand, n_act, k * width) the candidates' weights, ``candidate`` (rows,) each row's index into
    them, ``b`` (rows, width) each row's basis values (:meth:`Schedule.values`)."""
    W, b = np.asarray(W), np.asarray(b)
    candidate = np.asarray(candidate)
    if W.ndim != 3 or W.shape[2] % int(width) or b.ndim != 2 or b.shape[1] != int(width):
        raise InvalidParameterError(
            f"blend_rows needs W (n_cand, n_act, k * width) and b (rows, width) with width {width}, "
            f"got W {W.shape} and b {b.shape}"
        )
    if candidate.shape != (b.shape[0],):
        raise InvalidParameterError(f"blend_rows needs a candidate per row of b ({b.shape[0]}), got {candidate.shape}")
    n_act, k = W.shape[1], W.shape[2] // width
    W4 = W.reshape(W.shape[0], n_act, k, width)
    nonzero = b != 0.0
    q = max(int(nonzero.sum(axis=1).max(initial=0)), 1)
    J = np.argsort(~nonzero, axis=1, kind="stable")[:, :q]  # each row's nonzero columns first
    values = np.take_along_axis(b, J, axis=1)  # (rows, q), zero where a row has fewer than q
    return np.einsum("rqaj,rq->raj", W4[candidate[:, None], :, :, J], values)
