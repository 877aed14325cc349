r"""The normals of measurement noise and turbulence: a function of (episode key, step, channel).

Every episode of a noisy configuration draws one 64-bit *noise key* with its random start
(:func:`~flutter_env.plant.starts.draw_block`); the normals of step ``k`` of that episode are a
pure function of ``(key, k)`` (:func:`noise_rows`; :func:`row_into` for the compiled step). So the
single and the vector env, which draw the same keys from the same seeds, see the same noise
whatever order their wings step in, without a generator call per wing.

The generator: a SplitMix64 stream per ``(key, k)`` (its state starts at ``mix(key + k G)``,
``G`` the golden-ratio increment; Steele, Lea and Flood 2014, the generator numpy uses to seed
its own), and Marsaglia and Tsang's ziggurat with 256 layers (2000) on its 64-bit outputs, in
the form of numpy's ``standard_normal`` (8 bits of layer, a sign bit, 52 bits of magnitude).
``tests/test_plant.py`` checks the normals' distribution (Kolmogorov-Smirnov, moments, the
tail beyond the base strip) and that rows of other keys and steps are uncorrelated.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from flutter_env.arrays import FloatArray

__all__ = ["KEY_DTYPE", "noise_rows", "row_into"]

#: The dtype of noise keys.
KEY_DTYPE = np.uint64

_LAYERS = 256
_R = 3.6541528853610088  # the base strip's right edge x_255 (numpy's ziggurat_nor_r)
_V = 0.00492867323399  # the area of each layer


def _tables() -> tuple[np.ndarray, FloatArray, FloatArray]:
    """``ki`` (acceptance bounds of the 52-bit magnitude), ``wi`` (widths per unit magnitude), ``fi``
    (the density at the layers' edges), Marsaglia and Tsang's construction for 256 layers."""
    m1 = 2.0**52
    ki, wi, fi = np.zeros(_LAYERS, dtype=np.uint64), np.zeros(_LAYERS), np.zeros(_LAYERS)
    dn = tn = _R
    q = _V / math.exp(-0.5 * dn * dn)
    ki[0] = np.uint64((dn / q) * m1)
    ki[1] = 0
    wi[0], wi[-1] = q / m1, dn / m1
    fi[0], fi[-1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(_LAYERS - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(_V / dn + math.exp(-0.5 * dn * dn)))
        ki[i + 1] = np.uint64((dn / tn) * m1)
        tn = dn
        fi[i] = math.exp(-0.5 * dn * dn)
        wi[i] = dn / m1
    return ki, wi, fi


_KI, _WI, _FI = _tables()


@numba.njit(cache=True, nogil=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:  # pragma: no cover (compiled)
    """SplitMix64's output function."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True, inline="always")
def _unit(s: np.uint64) -> float:  # pragma: no cover (compiled)
    """A uniform in [0, 1) from the 53 high bits of SplitMix64's output at state ``s``."""
    return np.float64(np.int64(_mix(s) >> np.uint64(11))) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, nogil=True, inline="always")
def _candidate(s: np.uint64, wi: FloatArray) -> tuple[np.int64, np.uint64, float]:  # pragma: no cover (compiled)
    """A ziggurat candidate from SplitMix64's output at state ``s``: its layer (8 bits), its 52-bit
    magnitude and the signed normal it stands for (the sign without a branch, which would be
    mispredicted half the time)."""
    r = _mix(s)
    idx = np.int64(r & np.uint64(0xFF))
    r = r >> np.uint64(8)
    rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
    return idx, rabs, np.float64(np.int64(rabs)) * wi[idx] * (1.0 - 2.0 * np.float64(np.int64(r & np.uint64(1))))


@numba.njit(cache=True, nogil=True)
def _slow(
    s: np.uint64, idx: np.int64, rabs: np.uint64, x: float, ki: np.ndarray, wi: FloatArray, fi: FloatArray
) -> tuple[float, np.uint64]:  # pragma: no cover (compiled)
    """The ziggurat's rare path (0.7 %): the tail or the wedge of layer ``idx``, drawing again until
    a normal is accepted; returns it and the stream's state."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    while True:
        if idx == 0:  # the tail beyond the base strip (Marsaglia 1964)
            while True:
                s += golden
                xx = -(1.0 / _R) * math.log1p(-_unit(s))
                s += golden
                yy = -math.log1p(-_unit(s))
                if yy + yy > xx * xx:
                    break
            x = _R + xx
            return (-x if (rabs >> np.uint64(8)) & np.uint64(1) else x), s
        s += golden
        if (fi[idx - 1] - fi[idx]) * _unit(s) + fi[idx] < math.exp(-0.5 * x * x):  # the wedge
            return x, s
        s += golden  # rejected: a new draw
        idx, rabs, x = _candidate(s, wi)
        if rabs < ki[idx]:
            return x, s


@numba.njit(cache=True, nogil=True)
def _row(
    key: np.uint64, step: np.int64, out: FloatArray, ki: np.ndarray, wi: FloatArray, fi: FloatArray
) -> None:  # pragma: no cover (compiled)
    """``out`` (n,) the normals of step ``step`` of the episode with ``key``."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    s = _mix(key + np.uint64(step) * golden)  # the row's own stream
    for c in range(out.shape[0]):
        s += golden
        idx, rabs, x = _candidate(s, wi)
        if rabs >= ki[idx]:  # (0.7 %)
            x, s = _slow(s, idx, rabs, x, ki, wi, fi)
        out[c] = x


@numba.njit(cache=True, nogil=True)
def _rows(
    key: np.uint64, first: np.int64, out: FloatArray, ki: np.ndarray, wi: FloatArray, fi: FloatArray
) -> None:  # pragma: no cover (compiled)
    """``out[r]`` the normals of step ``first + r`` of the episode with ``key``, for every row ``r``."""
    for r in range(out.shape[0]):
        _row(key, first + r, out[r], ki, wi, fi)


@numba.njit(cache=True, nogil=True)
def row_into(key: np.uint64, step: np.int64, out: FloatArray) -> None:  # pragma: no cover (compiled)
    """``out`` (n,) := the normals of step ``step`` of the episode with ``key`` (for compiled callers)."""
    _row(key, step, out, _KI, _WI, _FI)


def noise_rows(key: int | np.uint64, first: int, out: FloatArray) -> FloatArray:
    """Fill ``out`` (rows, n) with the normals of steps ``first, first + 1, ...`` (a row each) of the
    episode with ``key``; returns ``out``."""
    _rows(np.uint64(key), np.int64(first), out, _KI, _WI, _FI)
    return out
