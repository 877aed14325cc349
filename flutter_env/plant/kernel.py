r"""One step of N wings: the episode kernel that both environments wrap.

Everything that happens in an episode is defined here, once, in the manner of Gymnasium's
functional environments (``initial``, ``transition``, ``observation``, ``reward``,
``terminal``): the random episode starts (:func:`draw_block`, :func:`episode_starts`), the
per-episode plant (:meth:`Kernel.step_matrix`, :meth:`Kernel.linear_model`), the actuator
path, the gust and noise streams, the reward and the termination. ``TwoPlateWingEnv`` is
its adapter for one wing, ``TwoPlateWingVectorEnv`` for N.

The step
--------
Every linear part of a step is one matrix product of the *step matrix* ``F``
(rows: outputs, columns: inputs) with ``z = [x_k, tau_k (lag), a_k, v_k, w_k, 1]``::

    z = [ x_k        structural state (8)
          tau_k      applied torques, the lag's state        (n, with an actuator bandwidth)
          a_k        the clipped action                      (n)
          v_k        the actuator input (delayed, rate-limited, faulted command)  (n, with
                     an actuator model or faults; otherwise the torque is max_torque * a_k)
          w_k        the gust velocity held over the step    (1)
          1 ]                                                (observed speed, constants)

    F z = [ obs_{k+1}  noise-free observation channels, then the observed speed u_obs
            x_{k+1}    (the first rows of obs_{k+1} when the whole state is observed)
            tau_{k+1}  (with a lag)
            torque_k   the applied torque of the step (info["torque"])
            Lq x_k     sqrt(dt) times a factor of Q: |Lq x_k|^2 = dt x_k' Q x_k
            Lr a_k     sqrt(dt) times a factor of R diag(max_torque): dt tau_cmd' R tau_cmd ]

With an actuator model or faults the action enters the dynamics only through ``v_k``, so its
block comes last, ``z = [x_k, tau_k, v_k, w_k, 1, a_k]`` (:class:`Layout`), and the vector env's
product skips it (with the gust's and the constant's columns when they are unused).

The structural rows are the exact zero-order hold of the model (eq. 21) with the lag
integrated alongside; the observation rows are the sensors' output matrices applied to
the next state and to the torque and gust held over the step
(:func:`~flutter_env.plant.sensors.output_matrices`). The nonlinear parts act outside the
product: the action clip, the delay line, the rate limit and faults (the actuator path), the
1-cosine gust's shape, the measurement noise and the termination test.

Reward: ``r_k = -(|Lq x_k|^2 + |Lr a_k|^2) = -dt (x_k' Q x_k + tau_cmd' R tau_cmd)``, the
*commanded* torque ``tau_cmd = max_torque * a_k`` (the applied one without actuator
dynamics). Termination: an angle of ``x_{k+1}`` beyond ``angle_limit``, or a state that is
not finite.

Noise: the measurement noise and the Dryden filter's normals of step ``k`` of an episode are a
function of the episode's noise key (drawn with its start) and ``k`` (:mod:`flutter_env.plant.noise`),
so both environments see the same noise however their wings step.

Two evaluations of the one product
-----------------------------------
:meth:`Kernel.step_one` steps one wing of the linear plant in one compiled call
(:func:`~flutter_env.plant.onewing.step_linear`: on 4- to 30-vectors a numpy call costs more than the
arithmetic), of the unlinearized dynamics with Python floats and ``np.dot(z, F')``;
:meth:`ManyStepper.step` steps N wings stored as columns with ``F @ Z``, the passes around the
product compiled for the linear plant with scalar cost weights (:mod:`flutter_env.plant.columns`).
They evaluate the same ``F`` and agree to rounding (1e-12, the observations exactly,
``tests/test_vector_env.py``); their results are pinned to 24 significant bits to the versions
before this module existed (``tests/test_regression.py``).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError
from flutter_env.model import DOF_NAMES, N_DOF, N_STATE, StateSpace, discretize, state_space
from flutter_env.params import WingParams
from flutter_env.plant.actuators import lagged_state_space
from flutter_env.plant.columns import (
    actions_in,
    columns_from_rows,
    held_into,
    inputs_in,
    outputs_out,
    product_each,
    reset_rows,
    scatter_rows,
    start_columns,
    states_out,
)
from flutter_env.plant.config import OBS_BOUND, EnvConfig
from flutter_env.plant.gusts import DrydenGust, DrydenMatrices, OneMinusCosineGust, dryden_matrices
from flutter_env.plant.linear import LinearModel, assemble_linear_model
from flutter_env.plant.noise import KEY_DTYPE, noise_rows, rows_at
from flutter_env.plant.onewing import FAULT_LOSS, FAULT_NONE, FAULT_STUCK, LinearWing, step_linear, tables
from flutter_env.plant.sensors import output_matrices
from flutter_env.uncertainty import CANDIDATES, draw_param_table, wings_of
from flutter_env.validate import real

__all__ = ["EPISODE_CHUNK", "NOISE_CHUNK", "EpisodeStarts", "Kernel", "Prefetch", "StepMatrix", "draw_block",
           "episode_starts"]

#: Episodes whose random start is drawn at once (per environment; the same in the vector env).
EPISODE_CHUNK = 64
#: Rows times inner size times columns of one block of the vector env's shared product (:meth:`ManyStepper._product`).
_BLOCK_MNK = 2**18
#: Steps of noise normals the one-wing step makes at once (:func:`~flutter_env.plant.noise.noise_rows`;
#: the normals are those of the episode's key and step whatever the chunk; a power of two).
NOISE_CHUNK = 64


# ----------------------------------------------------------------------------------------------
# Episode starts
# ----------------------------------------------------------------------------------------------


def _gust_ranges(cfg: EnvConfig) -> list[tuple[float, float]]:
    return cfg.gust._bounds() if isinstance(cfg.gust, OneMinusCosineGust) else []


def draw_counts(cfg: EnvConfig) -> tuple[int, int]:
    """Uniforms and standard normals one episode start takes, in this order.

    Uniforms: the flow speed (if drawn), the initial-state scale (if a range), each ranged
    1-cosine gust parameter, the parameter candidates (uncertainty), the air-data error,
    each fault's time. Normals: the four initial angles, the Dryden filter's initial state.
    """
    lo, hi = cfg.init_scale
    n_unif = (int(cfg.sampled) + int(hi > lo) + sum(glo != ghi for glo, ghi in _gust_ranges(cfg))
              + CANDIDATES * len(cfg.uncertainty) + int(cfg.flow_speed_bias is not None) + len(cfg.faults))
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
    ``None`` without), ``x0`` initial states (k, 8),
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
    x0 = np.zeros((k, N_STATE))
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
    return EpisodeStarts(u, bias, x0, gust_params, normals, params, fault_times, table,
                         keys if noisy(cfg) else None)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# The step matrix
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """Where each block of ``z`` (columns of ``F``) and of ``F z`` (rows) lies; see the module docstring."""

    n: int
    lag: bool
    pipeline: bool  # an actuator input v_k is computed before the product
    obs_dim: int
    z_x: slice
    z_tau: slice
    z_a: slice
    z_v: slice
    z_w: int
    z_one: int  # the constant 1 (the observed speed's column)
    z_dim: int
    y_obs: slice
    y_x: slice
    y_tau: slice
    y_torque: slice
    y_cost_q: slice
    y_cost_r: slice
    n_dyn: int  # rows [obs, x_next, tau_next]: what the vector env multiplies per environment

    @staticmethod
    def of(cfg: EnvConfig) -> Layout:
        n = cfg.n_act
        lag = cfg.lag
        pipeline = cfg.actuator is not None or bool(cfg.faults)
        z_x = slice(0, N_STATE)
        e = N_STATE
        z_tau = slice(e, e + n * lag)
        e += n * lag
        if pipeline:  # the action enters only through v (and the cost rows): its columns last, after the used ones
            z_v = slice(e, e + n)
            z_w = e + n
            z_a = slice(e + n + 2, e + 2 * n + 2)
        else:
            z_a = slice(e, e + n)
            z_v = slice(e + n, e + n)
            z_w = e + n
        z_one = z_w + 1
        z_dim = z_a.stop if pipeline else z_one + 1
        obs_dim = cfg.obs_dim
        y_obs = slice(0, obs_dim)
        if cfg.observation == "state":
            y_x = slice(0, N_STATE)  # the observed state is the next state
            e = obs_dim
        else:
            y_x = slice(obs_dim, obs_dim + N_STATE)
            e = obs_dim + N_STATE
        y_tau = slice(e, e + n * lag)
        e += n * lag
        n_dyn = e
        y_torque = slice(e, e + n)
        e += n
        y_cost_q = slice(e, e + N_STATE)
        y_cost_r = slice(e + N_STATE, e + N_STATE + n)
        return Layout(n, lag, pipeline, obs_dim, z_x, z_tau, z_a, z_v, z_w, z_one, z_dim, y_obs, y_x, y_tau,
                      y_torque, y_cost_q, y_cost_r, n_dyn)  # fmt: skip


def _factor(W: FloatArray) -> FloatArray:
    """``L`` with ``L' L = W`` for symmetric positive semidefinite ``W``."""
    w, V = np.linalg.eigh(W)
    return np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T


