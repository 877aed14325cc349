"""Episode starts: the random numbers of an episode and what they become (one function for both envs).

Each environment (each sub-environment of the vector env) draws the random numbers of
:data:`EPISODE_CHUNK` episode starts at once from its own generator (:func:`draw_block`): a row
of uniforms, a row of standard normals and a 64-bit noise key per episode.
:func:`episode_starts` maps rows of them to :class:`EpisodeStarts`, so equal random numbers give
equal episodes in the single and in the vector environment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF
from flutter_env.params import WingParams
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.plant.noise import KEY_DTYPE
from flutter_env.uncertainty import CANDIDATES, draw_param_table, wings_of

__all__ = [
    "EPISODE_CHUNK",
    "EpisodeStarts",
    "draw_block",
    "draw_counts",
    "episode_starts",
    "fault_step",
    "noisy",
    "observed_speeds",
]

#: Episodes whose random start is drawn at once (per environment; the same in the vector env).
EPISODE_CHUNK = 64


def _gust_ranges(cfg: EnvConfig) -> list[tuple[float, float]]:
    return cfg.gust._bounds() if isinstance(cfg.gust, OneMinusCosineGust) else []


def draw_counts(cfg: EnvConfig) -> tuple[int, int]:
    """Uniforms and standard normals one episode start takes, in this order.

    Uniforms: the flow speed (if drawn), the initial-state scale (if a range), each ranged
    1-cosine gust parameter, the parameter candidates (uncertainty), the air-data error,
    each fault's time. Normals: the four initial angles, the Dryden filter's initial state.
    """
    lo, hi = cfg.init_scale
    n_unif = (
        int(cfg.sampled)
        + int(hi > lo)
        + sum(glo != ghi for glo, ghi in _gust_ranges(cfg))
        + CANDIDATES * len(cfg.uncertainty)
        + int(cfg.flow_speed_bias is not None)
        + len(cfg.faults)
    )
    n_norm = N_DOF + 2 * int(isinstance(cfg.gust, DrydenGust))
    return n_unif, n_norm


def noisy(cfg: EnvConfig) -> bool:
    """Does an episode of ``cfg`` use noise normals (measurement noise or Dryden turbulence)?"""
    return cfg.noisy or isinstance(cfg.gust, DrydenGust)


def draw_block(cfg: EnvConfig, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """Random numbers for the next :data:`EPISODE_CHUNK` episode starts: uniforms, normals, then (with
    noise) each episode's 64-bit noise key (:mod:`flutter_env.plant.noise`; zeros without noise)."""
    n_unif, n_norm = draw_counts(cfg)
    U, Zn = rng.random((EPISODE_CHUNK, n_unif)), rng.standard_normal((EPISODE_CHUNK, n_norm))
    if noisy(cfg):
        keys = rng.integers(0, 2**64, size=EPISODE_CHUNK, dtype=KEY_DTYPE, endpoint=False)
    else:
        keys = np.zeros(EPISODE_CHUNK, dtype=KEY_DTYPE)
    return U, Zn, keys


@dataclass
class EpisodeStarts:
    """Episode starts of ``k`` environments (arrays with a leading axis ``k``).

    ``u`` true flow speeds, ``bias`` relative air-data errors (observed speed ``u (1 + bias)``;
    ``None`` without), ``x0`` initial states (k, nx) (the lag states of ``aero="unsteady"`` zero),
    ``gust_params`` 1-cosine ``(A, t0, L)`` (k, 3), ``gust_normals`` unit normals of the
    Dryden initial state (k, 2), ``params`` drawn wings (a list, ``None`` without
    uncertainty), ``fault_steps`` (k, n_faults) first faulted step of each fault,
    ``param_table`` the drawn wings' numeric fields (k, 15) (what their matrices are built from),
    ``noise_key`` (k,) the episodes' noise keys (:mod:`flutter_env.plant.noise`).
    """

    u: FloatArray
    bias: FloatArray | None
    x0: FloatArray
    gust_params: FloatArray | None
    gust_normals: FloatArray | None
    params: list[WingParams] | np.ndarray | None  # (an object array of WingParams when prefetched)
    fault_times: FloatArray | None
    param_table: FloatArray | None = None
    noise_key: np.ndarray | None = None


def observed_speeds(u: FloatArray, bias: FloatArray | None) -> FloatArray:
    """The observed flow speeds ``u (1 + bias)`` of an air-data error (``u`` without one)."""
    return u if bias is None else u * (1.0 + bias)


def episode_starts(cfg: EnvConfig, U: FloatArray, Zn: FloatArray, keys: np.ndarray | None = None) -> EpisodeStarts:
    """Map rows of uniforms (k, n_unif), normals (k, n_norm) and noise keys (k,) to episode starts.

    Shared by the single and the vector environment, so equal random numbers give equal episodes.
    """
    k = U.shape[0]
    col = 0
    lo, hi = cfg.flow_speed
    if hi > lo:
        u = lo + (hi - lo) * U[:, col]
        col += 1
    else:
        u = np.full(k, lo)
    x0 = np.zeros((k, cfg.n_x))  # (lag states zero: the wake at rest, Wagner's start)
    s_lo, s_hi = cfg.init_scale
    if s_hi > s_lo:  # log-uniform scale per episode
        scale: Any = np.exp(math.log(s_lo) + (math.log(s_hi) - math.log(s_lo)) * U[:, col])[:, None]
        col += 1
    else:
        scale = s_lo
    np.multiply(Zn[:, :N_DOF], scale, out=x0[:, :N_DOF])
    gust_params = None
    if isinstance(cfg.gust, OneMinusCosineGust):
        gust_params = np.empty((k, 3))
        for j, (glo, ghi) in enumerate(_gust_ranges(cfg)):
            if glo == ghi:
                gust_params[:, j] = glo
            else:
                gust_params[:, j] = glo + (ghi - glo) * U[:, col]
                col += 1
    params = table = None
    if cfg.uncertainty:
        m = CANDIDATES * len(cfg.uncertainty)
        table = draw_param_table(cfg.params, cfg.uncertainty, U[:, col : col + m])
        params = wings_of(table, cfg.params)
        col += m
    bias = None
    if cfg.flow_speed_bias is not None:
        bias = cfg.flow_speed_bias.error(U[:, col])
        col += 1
    fault_times = None
    if cfg.faults:
        fault_times = np.empty((k, len(cfg.faults)))
        for j, f in enumerate(cfg.faults):
            fault_times[:, j] = f.at[0] + (f.at[1] - f.at[0]) * U[:, col]
            col += 1
    normals = Zn[:, N_DOF : N_DOF + 2] if isinstance(cfg.gust, DrydenGust) else None
    return EpisodeStarts(u, bias, x0, gust_params, normals, params, fault_times, table, keys if noisy(cfg) else None)


def fault_step(t: float, dt: float) -> int:
    """The first step whose start time ``k dt`` is at or after ``t``."""
    return max(0, math.ceil(t / dt - 1e-9))
