r"""The layout of a step and its step matrix ``F``: every linear part of a step is one product ``F z``.

``z`` (columns of ``F``) holds what a step starts from, ``F z`` (rows) what the linear plant
makes of it::

    z = [ x_k        the wing's state (8: [q, q']; 12 with the lag states of aero="unsteady")
          tau_k      applied torques, the lag's state        (n, with an actuator bandwidth)
          a_k        the clipped action                      (n)
          v_k        the actuator input (delayed, rate-limited, faulted command)  (n, with
                     an actuator model or faults; otherwise the torque is max_torque * a_k)
          w_k        the gust velocity held over the step    (1)
          1 ]                                                (the observed speed's column)

    F z = [ obs_{k+1}  noise-free observation channels, then the observed speed u_obs
            x_{k+1}    (the first rows of obs_{k+1} when the whole state is observed)
            tau_{k+1}  (with a lag) ]

With an actuator model or faults the action enters the dynamics only through ``v_k``, so its
block comes last, ``z = [x_k, tau_k, v_k, w_k, 1, a_k]``, and the product skips it (with the
gust's and the constant's columns when they are unused: :attr:`Layout.k_used`).

The structural rows are the exact zero-order hold of the model (eq. 21) with the lag
integrated alongside; the observation rows are the sensors' output matrices applied to the
next state and to the torque and gust held over the step
(:func:`~flutter_env.plant.sensors.output_matrices`). What is not linear (the action clip,
the actuator path, the gust's shape, noise, the clip of the observation, the costs and the
termination) is :mod:`flutter_env.plant.step`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_DOF, StateSpace, discretize, state_space
from flutter_env.params import WingParams, stacked_fields
from flutter_env.plant.actuators import lagged_state_space
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.sensors import output_matrices

__all__ = ["Blocks", "Layout", "StepMatrix", "build_step_matrix", "factor", "plant_blocks"]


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
    k_used: int  # the leading columns of F that can be nonzero (the others are skipped)
    y_obs: slice
    y_x: slice
    y_tau: slice
    n_dyn: int  # rows of F: [obs, x_next, tau_next]

    @property
    def n_own(self) -> int:
        """The leading rows of ``F`` that depend on the wing and its speed (all but the lag's: its
        rows are the actuator's alone, the same for every wing)."""
        return self.y_tau.start if self.lag else self.n_dyn

    @staticmethod
    def of(cfg: EnvConfig) -> Layout:
        n = cfg.n_act
        lag = cfg.lag
        pipeline = cfg.actuator is not None or bool(cfg.faults)
        nx = cfg.n_x
        z_x = slice(0, nx)
        e = nx
        z_tau = slice(e, e + n * lag)
        e += n * lag
        if pipeline:  # the action enters only through v: its columns last, after the used ones
            z_v = slice(e, e + n)
            z_w = e + n
            z_a = slice(e + n + 2, e + 2 * n + 2)
        else:
            z_a = slice(e, e + n)
            z_v = slice(e + n, e + n)
            z_w = e + n
        z_one = z_w + 1
        z_dim = z_a.stop if pipeline else z_one + 1
        k_used = z_one + 1 if cfg.observe_flow_speed else (z_w + 1 if cfg.gust is not None else z_w)
        obs_dim = cfg.obs_dim
        y_obs = slice(0, obs_dim)
        if cfg.observation == "state":
            y_x = slice(0, nx)  # the observed state is the next state
            e = obs_dim
        else:
            y_x = slice(obs_dim, obs_dim + nx)
            e = obs_dim + nx
        y_tau = slice(e, e + n * lag)
        return Layout(
            n, lag, pipeline, obs_dim, z_x, z_tau, z_a, z_v, z_w, z_one, z_dim, k_used, y_obs, y_x, y_tau, y_tau.stop
        )


def factor(W: FloatArray) -> FloatArray:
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

    continuous: StateSpace | None  # the wing's model (8 states, 12 with lag states), unbatched only
    Ad: FloatArray
    Bd: FloatArray
    Gd: FloatArray
    Cx: FloatArray
    Ctau: FloatArray
    Dv: FloatArray
    Dw: FloatArray


def _first_order_columns(
    cfg: EnvConfig, params: list[WingParams], u: float | FloatArray, table: FloatArray | None
) -> FloatArray:
    """``[A, B, G]`` (nx, nx + n + 1, k) of the wings ``params`` at speeds ``u`` (k,), one a column."""
    from flutter_env.model import check_flow_speed, first_order_columns

    return first_order_columns(
        stacked_fields(params, table), np.broadcast_to(check_flow_speed(u), (len(params),)), cfg.actuated
    )


def plant_blocks(
    cfg: EnvConfig, params: WingParams | list[WingParams], u: float | FloatArray, table: FloatArray | None = None
) -> Blocks:
    """:class:`Blocks` of one wing at one speed, or of a list of wings at speeds ``u`` (k,) (batched;
    ``table`` the list's numeric fields (k, 15) if at hand)."""
    from flutter_env.model import discretize_columns

    n, nx = cfg.n_act, cfg.n_x
    if isinstance(params, list):  # [A, B, G] of each wing as columns (nx, nx + n + 1, k)
        T = _first_order_columns(cfg, params, u, table)
        F = T.transpose(2, 0, 1)
        A, B, G = F[:, :, :nx], F[:, :, nx : nx + n], F[:, :, nx + n :]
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
        Ad, BGd = top[:, :, :nx], top[:, :, nx:]
    Bd, Gd = BGd[..., :n], BGd[..., n:]
    batch = A.shape[:-2]
    if cfg.observation == "sensors":
        Cx, Dt, Dw = output_matrices(cfg.sensors, A, B, G)
    else:
        p0 = nx if cfg.observation == "state" else N_DOF
        Cx = np.broadcast_to(np.eye(nx)[:p0], (*batch, p0, nx))
        Dt = np.zeros((*batch, p0, n))
        Dw = np.zeros((*batch, p0, 1))
    if cfg.observe_actuator:  # the applied torques as further channels
        eye = np.broadcast_to(np.eye(n), (*batch, n, n))
        Cx = np.concatenate([Cx, np.zeros((*batch, n, nx))], axis=-2)
        Dt = np.concatenate([Dt, eye], axis=-2)
        Dw = np.concatenate([Dw, np.zeros((*batch, n, 1))], axis=-2)
    if cfg.lag:  # the torque is the lag's state, not a held input
        Ctau, Dv = Dt, np.zeros_like(Dt)
    else:
        Ctau, Dv = np.zeros((*batch, Dt.shape[-2], 0)), Dt
    return Blocks(ss, Ad, Bd, Gd, Cx, Ctau, Dv, Dw)


@dataclass(frozen=True)
class StepMatrix:
    """The step matrix ``F`` of one episode (rows: ``F z``, columns: ``z``) and the plant blocks it is made of.

    Batched (leading axis k) when built for several episodes at once.
    """

    F: FloatArray
    blocks: Blocks


def build_step_matrix(cfg: EnvConfig, layout: Layout, blocks: Blocks, u_obs: float | FloatArray) -> StepMatrix:
    """Assemble ``F`` from the plant blocks and the observed speed (leading batch axes carry through)."""
    L = layout
    n = L.n
    mt = cfg.max_torque
    batch = blocks.Ad.shape[:-2]
    nx = L.z_x.stop
    nxl = nx + n * L.lag
    F = np.zeros((*batch, L.n_dyn, L.z_dim))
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
        chan = rows_x[..., :nx, :]
    else:
        chan = (blocks.Cx @ rows_x[..., :nx, :]) + blocks.Dv @ held
        if L.lag:
            chan = chan + blocks.Ctau @ rows_x[..., nx:, :]
        chan[..., :, L.z_w] += blocks.Dw[..., 0]
        if cfg.observation == "state":  # the state rows exactly as the zero-order hold gives them
            chan[..., :nx, :] = rows_x[..., :nx, :]
    p = cfg.n_channels
    F[..., :p, :] = chan
    if cfg.observe_flow_speed:
        F[..., p, L.z_one] = u_obs
    if L.y_x.start != 0:
        F[..., L.y_x, :] = rows_x[..., :nx, :]
    F[..., L.y_tau, :] = rows_x[..., nx:, :]
    F.setflags(write=False)
    return StepMatrix(F, blocks)