@dataclass(frozen=True)
class Blocks:
    """The linear plant of one episode (leading batch axes allowed): what both the step and the linear model use.

    ``[x; tau]_{k+1} = Ad [x; tau]_k + Bd v_k + Gd w_k`` (the exact zero-order hold of the
    structure, with the lag when there is one); channels ``y = Cx x + Ctau tau + Dv v + Dw w``
    at a sample, ``v`` and ``w`` the inputs held over the step before it.
    """

    continuous: StateSpace | None  # structural model (8 states), unbatched only
    Ad: FloatArray
    Bd: FloatArray
    Gd: FloatArray
    Cx: FloatArray
    Ctau: FloatArray
    Dv: FloatArray
    Dw: FloatArray


def _stacked(params: list[WingParams], table: FloatArray | None = None) -> dict[str, Any]:
    """The fields of ``params`` as arrays (k,); ``table`` (k, 15) their numeric fields if already at hand."""
    names = WingParams.names()
    if table is None:
        get = operator.attrgetter(*names)
        table = np.array([get(p) for p in params], dtype=float).reshape(len(params), len(names))
    out: dict[str, Any] = {n: table[:, j] for j, n in enumerate(names)}
    out["aero"] = params[0].aero
    return out


def _first_order_columns(cfg: EnvConfig, params: list[WingParams], u: float | FloatArray,
                         table: FloatArray | None) -> FloatArray:  # fmt: skip
    """``[A, B, G]`` (8, 8 + n + 1, k) of the wings ``params`` at speeds ``u`` (k,), one a column."""
    from flutter_env.model import check_flow_speed, first_order_columns

    return first_order_columns(_stacked(params, table), np.broadcast_to(check_flow_speed(u), (len(params),)),
                               cfg.actuated)  # fmt: skip


def plant_blocks(cfg: EnvConfig, params: WingParams | list[WingParams], u: float | FloatArray,
                 table: FloatArray | None = None) -> Blocks:  # fmt: skip
    """:class:`Blocks` of one wing at one speed, or of a list of wings at speeds ``u`` (k,) (batched;
    ``table`` the list's numeric fields (k, 15) if at hand)."""
    from flutter_env.model import discretize_columns

    n = cfg.n_act
    if isinstance(params, list):  # [A, B, G] of each wing as columns (8, 8 + n + 1, k)
        T = _first_order_columns(cfg, params, u, table)
        F = T.transpose(2, 0, 1)
        A, B, G = F[:, :, :N_STATE], F[:, :, N_STATE : N_STATE + n], F[:, :, N_STATE + n :]
        ss = None
    else:
        ss = state_space(params, float(u), cfg.actuated)
        A, B, G = ss.A, ss.B, ss.G
    if cfg.lag:
        assert cfg.actuator is not None and cfg.actuator.bandwidth is not None
        Al, Bl, Gl = lagged_state_space(A, B, G, cfg.actuator.bandwidth)
        Ad, BGd = discretize(Al, np.concatenate([Bl, Gl], axis=-1), cfg.dt)
    elif ss is not None:
        d = ss.discretize(cfg.dt)  # the structural zero-order hold as before the kernel (bit for bit)
        Ad, BGd = d.Ad, np.hstack([d.Bd, d.Gd])
    else:  # (the columns as they are: [A, B, G] is the [A, B] of the hold)
        top = discretize_columns(T, cfg.dt).transpose(2, 0, 1)
        Ad, BGd = top[:, :, :N_STATE], top[:, :, N_STATE:]
    Bd, Gd = BGd[..., :n], BGd[..., n:]
    batch = A.shape[:-2]
    if cfg.observation == "sensors":
        Cx, Dt, Dw = output_matrices(cfg.sensors, A, B, G)
    else:
        p0 = N_STATE if cfg.observation == "state" else N_DOF
        Cx = np.broadcast_to(np.eye(N_STATE)[:p0], (*batch, p0, N_STATE))
        Dt = np.zeros((*batch, p0, n))
        Dw = np.zeros((*batch, p0, 1))
    if cfg.observe_actuator:  # the applied torques as further channels
        eye = np.broadcast_to(np.eye(n), (*batch, n, n))
        Cx = np.concatenate([Cx, np.zeros((*batch, n, N_STATE))], axis=-2)
        Dt = np.concatenate([Dt, eye], axis=-2)
        Dw = np.concatenate([Dw, np.zeros((*batch, n, 1))], axis=-2)
    if cfg.lag:  # the torque is the lag's state, not a held input
        Ctau, Dv = Dt, np.zeros_like(Dt)
    else:
        Ctau, Dv = np.zeros((*batch, Dt.shape[-2], 0)), Dt
    return Blocks(ss, Ad, Bd, Gd, Cx, Ctau, Dv, Dw)


@dataclass(frozen=True)
class StepMatrix:
    """The step matrix of one episode (see the module docstring) in the forms the two evaluations use.

    ``F`` (rows: outputs, columns: ``z``); ``T = F'`` contiguous, for ``np.dot(z, T)`` (``None`` in a batch);
    ``dyn`` the first ``n_dyn`` rows of ``F`` (observation, next state, next lag state).
    Batched (leading axis k) when built for several episodes at once.
    """

    F: FloatArray
    T: FloatArray | None
    dyn: FloatArray
    blocks: Blocks


def build_step_matrix(cfg: EnvConfig, layout: Layout, blocks: Blocks, u_obs: float | FloatArray,
                      dyn_only: bool = False) -> StepMatrix:  # fmt: skip
    """Assemble ``F`` from the plant blocks, the observed speed and the reward weights.

    ``dyn_only``: only the product's first ``n_dyn`` rows, what the vector env keeps of a wing's own
    matrix (then ``F`` is ``dyn``: its torque and cost rows are every wing's, in the kernel).
    """
    L = layout
    n = L.n
    mt = cfg.max_torque
    batch = blocks.Ad.shape[:-2]
    nxl = N_STATE + n * L.lag
    F = np.zeros((*batch, L.n_dyn if dyn_only else L.y_cost_r.stop, L.z_dim))
    # next [x; tau]: the zero-order hold, driven by the actuator input (or max_torque * a)
    rows_x = np.zeros((*batch, nxl, L.z_dim))
    rows_x[..., :, :nxl] = blocks.Ad
    if L.pipeline:
        rows_x[..., :, L.z_v] = blocks.Bd
    else:
        rows_x[..., :, L.z_a] = blocks.Bd * mt
    rows_x[..., :, L.z_w] = blocks.Gd[..., 0]
    # the torque held over the step as a row block
    held = np.zeros((n, L.z_dim))
    if L.pipeline:
        held[:, L.z_v] = np.eye(n)
    else:
        held[:, L.z_a] = np.diag(mt)
    if cfg.observation == "state" and not cfg.observe_actuator:
        chan = rows_x[..., :N_STATE, :]
    else:
        chan = (blocks.Cx @ rows_x[..., :N_STATE, :]) + blocks.Dv @ held
        if L.lag:
            chan = chan + blocks.Ctau @ rows_x[..., N_STATE:, :]
        chan[..., :, L.z_w] += blocks.Dw[..., 0]
        if cfg.observation == "state":  # the state rows exactly as the zero-order hold gives them
            chan[..., :N_STATE, :] = rows_x[..., :N_STATE, :]
    p = cfg.n_channels
    F[..., :p, :] = chan
    if cfg.observe_flow_speed:
        F[..., p, L.z_one] = u_obs
    if L.y_x.start != 0:
        F[..., L.y_x, :] = rows_x[..., :N_STATE, :]
    F[..., L.y_tau, :] = rows_x[..., N_STATE:, :]
    if dyn_only:
        F.setflags(write=False)
        return StepMatrix(F, None, F, blocks)
    F[..., L.y_torque, :] = rows_x[..., N_STATE:, :] if L.lag else held
    sq = math.sqrt(cfg.dt)
    F[..., L.y_cost_q, L.z_x] = sq * _factor(cfg.Q)
    F[..., L.y_cost_r, L.z_a] = sq * _factor(cfg.R) * mt
    dyn = np.ascontiguousarray(F[..., : L.n_dyn, :])
    T = _transposed(F) if not batch else None  # (a batch's members get theirs when one wing flies one)
    for a in (F, dyn):
        a.setflags(write=False)
    return StepMatrix(F, T, dyn, blocks)


def _transposed(F: FloatArray) -> FloatArray:
    T = np.ascontiguousarray(F.T)
    T.setflags(write=False)
    return T


# ----------------------------------------------------------------------------------------------
# The kernel
# ----------------------------------------------------------------------------------------------


@dataclass
class Wing:
    """The state of one wing's episode: the linear plant's in ``lin`` (the compiled step's arrays; ``x``
    then stays the initial state, the other step fields unused), the unlinearized dynamics' in the
    Python-float fields that step reads. :meth:`Kernel.state_of` reads the current state of either."""

    x: list[float]
    u: float
    u_obs: float
    matrix: StepMatrix
    params: WingParams
    tau: list[float] = field(default_factory=list)  # lag state
    v: list[float] = field(default_factory=list)  # the rate limiter's last output
    applied: list[float] = field(default_factory=list)  # the last actuator input (a stuck fault holds it)
    cmd: list[float] = field(default_factory=list)  # the last commanded torque
    delay: list[list[float]] = field(default_factory=list)  # commands not yet applied, oldest first
    gust_params: FloatArray | None = None
    gust_state: list[float] | None = None  # the Dryden filter's state (2)
    dryden_coef: tuple[float, ...] = ()  # its c, Phi, L as floats: c0 c1 p00 p01 p10 p11 l00 l01 l10 l11
    noise: list[list[float]] | None = None  # the normals of the current NOISE_CHUNK steps, a row per step
    noise_key: int = 0  # the episode's noise key
    fault_steps: list[int] = field(default_factory=list)
    fault_time: float = 0.0
    stepper: Any = None  # the unlinearized step (dynamics="nonlinear")
    k: int = 0
    lin: LinearWing | None = None  # the linear plant's compiled step state


