"""Vertical gusts for the environment: a discrete 1-cosine gust and Dryden-type turbulence.

Gust velocities ``w`` are nondimensional like the flow speed (``W / (l1 omega0)``),
positive upwards, and enter the lift law (2)-(3) as a change of the plates'
vertical velocity (see :func:`flutter_env.model.gust_vector`). Over one
environment step the gust is held constant at its value at the start of the
step, so the zero-order-hold discretization stays exact.

Every random draw comes from the generator handed in (the environment's
``np_random``); the draws of one episode are made in a fixed order so that the
single and the vectorized environment produce identical episodes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from flutter_env.errors import InvalidParameterError, ParameterTypeError
from flutter_env.validate import real, real_or_range

__all__ = ["DRYDEN_SCALE_RANGE", "DrydenGust", "DrydenMatrices", "OneMinusCosineGust", "dryden_matrices", "parse_gust"]

Range = float | tuple[float, float]

#: Allowed range of the Dryden scale length (nondimensional by l1): below it the filter's
#: time constant scale/u is so short that its gain sigma (u/scale)^1.5 overflows the step.
DRYDEN_SCALE_RANGE = (1e-2, 1e4)


@dataclass(frozen=True)
class OneMinusCosineGust:
    """A discrete gust ``w(t) = A/2 (1 - cos(2 pi (t - t0) / L))`` for ``t0 <= t <= t0 + L``.

    Each argument is a number or a ``(low, high)`` pair drawn uniformly once per
    episode (in the order amplitude, start, length; fixed ones draw nothing).

    Attributes
    ----------
    amplitude:
        Peak gust velocity ``A`` (nondimensional like ``u``; negative is downwards).
    start:
        Onset time ``t0`` (nondimensional time), >= 0.
    length:
        Duration ``L``, > 0.
    """

    amplitude: Range = 0.02
    start: Range = 10.0
    length: Range = 5.0

    def __post_init__(self) -> None:
        self._bounds()  # validates

    def _bounds(self) -> list[tuple[float, float]]:
        return [
            real_or_range("gust amplitude", self.amplitude, low=-1.0, high=1.0),
            real_or_range("gust start", self.start, low=0.0),
            real_or_range("gust length", self.length, low=0.0, low_open=True),
        ]

    def draw(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """This episode's ``(amplitude, start, length)``."""
        out = []
        for lo, hi in self._bounds():
            out.append(lo if lo == hi else float(rng.uniform(lo, hi)))
        return out[0], out[1], out[2]

    @staticmethod
    def value(params: np.ndarray, t: np.ndarray | float) -> np.ndarray:
        """``w`` at times ``t`` for drawn parameters ``params[..., (A, t0, L)]``."""
        A, t0, L = params[..., 0], params[..., 1], params[..., 2]
        phase = (np.asarray(t) - t0) / L
        inside = (phase >= 0.0) & (phase <= 1.0)
        return np.where(inside, 0.5 * A * (1.0 - np.cos(2.0 * np.pi * phase)), 0.0)


@dataclass(frozen=True)
class DrydenGust:
    """Dryden-type vertical turbulence, unit white noise through the Dryden filter.

    ``H(s) = sigma sqrt(T) (1 + sqrt(3) T s) / (1 + T s)^2``.

    ``T = scale / u`` is the time the flow takes to travel one turbulence scale
    length (frozen turbulence convected at the flow speed), so that ``w`` is a
    stationary process with standard deviation ``intensity`` and the Dryden
    vertical spectrum. The filter is discretized exactly (state transition and
    noise covariance by Van Loan's method); the episode starts from a draw of
    its stationary distribution. At ``u = 0`` there is no gust.

    Attributes
    ----------
    intensity:
        Standard deviation ``sigma`` of ``w`` (nondimensional like ``u``), 0 to 1.
    scale:
        Turbulence scale length ``L_w`` (nondimensional by ``l1``), within
        :data:`DRYDEN_SCALE_RANGE` (1e-2 to 1e4).
    """

    intensity: float = 0.01
    scale: float = 5.0

    def __post_init__(self) -> None:
        real("gust intensity", self.intensity, low=0.0, high=1.0)
        real(
            "gust scale",
            self.scale,
            low=DRYDEN_SCALE_RANGE[0],
            high=DRYDEN_SCALE_RANGE[1],
            what="turbulence scale length",
        )


@dataclass(frozen=True)
class DrydenMatrices:
    """Exact discretization of the Dryden filter at one flow speed and step.

    ``g[k+1] = Phi g[k] + L eta[k]``, ``eta ~ N(0, I)``; ``w[k] = c . g[k]``;
    ``g[0] = L0 z``, ``z ~ N(0, I)``.
    """

    Phi: np.ndarray
    L: np.ndarray
    c: np.ndarray
    L0: np.ndarray


def dryden_matrices(gust: DrydenGust, u: float, dt: float) -> DrydenMatrices:
    """The discretized Dryden filter of ``gust`` at flow speed ``u`` and step ``dt``."""
    sigma, scale = float(gust.intensity), float(gust.scale)
    if u <= 0.0 or sigma == 0.0:
        zero = np.zeros((2, 2))
        return DrydenMatrices(np.eye(2), zero, np.zeros(2), zero)
    T = scale / u
    p = 1.0 / T
    # controllable canonical form of sigma T^-3/2 (sqrt(3) T s + 1) / (s + p)^2
    A = np.array([[0.0, 1.0], [-p * p, -2.0 * p]])
    B = np.array([[0.0], [1.0]])
    c = sigma * T**-1.5 * np.array([1.0, math.sqrt(3.0) * T])
    Phi = scipy.linalg.expm(A * dt)
    # Van Loan: expm([[-A, B B'], [0, A']] dt) = [[., F12], [0, F22]], Qd = F22' F12
    vl = np.zeros((4, 4))
    vl[:2, :2], vl[:2, 2:], vl[2:, 2:] = -A, B @ B.T, A.T
    E = scipy.linalg.expm(vl * dt)
    Qd = E[2:, 2:].T @ E[:2, 2:]
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)  # stationary covariance
    return DrydenMatrices(Phi, _psd_factor(Qd), c, _psd_factor(P))


def _psd_factor(S: np.ndarray) -> np.ndarray:
    """``L`` with ``L L' = S`` for a symmetric positive semidefinite ``S``."""
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    return V * np.sqrt(np.clip(w, 0.0, None))


def parse_gust(gust: Any) -> OneMinusCosineGust | DrydenGust | None:
    """``None``, a gust object, or a mapping ``{"type": "1-cosine" | "dryden", ...}`` (for configs)."""
    if gust is None or isinstance(gust, (OneMinusCosineGust, DrydenGust)):
        return gust
    if isinstance(gust, Mapping):
        spec = dict(gust)
        kind = spec.pop("type", None)
        classes = {"1-cosine": OneMinusCosineGust, "one_minus_cosine": OneMinusCosineGust, "dryden": DrydenGust}
        if kind not in classes:
            raise InvalidParameterError(f"gust type must be one of {sorted(classes)}, got {kind!r}")
        spec = {k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}
        try:
            return classes[kind](**spec)
        except TypeError as exc:
            raise ParameterTypeError(f"gust of type {kind!r}: {exc}") from None
    raise InvalidParameterError(
        f"gust must be None, OneMinusCosineGust, DrydenGust or a mapping with 'type', got {gust!r}"
    )