class Kernel:
    """The episode kernel of one :class:`EnvConfig` (see the module docstring).

    Holds the layout of the step, the step matrices of the nominal wing per flow speed
    (cached) and the reward factors; builds per-episode matrices for drawn wings; steps
    one wing (:meth:`step_one`) or N (:meth:`step_many`).
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.layout = Layout.of(cfg)
        self._cache: dict[float, tuple[StepMatrix, DrydenMatrices | None]] = {}
        self._coef_cache: dict[float, tuple[FloatArray, FloatArray]] = {}  # (Kernel.dryden_rows)
        # normals per step: one per observation entry (the observed speed's is drawn and scaled by 0),
        # then the two of the turbulence filter
        self.n_sensor_noise = cfg.obs_dim * int(cfg.noisy)
        self.n_noise = self.n_sensor_noise + 2 * int(isinstance(cfg.gust, DrydenGust))
        self.noise_std = np.zeros(cfg.obs_dim)
        self.noise_std[: cfg.n_channels] = cfg.obs_noise
        self._noise_std = self.noise_std.tolist()
        self.low, self.high = cfg.observation_bounds()
        # observations within +-inner_bound are inside the bounds on every channel (-1: no such band,
        # e.g. an observed speed's positive lower bound; then every noisy observation is clipped)
        self.inner_bound = max(-1.0, float(min((-self.low).min(), self.high.min())))
        self.per_episode_matrix = bool(cfg.uncertainty) or cfg.flow_speed_bias is not None
        # the sensor matrix depends on the wing and its speed only through accelerometers (their rows of A)
        self.cx_varies = cfg.observation == "sensors" and any(s.type == "accel" for s in cfg.sensors)
        self._mt = cfg.max_torque.tolist()
        self._rate = None if cfg.rate_limit is None else (cfg.rate_limit * cfg.dt).tolist()
        self._quiet = min(cfg.angle_limit, OBS_BOUND)
        # what the one-wing step reads, as plain attributes (properties cost more than the arithmetic)
        self._dt, self._limit, self._p, self._obs_dim = cfg.dt, cfg.angle_limit, cfg.n_channels, cfg.obs_dim
        self._noisy = cfg.noisy
        self._state_obs = cfg.observation == "state" and not cfg.observe_actuator
        self._sensors = cfg.observation == "sensors"
        self._bias = cfg.flow_speed_bias is not None
        self._fault = cfg.faults[0] if cfg.faults else None
        self._extra_info = self._sensors or self.layout.pipeline or self._bias or self._fault is not None
        f = self._fault
        kind = FAULT_NONE if f is None else (FAULT_STUCK if f.kind == "stuck" else FAULT_LOSS)
        self._tables = tables(self.layout, delay=cfg.delay, rate=cfg.rate_limit is not None, fault_kind=kind,
                              fault_index=0 if f is None else f.index, dryden=isinstance(cfg.gust, DrydenGust),
                              noisy=cfg.noisy, n_sensor_noise=self.n_sensor_noise, angle_limit=cfg.angle_limit,
                              obs_bound=OBS_BOUND, state_bound=STATE_BOUND,
                              effectiveness=0.0 if f is None else f.effectiveness)  # fmt: skip
        self._mt_arr = np.array(cfg.max_torque, dtype=float)
        self._rate_arr = np.zeros(cfg.n_act) if cfg.rate_limit is None else np.array(cfg.rate_limit * cfg.dt, float)
        self._rows = self.layout.y_cost_r.stop
        self.nonlinear = cfg.dynamics == "nonlinear"
        self._act_index = [DOF_NAMES.index(a) for a in cfg.actuated]
        self._nl_nominal: Any = None
        # the leading columns of F's dyn rows that can be nonzero (Layout puts the others last): the
        # action's unless it goes through v, the gust's and the constant's only when used
        L = self.layout
        self.k_used = L.z_one + 1 if cfg.observe_flow_speed else (L.z_w + 1 if cfg.gust is not None else L.z_w)
        # the observation is the state itself (no further channel): its rows of F and Y are the state rows
        self.state_observed = cfg.observation == "state" and cfg.obs_dim == N_STATE
        # with that and no lag, a wing's rows of F (those columns) are its zero-order hold as it is: column c
        # is the hold's column src[c] times scale[c] (dyn_into)
        self._held_map: tuple[np.ndarray, FloatArray] | None = None
        if self.state_observed and not L.lag:
            n = cfg.n_act
            src, scale = np.full(self.k_used, -1, dtype=np.int64), np.ones(self.k_used)
            src[L.z_x] = np.arange(N_STATE)
            held = L.z_v if L.pipeline else L.z_a
            src[held] = N_STATE + np.arange(n)
            if not L.pipeline:
                scale[held] = cfg.max_torque
            if L.z_w < self.k_used:
                src[L.z_w] = N_STATE + n
            assert (src >= 0).all()
            self._held_map = (src, scale)

    # --- per-episode plant --------------------------------------------------------------------------
    def step_matrix(self, u: float, params: WingParams | None = None, u_obs: float | None = None) -> StepMatrix:
        """The step matrix at speed ``u`` for ``params`` (the nominal wing: cached per speed)."""
        if params is None and (u_obs is None or u_obs == u):
            return self._nominal(u)[0]
        blocks = plant_blocks(self.cfg, self.cfg.params if params is None else params, u)
        return build_step_matrix(self.cfg, self.layout, blocks, u if u_obs is None else u_obs)

    def step_matrices(self, u: FloatArray, params: list[WingParams], u_obs: FloatArray,
                      table: FloatArray | None = None, dyn_only: bool = False) -> StepMatrix:  # fmt: skip
        """Step matrices of k episodes at once (one batched zero-order hold); leading axis k (``table``:
        the wings' numeric fields (k, 15), if at hand; ``dyn_only``: see :func:`build_step_matrix`)."""
        blocks = plant_blocks(self.cfg, params, u, table)
        return build_step_matrix(self.cfg, self.layout, blocks, u_obs, dyn_only)

    def dyn_into(self, store: FloatArray, idx: NDArray[np.intp], u: FloatArray, params: list[WingParams],
                 u_obs: FloatArray, table: FloatArray | None = None) -> FloatArray | None:  # fmt: skip
        """The rows the vector env multiplies of the wings' own step matrices (:meth:`step_matrices` with
        ``dyn_only``, columns ``k_used``) into ``store[idx]``, ``store`` (N, k_used, n_dyn) (``store[i, c]``: wing
        ``i``'s column ``c`` of those rows); returns their sensor matrices (k, p, 8) where those vary
        (:attr:`cx_varies`), else ``None``. Where a wing's rows are its zero-order hold as it is
        (:attr:`_held_map`), straight from the hold's columns: the same numbers."""
        if self._held_map is not None:
            from flutter_env.model import discretize_columns

            E = discretize_columns(_first_order_columns(self.cfg, params, u, table), self.cfg.dt)
            held_into(store, idx, E, *self._held_map)
            return None
        m = self.step_matrices(u, params, u_obs, table, dyn_only=True)
        scatter_rows(store, idx, m.dyn)
        return m.blocks.Cx if self.cx_varies else None

    def nonlinear_model(self, params: WingParams | list[WingParams] | None = None) -> Any:
        """The unlinearized model (:class:`flutter_env.nonlinear.NonlinearModel`) of one wing or of a list."""
        from flutter_env.nonlinear import NonlinearModel

        cfg = self.cfg
        if params is None or params is cfg.params:
            if self._nl_nominal is None:
                self._nl_nominal = NonlinearModel(cfg.params, cubic_stiffness=cfg.cubic_stiffness,
                                                  freeplay=cfg.freeplay, lift=cfg.lift, stall_angle=cfg.stall_angle)
            return self._nl_nominal
        return NonlinearModel(params, cubic_stiffness=cfg.cubic_stiffness, freeplay=cfg.freeplay, lift=cfg.lift,
                              stall_angle=cfg.stall_angle)  # fmt: skip

    def _nonlinear_rows(self, y: FloatArray, x: Any, torque: Any, u_obs: Any) -> FloatArray:
        """``y`` with its observation and state rows from the unlinearized next state ``x`` (8 or (8, N))."""
        cfg, L = self.cfg, self.layout
        y = np.array(y)
        X = np.asarray(x, dtype=float)
        y[L.y_x] = X
        Cx = self._nominal(cfg.flow_speed[0])[0].blocks.Cx  # angle and rate channels: rows that select
        p = cfg.n_channels
        chan = Cx @ X
        if cfg.observe_actuator:
            chan = np.concatenate([chan[: p - cfg.n_act], np.asarray(torque, dtype=float)], axis=0)
        y[:p] = chan
        return y

    def episode_matrix(self, u: float, params: WingParams, u_obs: float) -> StepMatrix:
        """One episode's own step matrix, built by :meth:`step_matrices` (as the vector env builds it)."""
        m = self.step_matrices(np.array([u]), [params], np.array([u_obs]))
        b = m.blocks
        blocks = Blocks(None, b.Ad[0], b.Bd[0], b.Gd[0], b.Cx[0], b.Ctau[0], b.Dv[0], b.Dw[0])
        return StepMatrix(m.F[0], _transposed(m.F[0]), m.dyn[0], blocks)

    def dryden(self, u: float) -> DrydenMatrices | None:
        """The discretized Dryden filter at speed ``u`` (cached), ``None`` without turbulence."""
        return self._nominal(u)[1]

    def dryden_rows(self, u: float) -> tuple[FloatArray, FloatArray]:
        """``L0`` (1, 4) and the filter as the compiled steps read it (1, 10) (:func:`_dryden_coef`) at speed
        ``u``: rows for a batch of starts (cached)."""
        hit = self._coef_cache.get(u)
        if hit is None:
            if len(self._coef_cache) >= 256:
                self._coef_cache.clear()
            d = self.dryden(u)
            assert d is not None
            hit = self._coef_cache[u] = (d.L0.reshape(1, 4).copy(), _dryden_coef(d)[None])
        return hit

    def _nominal(self, u: float) -> tuple[StepMatrix, DrydenMatrices | None]:
        key = float(u)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if len(self._cache) >= 256:  # drawn speeds: keep the cache bounded
            self._cache.clear()
        cfg = self.cfg
        m = build_step_matrix(cfg, self.layout, plant_blocks(cfg, cfg.params, key), key)
        gust = dryden_matrices(cfg.gust, key, cfg.dt) if isinstance(cfg.gust, DrydenGust) else None
        self._cache[key] = out = (m, gust)
        return out

    @property
    def cost_factors(self) -> tuple[FloatArray, FloatArray]:
        """``(sqrt(dt) Lq, sqrt(dt) Lr diag(max_torque))``: ``dt x'Qx = |Fq x|^2``, ``dt tau'R tau = |Fr a|^2``."""
        F = self._nominal(self.cfg.flow_speed[0])[0].F
        L = self.layout
        return np.array(F[L.y_cost_q, L.z_x]), np.array(F[L.y_cost_r, L.z_a])

    def linear_model(self, u: float, params: WingParams | None = None) -> LinearModel:
        """The linear plant the controllers design on (see :class:`~flutter_env.plant.linear.LinearModel`)."""
        p = self.cfg.params if params is None else params
        m = self.step_matrix(u, params)
        return assemble_linear_model(self.cfg, p, float(u), m.blocks)

    # --- checks of per-episode options ------------------------------------------------------------
    def check_state(self, x0: Any) -> FloatArray:
        x = np.array(x0, dtype=float)
        if x.shape != (N_STATE,):
            raise InvalidParameterError(f"options['state'] must have shape (8,), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InvalidParameterError("options['state'] must be finite")
        return x

    def check_speed(self, u: Any) -> float:
        from flutter_env.plant.config import MAX_FLOW_SPEED

        v = real("options['flow_speed']", u, low=0.0, high=MAX_FLOW_SPEED)
        lo, hi = self.cfg.flow_speed
        if self.cfg.observe_flow_speed and not lo <= v <= hi and hi > lo:
            raise InvalidParameterError(
                f"options['flow_speed'] must lie in the env's observed range [{lo:g}, {hi:g}], got {v:g}")
        if self.cfg.observe_flow_speed and hi == lo and v != lo:
            raise InvalidParameterError(
                f"options['flow_speed'] must be the env's observed flow speed {lo:g}, got {v:g}; make the env with "
                "a flow_speed range to observe others")  # fmt: skip
        return v

    def check_params(self, value: Any) -> WingParams:
        if not isinstance(value, WingParams):
            raise InvalidParameterError(f"options['params'] must be a WingParams, got {value!r}")
        return value


    # --- one wing -----------------------------------------------------------------------------------
    def start_one(self, start: EpisodeStarts, options: dict[str, Any]) -> tuple[Wing, np.ndarray, dict[str, Any]]:
        """Begin an episode from row 0 of ``start``; ``options`` ``state``, ``flow_speed``, ``params`` override it."""
        cfg = self.cfg
        u = self.check_speed(options["flow_speed"]) if "flow_speed" in options else float(start.u[0])
        x0 = self.check_state(options["state"]) if "state" in options else start.x0[0]
        params = cfg.params if start.params is None else start.params[0]
        if "params" in options:
            params = self.check_params(options["params"])
        u_obs = u if start.bias is None else u * (1.0 + float(start.bias[0]))
        if params is cfg.params and u_obs == u and not cfg.sampled and u == cfg.flow_speed[0]:
            matrix, dryden = self._nominal(u)  # the shared matrix of a fixed-speed nominal wing (cached)
        else:  # the wing's own matrix, built like the vector env's (one batched zero-order hold)
            matrix, dryden = self.episode_matrix(u, params, u_obs), self.dryden(u)
        n = cfg.n_act
        wing = Wing(x=x0.tolist(), u=u, u_obs=u_obs, matrix=matrix, params=params)
        if start.gust_params is not None:
            wing.gust_params = start.gust_params[0]
        gust = np.zeros(2)
        if start.gust_normals is not None:
            assert dryden is not None
            (l00, l01), (l10, l11) = dryden.L0.tolist()
            n0, n1 = start.gust_normals[0].tolist()
            gust[:] = l00 * n0 + l01 * n1, l10 * n0 + l11 * n1
        coef = np.zeros(10) if dryden is None else _dryden_coef(dryden)
        normals = np.zeros((NOISE_CHUNK, self.n_noise))
        if self.n_noise:
            assert start.noise_key is not None
            wing.noise_key = int(start.noise_key[0])
            noise_rows(wing.noise_key, 0, normals)
        if not self.nonlinear:  # the compiled step's arrays
            z = np.zeros(self.layout.z_dim)
            z[:N_STATE] = x0
            z[self.layout.z_one] = 1.0
            wing.lin = LinearWing(z, np.zeros((max(cfg.delay, 1), n)), np.zeros(n), gust, coef, normals)
        else:  # the Python-float step's state
            wing.stepper = self.nonlinear_model(params).scalar_stepper(u, cfg.dt, cfg.substeps)
            if cfg.lag:
                wing.tau = [0.0] * n
            if self.layout.pipeline:
                wing.v, wing.applied = [0.0] * n, [0.0] * n
                wing.delay = [[0.0] * n for _ in range(cfg.delay)]
            if start.gust_normals is not None:
                wing.gust_state, wing.dryden_coef = gust.tolist(), tuple(coef.tolist())
            if self.n_noise:
                wing.noise = normals.tolist()
        info: dict[str, Any] = {"state": x0.copy(), "flow_speed": u}
        if cfg.flow_speed_bias is not None:
            info["observed_flow_speed"] = u_obs
        if cfg.uncertainty or "params" in options:
            info["params"] = params
        if cfg.faults:
            t = float(start.fault_times[0, 0]) if start.fault_times is not None else cfg.faults[0].at[0]
            wing.fault_steps, wing.fault_time = [_fault_step(t, cfg.dt)], t
            info["fault"] = self._fault_info(t, False)
        obs = self._reset_channels(x0[None], matrix.blocks.Cx, np.array([u_obs]))[0]
        if self.n_noise and cfg.noisy:
            obs = obs + self.noise_std * normals[0, : cfg.obs_dim]
        return wing, np.clip(obs, self.low, self.high).astype(np.float32), info

    def _reset_channels(self, x0: FloatArray, Cx: FloatArray, u_obs: FloatArray) -> FloatArray:
        """(k, obs_dim) noise-free observations at a reset: the channels of ``x0`` with nothing held."""
        cfg = self.cfg
        if cfg.observation == "state" and not cfg.observe_actuator:
            chan = x0
        else:
            chan = np.einsum("...ij,kj->ki", Cx, x0) if Cx.ndim == 2 else np.einsum("kij,kj->ki", Cx, x0)
        if cfg.observe_flow_speed:
            return np.concatenate([chan, u_obs[:, None]], axis=1)
        return np.array(chan)

    def _fault_info(self, t: Any, active: Any) -> dict[str, Any]:
        f = self.cfg.faults[0]
        return {"actuator": f.actuator, "kind": f.kind, "time": t, "active": active}

    def actuator_input_one(self, wing: Wing, a: list[float]) -> list[float]:
        """The actuator input ``v_k`` of one wing from its clipped action: delay, rate limit, fault."""
        c = wing.cmd = [m * ai for m, ai in zip(self._mt, a, strict=True)]
        if wing.delay:
            wing.delay.append(c)
            c = wing.delay.pop(0)
        rate = self._rate
        if rate is not None:
            c = wing.v = [p + (d if -r <= (d := ci - p) <= r else (r if d > r else -r))
                          for ci, p, r in zip(c, wing.v, rate, strict=True)]  # fmt: skip
        if self._fault is not None and wing.k >= wing.fault_steps[0]:
            f = self._fault
            c = list(c)
            c[f.index] = wing.applied[f.index] if f.kind == "stuck" else f.effectiveness * c[f.index]
        wing.applied = c
        return c

    @staticmethod
    def state_of(wing: Wing) -> FloatArray:
        """The current structural state of one wing (a copy)."""
        return wing.lin.z[:N_STATE].copy() if wing.lin is not None else np.array(wing.x)

    def step_one(self, wing: Wing, a: list[float]) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        """One step of one wing from its clipped action ``a``: ``(obs, reward, terminated, info)``.

        The linear plant steps in one compiled call (:func:`~flutter_env.plant.onewing.step_linear`),
        the unlinearized dynamics with Python floats and the compiled RK4.
        """
        if wing.lin is not None:
            return self._step_one_linear(wing, a)
        L = self.layout
        v = self.actuator_input_one(wing, a) if L.pipeline else []
        if wing.gust_params is not None:
            w = float(OneMinusCosineGust.value(wing.gust_params, wing.k * self._dt))
        elif wing.gust_state is not None:  # (the vector env's arithmetic)
            c = wing.dryden_coef
            w = c[0] * wing.gust_state[0] + c[1] * wing.gust_state[1]
        else:
            w = 0.0
        z = [*wing.x, *wing.tau, *([*v, w, 1.0, *a] if L.pipeline else [*a, w, 1.0])]  # (the order of Layout)
        y = np.dot(np.array(z), wing.matrix.T)
        yl = y.tolist()
        # |sqrt(dt) Lq x|^2 = dt x'Qx and |sqrt(dt) Lr a|^2 = dt tau'R tau, as sums of squares of the cost rows
        h = math.hypot(*yl[L.y_cost_q])
        state_cost = h**2 if h < 1e150 else math.inf
        h = math.hypot(*yl[L.y_cost_r])
        control_cost = h**2 if h < 1e150 else math.inf
        # the unlinearized dynamics (the linear plant steps in _step_one_linear): RK4 from x_k with the
        # step's torque and gust
        torque = yl[L.y_torque]
        tau4 = [0.0, 0.0, 0.0, 0.0]
        for j, i in enumerate(self._act_index):
            tau4[i] = torque[j]
        x = list(wing.stepper(wing.x, tau4, w))
        y = self._nonlinear_rows(y, x, torque, wing.u_obs)
        yl = y.tolist()
        wing.x = x
        if L.lag:
            wing.tau = yl[L.y_tau]
        # |x| <= min(angle_limit, OBS_BOUND): no angle beyond the limit, nothing to clip, finite
        norm = math.hypot(*x)
        inside = norm <= self._quiet
        terminated = False if inside else _failed(x, norm, self._limit)
        if wing.noise is not None:
            self._advance_noise_one(wing)
        wing.k += 1
        if self._noisy:
            assert wing.noise is not None
            row = wing.noise[wing.k % NOISE_CHUNK]  # (its first obs_dim entries: the sensor noise)
            ol = [yi + si * ni for yi, si, ni in zip(yl[L.y_obs], self._noise_std, row, strict=False)]
            if max(ol) <= OBS_BOUND and min(ol) >= -OBS_BOUND:
                obs = np.array(ol, dtype=np.float32)
            else:
                obs = np.clip(np.array(ol), self.low, self.high).astype(np.float32)
        elif self._state_obs:
            if inside or not (max(x) > OBS_BOUND or min(x) < -OBS_BOUND or not math.isfinite(sum(x))):
                obs = y[L.y_obs].astype(np.float32)
            else:  # clipped before the cast, which would overflow
                obs = np.clip(y[L.y_obs], self.low, self.high).astype(np.float32)
        else:
            ob = yl[L.y_obs]
            if max(ob) <= OBS_BOUND and min(ob) >= -OBS_BOUND:
                obs = y[L.y_obs].astype(np.float32)
            else:
                obs = np.clip(y[L.y_obs], self.low, self.high).astype(np.float32)
        info = {"state_cost": state_cost, "control_cost": control_cost, "state": y[L.y_x],
                "torque": y[L.y_torque], "flow_speed": wing.u, "gust": w}  # fmt: skip
        if self._extra_info:
            if self._sensors:
                info["sensors"] = y[: self._p]
            if L.pipeline:
                info["torque_command"] = np.array(wing.cmd)
            if self._bias:
                info["observed_flow_speed"] = wing.u_obs
            if self._fault is not None:
                info["fault"] = self._fault_info(wing.fault_time, wing.k - 1 >= wing.fault_steps[0])
        return obs, -(state_cost + control_cost), terminated, info

    def _step_one_linear(self, wing: Wing, a: list[float]) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        L, lin = self.layout, wing.lin
        assert lin is not None
        k = wing.k
        w = 0.0 if wing.gust_params is None else float(OneMinusCosineGust.value(wing.gust_params, k * self._dt))
        noise = nxt = lin.noise
        if self.n_noise and (k + 1) % NOISE_CHUNK == 0:  # fresh normals for the next NOISE_CHUNK steps
            nxt = noise_rows(wing.noise_key, k + 1, np.empty((NOISE_CHUNK, self.n_noise)))
        fault_on = self._fault is not None and k >= wing.fault_steps[0]
        y = np.empty(self._rows)
        cmd = np.empty(len(a))
        obs = np.empty(self._obs_dim, dtype=np.float32)
        ints, floats = self._tables
        state_cost, control_cost, terminated, lin.head = step_linear(
            wing.matrix.F, lin.z, np.array(a), w, fault_on, k, lin.delay, lin.head, lin.rate, lin.gust, lin.coef,
            noise, nxt, self._mt_arr, self._rate_arr, self.noise_std, self.low, self.high, ints, floats, y, cmd, obs)
        lin.noise = nxt
        wing.k = k + 1
        info = {"state_cost": state_cost, "control_cost": control_cost, "state": y[L.y_x],
                "torque": y[L.y_torque], "flow_speed": wing.u, "gust": float(lin.z[L.z_w])}  # fmt: skip
        if self._extra_info:
            if self._sensors:
                info["sensors"] = y[: self._p]
            if L.pipeline:
                info["torque_command"] = cmd
            if self._bias:
                info["observed_flow_speed"] = wing.u_obs
            if self._fault is not None:
                info["fault"] = self._fault_info(wing.fault_time, fault_on)
        return obs, -(state_cost + control_cost), bool(terminated), info

    def _advance_noise_one(self, wing: Wing) -> None:
        """Turbulence state to the next step, and fresh normals every :data:`NOISE_CHUNK` steps."""
        assert wing.noise is not None
        k = wing.k  # the step just taken
        if wing.gust_state is not None:  # (the vector env's arithmetic)
            row, j = wing.noise[k % NOISE_CHUNK], self.n_sensor_noise
            e0, e1 = row[j], row[j + 1]
            g0, g1 = wing.gust_state
            _, _, p00, p01, p10, p11, l00, l01, l10, l11 = wing.dryden_coef
            wing.gust_state = [(p00 * g0 + p01 * g1) + (l00 * e0 + l01 * e1),
                               (p10 * g0 + p11 * g1) + (l10 * e0 + l11 * e1)]
        if (k + 1) % NOISE_CHUNK == 0:
            wing.noise = noise_rows(wing.noise_key, k + 1, np.empty((NOISE_CHUNK, self.n_noise))).tolist()


def _dryden_coef(d: DrydenMatrices) -> FloatArray:
    """The Dryden filter's ``c, Phi, L`` as one row: c0 c1 p00 p01 p10 p11 l00 l01 l10 l11."""
    return np.concatenate([d.c, d.Phi.ravel(), d.L.ravel()])


def _failed(x: list[float], norm: float, limit: float) -> bool:
    """Termination of one wing: an angle beyond ``limit``, or a state that is not finite (``|x| > STATE_BOUND``)."""
    angles = x[:N_DOF]
    if max(angles) > limit or min(angles) < -limit:
        return True
    return not norm <= STATE_BOUND


#: A state of a larger norm counts as not finite: its square, the reward, would overflow.
STATE_BOUND = 1e150


def _fault_step(t: float, dt: float) -> int:
    """The first step whose start time ``k dt`` is at or after ``t``."""
    return max(0, math.ceil(t / dt - 1e-9))




# ----------------------------------------------------------------------------------------------
# N wings
# ----------------------------------------------------------------------------------------------


class Wings:
    """The states of N wings' episodes, one wing per column of ``Z`` (see :meth:`ManyStepper.step`)."""

    def __init__(self, kernel: Kernel, N: int) -> None:
        cfg, L = kernel.cfg, kernel.layout
        n = cfg.n_act
        self.N = N
        self.Z = np.zeros((L.z_dim, N))  # z of the module docstring, one wing per column
        self.Z[L.z_one] = 1.0
        self.u = np.full(N, cfg.flow_speed[0])
        self.u_obs = self.u.copy()
        u0 = cfg.flow_speed[0]
        self.shared: StepMatrix | None = None if (cfg.sampled or kernel.per_episode_matrix) else \
            kernel.step_matrix(u0)  # fmt: skip
        # each wing's own rows of F (the first k_used columns, the others are zero), stored (k_used, n_dyn, N) so
        # that the product is one pass over contiguous (n_dyn, N) planes; None while every wing shares one matrix
        self.dyn_each: FloatArray | None = None
        self.Cx_each: FloatArray | None = None  # (N, p, 8): each wing's sensor matrix, for resets (if it varies)
        self.params = np.empty(N, dtype=object)  # each wing's drawn WingParams
        self.params[:] = [cfg.params] * N
        self.steps = np.zeros(N, dtype=np.int64)
        self.gust_params = np.zeros((N, 3))
        self.gust_state = np.zeros((N, 2))
        self.dryden = None
        # each wing's Dryden filter as the compiled step reads it: c0 c1 p00 p01 p10 p11 l00 l01 l10 l11
        self.dryden_coef = np.zeros((N, 10))
        if isinstance(cfg.gust, DrydenGust):
            self.dryden = {"Phi": np.zeros((N, 2, 2)), "L": np.zeros((N, 2, 2)), "c": np.zeros((N, 2))}
        # the normals of each wing's current step (row steps[i] of its episode: flutter_env.plant.noise)
        self.noise = np.zeros((N, kernel.n_noise)) if kernel.n_noise else None
        self.noise_key = np.zeros(N, dtype=KEY_DTYPE)  # each wing's episode's noise key
        # the Dryden filter every wing shares at a fixed flow speed (else each wing's own, above)
        self.dryden_shared = kernel.dryden(u0) if (self.dryden is not None and not cfg.sampled) else None
        self.v = np.zeros((n, N))  # the rate limiter's last output
        self.applied = np.zeros((n, N))  # the last actuator input
        self.delay = np.zeros((cfg.delay, n, N))  # a ring of the commands not yet applied
        self.head = 0  # the slot of the oldest command
        self.fault_steps = np.zeros(N, dtype=np.int64)
        self.fault_time = np.zeros(N)
        self.next_state_cost = np.zeros(N)
        self.nonlinear: Any = None  # each wing's own unlinearized model (drawn wings), else the kernel's


def _weight(F: FloatArray) -> float | FloatArray | None:
    """How to evaluate ``|F v|^2``: a scalar ``c`` (``F = sqrt(c) I``: ``c |v|^2``), the squared
    diagonal ``d`` (``d . v^2``), or ``None`` (a full product)."""
    d = np.diag(F)
    if F.shape[0] != F.shape[1] or not np.array_equal(F, np.diag(d)):
        return None
    if np.all(d == d[0]):
        return float(d[0] * d[0])
    return d * d


def quadratic(weight: float | FloatArray | None, F: FloatArray, V: FloatArray, work: FloatArray) -> FloatArray:
    """``|F v|^2`` for each column ``v`` of ``V`` (see :func:`_weight`)."""
    if isinstance(weight, float):
        return weight * np.einsum("ij,ij->j", V, V)
    if weight is not None:
        sq = np.multiply(V, V, out=work)
        return weight @ sq
    P = np.matmul(F, V, out=work)
    return np.einsum("ij,ij->j", P, P)


class ManyStepper:
    """:meth:`Kernel.step_many` with the work buffers and reward factors of one batch size."""

    def __init__(self, kernel: Kernel, N: int) -> None:
        cfg = kernel.cfg
        self.kernel = kernel
        self.Fq, self.Fr = kernel.cost_factors
        self.q_w, self.r_w = _weight(self.Fq), _weight(self.Fr)
        n = cfg.n_act
        self.work_a = np.empty((n, N)) if self.Fr.shape[0] == n else np.empty((self.Fr.shape[0], N))
        self.work_x = np.empty((N_STATE, N)) if self.Fq.shape[0] == N_STATE else np.empty((self.Fq.shape[0], N))
        self.mt_col = np.ascontiguousarray(cfg.max_torque[:, None])
        # the compiled passes (no actuator model, the linear plant, scalar cost weights)
        self.columns = (not kernel.layout.pipeline and not kernel.nonlinear and isinstance(self.q_w, float)
                        and isinstance(self.r_w, float))  # fmt: skip
        self.rate_col = None if cfg.rate_limit is None else (cfg.rate_limit * cfg.dt)[:, None]
        # the linear plant with scalar cost weights otherwise (actuator path, noise, turbulence): the passes
        # before and after the product compiled (inputs_in, outputs_out), the one-wing step's arithmetic
        self.compiled = (not self.columns and not kernel.nonlinear and isinstance(self.q_w, float)
                         and isinstance(self.r_w, float))  # fmt: skip
        self._no_noise = np.zeros((1, 0))
        self._no_obs = np.zeros((0, cfg.obs_dim), dtype=np.float32)

    def start(self, W: Wings, idx: NDArray[np.intp], starts: EpisodeStarts, options: list[dict[str, Any]] | None = None,
              built: tuple[FloatArray, FloatArray | None] | None = None) -> dict[str, Any]:  # fmt: skip
        """Begin new episodes in wings ``idx`` from ``starts`` (rows matching ``idx``); returns per-reset parts.

        ``built``: the episodes' step matrices already made (:class:`Prefetch`): ``dyn`` (N, k_used, n_dyn) whose
        rows ``idx`` are theirs and ``Cx`` (len(idx), p, 8) (``None`` if it is every wing's:
        :attr:`Kernel.cx_varies`).
        """
        kernel = self.kernel
        cfg = kernel.cfg
        u, x0 = starts.u, starts.x0
        drawn = starts.params  # (an object array when prefetched: it becomes W.params's entries as it is)
        params = drawn
        explicit = None
        if options is not None:
            params = list(drawn) if drawn is not None else None
            u, x0, explicit = u.copy(), x0.copy(), np.zeros(len(idx), dtype=bool)
            for row, i in enumerate(idx):
                opt = options[i]
                if "flow_speed" in opt:
                    u[row] = kernel.check_speed(opt["flow_speed"])
                if "state" in opt:
                    x0[row] = kernel.check_state(opt["state"])
                if "params" in opt:
                    params = params or [cfg.params] * len(idx)
                    params[row] = kernel.check_params(opt["params"])
                    explicit[row] = True
                    drawn = None
        u_obs = observed_speeds(u, starts.bias)
        # (without options or drawn speeds every start is at the nominal speed)
        other_speed = options is not None and bool((u != cfg.flow_speed[0]).any())
        own = params is not None or starts.bias is not None or cfg.sampled or other_speed
        if own or W.dyn_each is not None:  # wings with their own matrices: one batched build for all resets
            # the resets' wings, as W.params's entries (a prefetched object array as it is)
            entries = drawn if isinstance(drawn, np.ndarray) else _object_array(
                list(params) if params is not None else [cfg.params] * len(idx))  # fmt: skip
            if built is None:  # (built now, as the prefetch builds them: rows idx of a (N, k_used, n_dyn) array)
                source = np.empty((W.N, kernel.k_used, kernel.layout.n_dyn))
                Cx = kernel.dyn_into(source, idx, u, list(entries), u_obs)
            else:
                source, Cx = built
            if W.dyn_each is None:
                assert W.shared is not None or cfg.sampled or kernel.per_episode_matrix
                if W.shared is not None:
                    first = W.shared.dyn.T[: kernel.k_used, :, None]
                else:
                    first = source[idx[:1]].transpose(1, 2, 0)
                W.dyn_each = np.repeat(first, W.N, axis=2)
                if Cx is not None:
                    first_Cx = W.shared.blocks.Cx if W.shared is not None else Cx
                    W.Cx_each = np.repeat(np.asarray(first_Cx).reshape(-1, *Cx.shape[1:])[:1], W.N, 0)
                W.shared = None
            columns_from_rows(W.dyn_each, source, idx)
            if Cx is not None:
                W.Cx_each[idx] = Cx  # type: ignore[index]
            W.params[idx] = entries
            if kernel.nonlinear and params is not None:
                W.nonlinear = kernel.nonlinear_model(list(W.params))
        if starts.gust_params is not None:
            W.gust_params[idx] = starts.gust_params
        if W.dryden_shared is not None and other_speed:  # a reset option's own speed
            W.dryden_shared = None  # (each wing's own filter is kept below for every start)
        nrm, L0, coef = self._no_noise, self._no_noise, self._no_noise
        if starts.gust_normals is not None and W.dryden is not None:
            nrm = starts.gust_normals
            speeds = [cfg.flow_speed[0]] if not (cfg.sampled or other_speed) else u.tolist()  # (one for all
            rows = [kernel.dryden_rows(float(speed)) for speed in speeds]  # starts at the nominal speed)
            L0, coef = rows[0] if len(rows) == 1 else (np.concatenate([r[0] for r in rows]),
                                                        np.concatenate([r[1] for r in rows]))  # fmt: skip
            if not self.compiled:  # (the compiled passes read the one table, the numpy passes the three)
                for row, speed in enumerate(speeds):
                    d = kernel.dryden(float(speed))
                    assert d is not None
                    at = idx if len(speeds) == 1 else idx[row : row + 1]
                    W.dryden["Phi"][at], W.dryden["L"][at], W.dryden["c"][at] = d.Phi, d.L, d.c
        keys, noise = W.noise_key, self._no_noise  # (no noise: neither is read)
        if W.noise is not None:
            assert starts.noise_key is not None
            keys, noise = starts.noise_key, W.noise
        start_columns(idx, x0, u, u_obs, nrm, L0, coef, keys, kernel._tables[0], W.Z, W.u, W.u_obs, W.gust_state,
                      W.dryden_coef, W.steps, W.noise_key, noise, W.v, W.applied, W.delay)  # fmt: skip
        if cfg.faults:
            t = starts.fault_times[:, 0] if starts.fault_times is not None else np.full(len(idx), cfg.faults[0].at[0])
            W.fault_time[idx] = t
            W.fault_steps[idx] = [_fault_step(float(v), cfg.dt) for v in t]
        info: dict[str, Any] = {"x0": x0, "u": u, "u_obs": u_obs}
        if params is not None:
            info["params"] = params
        info["explicit_params"] = explicit  # (None without options)
        return info

    def state_cost(self, X: FloatArray) -> FloatArray:
        return quadratic(self.q_w, self.Fq, X, self.work_x if X.shape[1] == self.work_x.shape[1]
                         else np.empty((self.Fq.shape[0], X.shape[1])))  # fmt: skip

    def actuator_input(self, W: Wings, Ac: FloatArray) -> FloatArray:
        """The actuator inputs ``v_k`` (n, N) from the clipped actions ``Ac`` (n, N): delay, rate limit, fault."""
        cfg = self.kernel.cfg
        c = Ac * self.mt_col
        if cfg.delay:
            oldest = W.delay[W.head].copy()
            W.delay[W.head] = c
            W.head = (W.head + 1) % cfg.delay
            c = oldest
        if self.rate_col is not None:
            c = W.v + np.clip(c - W.v, -self.rate_col, self.rate_col)
            W.v = c
        if cfg.faults:
            f = cfg.faults[0]
            on = W.steps >= W.fault_steps
            if on.any():
                c = c.copy()
                row = W.applied[f.index] if f.kind == "stuck" else f.effectiveness * c[f.index]
                c[f.index] = np.where(on, row, c[f.index])
        W.applied = c
        return c

    def step(self, W: Wings, A: FloatArray, resetting: NDArray[np.intp]) -> dict[str, Any]:
        """One step of every wing from the actions ``A`` (N, n) (validated); wings ``resetting`` start anew after it.

        Returns the step's parts: ``Y`` (n_dyn, N) the product's observation and state rows
        (the reset wings' columns already hold their new episodes), ``state_cost``,
        ``control_cost``, ``terminated``, ``torque`` (N, n), ``gust`` (N,).
        """
        if self.compiled:
            return self._step_compiled(W, A, resetting)
        kernel, cfg, L = self.kernel, self.kernel.cfg, self.kernel.layout
        N = W.N
        Z = W.Z
        Ac = Z[L.z_a]  # the actions, float64, one wing per column
        if self.columns:  # (the passes below in one compiled pass each: flutter_env.plant.columns)
            control_cost, torque = np.empty(N), np.empty((N, L.n))
            actions_in(A, Z, L.z_a.start, kernel._mt_arr, float(self.r_w), control_cost, torque)  # type: ignore[arg-type]
        else:
            Ac[...] = A.T
            lo, hi = float(Ac.min()), float(Ac.max())
            if lo < -1.0 or hi > 1.0:
                np.clip(Ac, -1.0, 1.0, out=Ac)
            control_cost = quadratic(self.r_w, self.Fr, Ac, self.work_a)
        if cfg.gust is not None:
            Z[L.z_w] = self.gust_values(W)
        # cost of the state at the start of the step (computed when that state was made) and of the torques
        state_cost = W.next_state_cost
        if L.pipeline:
            Z[L.z_v] = self.actuator_input(W, Ac)
        Y = np.empty((L.n_dyn, N))
        self._product(W, Z, Y)
        if L.lag:
            torque = Y[L.y_tau].T.copy()
        elif L.pipeline:
            torque = Z[L.z_v].T.copy()
        elif not self.columns:
            torque = (Ac * self.mt_col).T
        if kernel.nonlinear:  # unlinearized dynamics: one compiled RK4 of all wings from x_k
            tau4 = np.zeros((N_DOF, N))
            tau4[kernel._act_index] = torque.T
            model = W.nonlinear if W.nonlinear is not None else kernel.nonlinear_model()
            X_next = np.empty((N_STATE, N))
            ru = np.divide(1.0, W.u, out=np.zeros(N), where=W.u > 0)
            model.step_columns(np.ascontiguousarray(Z[:N_STATE]), tau4, np.ascontiguousarray(Z[L.z_w]), W.u, ru,
                               cfg.dt / cfg.substeps, cfg.substeps, X_next)  # fmt: skip
            Y[...] = kernel._nonlinear_rows(Y, X_next, torque.T, W.u_obs)
        if self.columns:
            terminated, next_cost = np.empty(N, dtype=bool), np.empty(N)
            states_out(Y, L.y_x.start, Z, N_DOF, cfg.angle_limit, STATE_BOUND**2, float(self.q_w),  # type: ignore[arg-type]
                       terminated, next_cost)  # fmt: skip
        else:
            X = Y[L.y_x]
            Z[:N_STATE] = X
            if L.lag:
                Z[L.z_tau] = Y[L.y_tau]
            angles = X[:N_DOF]
            terminated = (angles.max(axis=0) > cfg.angle_limit) | (angles.min(axis=0) < -cfg.angle_limit)
            norm2 = np.einsum("ij,ij->j", X, X)
            terminated |= ~(norm2 <= STATE_BOUND**2)  # not finite (NaN compares false)
            next_cost = self.q_w * norm2 if isinstance(self.q_w, float) else self.state_cost(X)
        gust = Z[L.z_w].copy()
        if W.noise is not None:
            self.advance_noise(W, resetting)
        W.steps += 1
        W.next_state_cost = next_cost
        return {"Y": Y, "state_cost": state_cost, "control_cost": control_cost, "terminated": terminated,
                "torque": torque, "gust": gust, "next_cost": next_cost}  # fmt: skip

    def _product(self, W: Wings, Z: FloatArray, Y: FloatArray) -> None:
        """``Y = F Z``: each wing's own rows of ``F``, or the one every wing shares.

        The shared product goes in blocks of columns small enough (m k columns <= 2^18) that OpenBLAS
        multiplies each on one thread (it starts a second from twice that): on 4096 wings it would,
        which spins between steps and, when the other core is busy (a learner, a second run), makes a
        step up to twenty times slower. The blocks (a few hundred wings) also stay in the cache.
        """
        kernel = self.kernel
        k = kernel.k_used
        if W.dyn_each is not None:
            product_each(W.dyn_each, Z, k, Y)  # (compiled: flutter_env.plant.columns)
            return
        assert W.shared is not None
        D = W.shared.dyn if k == kernel.layout.z_dim else W.shared.dyn[:, :k]  # (skip the unused columns)
        Zk = Z[:k]
        N = Z.shape[1]
        blocks = -(-N // max(64, _BLOCK_MNK // max(1, D.shape[0] * k)))
        if N * D.shape[0] * k < 2 * _BLOCK_MNK:  # (one thread for the whole, e.g. the default env's)
            blocks = 1
        if blocks == 1:
            np.matmul(D, Zk, out=Y)
            return
        width = -(-N // blocks)  # (equal blocks: none of one column, which BLAS would round as a matrix-vector product)
        for j in range(0, N, width):
            np.matmul(D, Zk[:, j : j + width], out=Y[:, j : j + width])

    def _step_compiled(self, W: Wings, A: np.ndarray, resetting: NDArray[np.intp]) -> dict[str, Any]:
        """:meth:`step` in two compiled passes around the product (see :attr:`compiled`); its parts
        also hold ``obs`` (the observations of every wing not resetting) and ``cmd`` (the commanded torques)."""
        kernel, cfg, L = self.kernel, self.kernel.cfg, self.kernel.layout
        N, Z = W.N, W.Z
        ints, floats = kernel._tables
        control_cost, cmd = np.empty(N), np.empty((N, L.n))
        if isinstance(cfg.gust, OneMinusCosineGust):
            Z[L.z_w] = self.gust_values(W)
        state_cost = W.next_state_cost
        inputs_in(A, Z, kernel._mt_arr, float(self.r_w), ints, floats, W.delay, W.head, W.v,  # type: ignore[arg-type]
                  kernel._rate_arr, W.steps, W.fault_steps, W.gust_state, W.dryden_coef, control_cost, cmd)
        if cfg.delay:
            W.head = (W.head + 1) % cfg.delay
        Y = np.empty((L.n_dyn, N))
        self._product(W, Z, Y)
        if L.lag:
            torque = np.empty((N, L.n))  # (filled by outputs_out)
        elif L.pipeline:
            torque = Z[L.z_v].T.copy()
        else:
            torque = cmd
        terminated, next_cost = np.empty(N, dtype=bool), np.empty(N)
        obs = np.empty((N, cfg.obs_dim), dtype=np.float32)
        resets = np.zeros(N, dtype=bool)
        resets[resetting] = True
        outputs_out(Y, Z, ints, floats, float(self.q_w), W.steps, W.gust_state, W.dryden_coef,  # type: ignore[arg-type]
                    W.noise if W.noise is not None else self._no_noise, W.noise_key, resets, kernel.noise_std,
                    kernel.low, kernel.high, terminated, next_cost, obs, torque)  # fmt: skip
        W.steps += 1
        W.next_state_cost = next_cost
        return {"Y": Y, "state_cost": state_cost, "control_cost": control_cost, "terminated": terminated,
                "torque": torque, "gust": Z[L.z_w].copy(), "next_cost": next_cost, "obs": obs,
                "cmd": cmd}  # fmt: skip

    def gust_values(self, W: Wings) -> FloatArray:
        cfg = self.kernel.cfg
        if isinstance(cfg.gust, OneMinusCosineGust):
            return OneMinusCosineGust.value(W.gust_params, W.steps * cfg.dt)
        assert W.dryden is not None
        if W.dryden_shared is not None:  # (the arithmetic of the per-wing form below, bit for bit)
            c = W.dryden_shared.c
            return c[0] * W.gust_state[:, 0] + c[1] * W.gust_state[:, 1]
        return np.einsum("ni,ni->n", W.dryden["c"], W.gust_state)

    def advance_noise(self, W: Wings, resetting: NDArray[np.intp]) -> None:
        """Turbulence states to the next step, then the normals of the next step (not for wings about
        to be reset: their next episode's come with it)."""
        kernel = self.kernel
        assert W.noise is not None
        k = W.steps  # the step just taken
        if W.dryden is not None:
            eta = W.noise[:, kernel.n_sensor_noise :]
            shared = W.dryden_shared
            if shared is not None:  # the per-wing form's sums below, elementwise (the same bits)
                (p00, p01), (p10, p11) = shared.Phi.tolist()
                (l00, l01), (l10, l11) = shared.L.tolist()
                g0, g1, e0, e1 = W.gust_state[:, 0], W.gust_state[:, 1], eta[:, 0], eta[:, 1]
                new = np.empty_like(W.gust_state)
                new[:, 0] = (p00 * g0 + p01 * g1) + (l00 * e0 + l01 * e1)
                new[:, 1] = (p10 * g0 + p11 * g1) + (l10 * e0 + l11 * e1)
                W.gust_state = new
            else:
                d = W.dryden
                W.gust_state = (np.einsum("nij,nj->ni", d["Phi"], W.gust_state)
                                + np.einsum("nij,nj->ni", d["L"], eta))  # fmt: skip
        going = np.ones(W.N, dtype=bool)
        going[resetting] = False
        rows_at(W.noise_key, k + 1, np.flatnonzero(going), W.noise)

    def observe(self, W: Wings, Y: FloatArray, check_bounds: bool = True) -> np.ndarray:
        """(N, obs_dim) float32 observations of the rows ``Y[:obs_dim]`` with each wing's current normals."""
        kernel, cfg = self.kernel, self.kernel.cfg
        block = Y[: cfg.obs_dim]
        with np.errstate(over="ignore"):  # a failed wing's state may exceed float32; it is clipped below
            if cfg.noisy and W.noise is not None:
                rows = W.noise[:, : cfg.obs_dim]
                out = (block.T + kernel.noise_std * rows).astype(np.float32)
                b = kernel.inner_bound
                if b < 0 or not (out.max() <= b and out.min() >= -b):  # (rare, or NaN: clip only then)
                    np.clip(out, kernel.low, kernel.high, out=out)
                return out
            out = block.T.astype(np.float32)
        if check_bounds and (out.max() > OBS_BOUND or out.min() < -OBS_BOUND):  # (u stays inside)
            np.clip(out, kernel.low, kernel.high, out=out)
        return out

    def finish_resets(self, W: Wings, idx: NDArray[np.intp], Y: FloatArray, next_cost: FloatArray,
                      rewards: FloatArray, terminated: np.ndarray, truncated: np.ndarray, step_mask: np.ndarray,
                      obs: np.ndarray | None) -> None:  # fmt: skip
        """A step's outputs for the wings ``idx`` just started anew (:meth:`start`): their reset rows of ``Y``
        (observation, state), ``next_cost`` of their first states, a reward of 0, neither terminated nor
        truncated, out of ``step_mask``; ``obs`` (the compiled step's observations) their reset observations.
        With a scalar state weight in one compiled pass (:func:`~flutter_env.plant.columns.reset_rows`)."""
        kernel, cfg = self.kernel, self.kernel.cfg
        if isinstance(self.q_w, float):
            if kernel.state_observed:  # (the observation rows are the state rows, which reset_rows writes from Z)
                chan = self._no_noise
            else:
                chan = np.ascontiguousarray(self.reset_observation_rows(W, idx, W.Z[:N_STATE, idx].T).T)
            noisy = cfg.noisy and W.noise is not None
            reset_rows(idx, chan, W.Z, Y, kernel.layout.y_x.start, self.q_w, next_cost, rewards, terminated,
                       truncated, step_mask, W.noise if noisy else self._no_noise, kernel.noise_std, kernel.low,
                       kernel.high, noisy, obs if obs is not None else self._no_obs)  # fmt: skip
            return
        assert obs is None  # (only the compiled step, whose weights are scalars, observes in the step)
        x0 = W.Z[:N_STATE, idx]
        chan = self.reset_observation_rows(W, idx, x0.T)
        Y[: cfg.obs_dim, idx] = chan
        Y[kernel.layout.y_x, idx] = x0
        next_cost[idx] = self.state_cost(x0)
        for a in (rewards, terminated, truncated, step_mask):
            a[idx] = 0

    def reset_observation_rows(self, W: Wings, idx: NDArray[np.intp], x0: FloatArray) -> FloatArray:
        """(obs_dim, len(idx)) noise-free observation rows at a reset of wings ``idx``."""
        kernel = self.kernel
        Cx = W.Cx_each[idx] if W.Cx_each is not None else (W.shared.blocks.Cx if W.shared is not None else None)
        if Cx is None:
            Cx = kernel.step_matrix(kernel.cfg.flow_speed[0]).blocks.Cx
        return kernel._reset_channels(x0, Cx, W.u_obs[idx]).T


class Prefetch:
    """The next episode of each of N wings, started and with its step matrix built ahead, in batches.

    With per-episode plants (drawn wings, drawn speeds, an air-data error) a reset needs that
    episode's own zero-order hold; built for the few wings that reset at one step it costs
    milliseconds of fixed overhead. The next episode's random numbers are already drawn (a
    wing's block of :data:`EPISODE_CHUNK` starts), so its start and matrix are a function of
    them: :meth:`fill` builds them for many wings in one batched call, :meth:`take` hands them
    over at a reset. An entry is valid for one episode number only (the wing's episode count when
    it was built, so reseeding must :meth:`clear`); nothing here draws random numbers, so the
    streams are those of the single environment.
    """

    def __init__(self, kernel: Kernel, N: int) -> None:
        self.kernel = kernel
        self.N = N
        self.episode = np.full(N, -1, dtype=np.int64)  # the episode number each entry is for
        self.taken = N  # entries handed over since the last fill (all stale at first)
        self.fields: dict[str, np.ndarray] = {}  # the starts' entries built ahead, each (N, ...)
        self._absent: dict[str, None] = dict.fromkeys(EpisodeStarts.__dataclass_fields__)  # (the others: None)
        self.dyn: FloatArray | None = None  # (N, k_used, n_dyn): a wing's rows of its step matrix (Kernel.dyn_into)
        self.Cx: FloatArray | None = None  # (N, p, 8), only if the sensor matrix varies (Kernel.cx_varies)

    def clear(self) -> None:
        self.episode[:] = -1
        self.taken = self.N

    def ready(self, idx: NDArray[np.intp], episodes: NDArray[np.int64]) -> NDArray[np.bool_]:
        return self.episode[idx] == episodes

    def fill(self, idx: NDArray[np.intp], episodes: NDArray[np.int64], U: FloatArray, Zn: FloatArray,
             keys: np.ndarray) -> None:  # fmt: skip
        """Build the starts of episodes ``episodes`` of wings ``idx`` from their rows of random numbers."""
        kernel = self.kernel
        cfg = kernel.cfg
        starts = episode_starts(cfg, U, Zn, keys)
        params = starts.params if starts.params is not None else [cfg.params] * len(idx)
        if self.dyn is None:
            self.dyn = np.empty((self.N, kernel.k_used, kernel.layout.n_dyn))
        Cx = kernel.dyn_into(self.dyn, idx, starts.u, params, observed_speeds(starts.u, starts.bias),
                             starts.param_table)  # fmt: skip
        if Cx is not None:
            if self.Cx is None:
                self.Cx = np.empty((self.N, *Cx.shape[1:]))
            self.Cx[idx] = Cx
        for name, value in vars(starts).items():
            if value is None or name == "param_table":  # (what the matrices were built from)
                continue
            value = _object_array(value) if name == "params" else np.asarray(value)
            store = self.fields.get(name)
            if store is None:
                store = self.fields[name] = np.empty((self.N, *value.shape[1:]), dtype=value.dtype)
                self._absent.pop(name)
            store[idx] = value
        self.episode[idx] = episodes
        self.taken = 0

    def take(self, idx: NDArray[np.intp]) -> tuple[EpisodeStarts, FloatArray, FloatArray | None]:
        """The prefetched starts and matrices of wings ``idx`` (all ready); ``dyn`` the (N, k_used, n_dyn) store
        (its rows ``idx``, valid until the next :meth:`fill`), ``Cx`` ``None`` when the sensor matrix is
        every wing's."""
        assert self.dyn is not None
        starts = EpisodeStarts(**self._absent, **{name: store[idx] for name, store in self.fields.items()})
        self.episode[idx] = -1
        self.taken += len(idx)
        return starts, self.dyn, (self.Cx[idx] if self.Cx is not None else None)


def _object_array(items: list[Any]) -> np.ndarray:
    """A 1-D object array of ``items`` (numpy would otherwise unpack dataclasses it can iterate)."""
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out
