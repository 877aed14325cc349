"""The plant of one configuration: its layout, step matrices, linear model and the checks of reset options.

:class:`Kernel` is what both environments and the controllers share of an :class:`EnvConfig`:
the layout of a step (:mod:`flutter_env.plant.layout`), the compiled step's configuration record
(:func:`flutter_env.plant.step.config_record`), the step matrices of the nominal wing per flow
speed (cached) and of drawn wings (batched), the Dryden filter per speed, the linear model a
controller designs on (:meth:`Kernel.linear_model`) and the unlinearized model
(:meth:`Kernel.nonlinear_model`). The step itself is :mod:`flutter_env.plant.step`, a batch of
wings :mod:`flutter_env.plant.batch`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError
from flutter_env.model import DOF_NAMES, N_STATE
from flutter_env.params import WingParams
from flutter_env.plant.config import MAX_FLOW_SPEED, EnvConfig
from flutter_env.plant.gusts import DrydenGust, DrydenMatrices, dryden_matrices
from flutter_env.plant.layout import Layout, StepMatrix, build_step_matrix, plant_blocks
from flutter_env.plant.linear import LinearModel, assemble_linear_model
from flutter_env.plant.step import config_record
from flutter_env.validate import numbers_only, real

__all__ = ["Kernel"]

#: Flow speeds whose nominal step matrix and Dryden filter are kept (drawn speeds: the cache is bounded).
_CACHED_SPEEDS = 256


class Kernel:
    """The plant of one :class:`EnvConfig` (see the module docstring)."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.layout = Layout.of(cfg)
        self.low, self.high = cfg.observation_bounds()
        self.record = config_record(cfg, self.layout, self.low, self.high)
        self.nonlinear = cfg.dynamics == "nonlinear"
        #: per-episode plants: each episode needs its own step matrix (drawn wing, speed or air-data error)
        self.per_episode_matrix = bool(cfg.uncertainty) or cfg.flow_speed_bias is not None or cfg.sampled
        #: the sensor matrix depends on the wing and its speed only through accelerometers (rows of A)
        self.cx_varies = cfg.observation == "sensors" and cfg.accelerometers
        self.act_index = [DOF_NAMES.index(a) for a in cfg.actuated]
        self._cache: dict[float, StepMatrix] = {}
        self._dryden: dict[float, DrydenMatrices | None] = {}
        self._nl_nominal: Any = None

    # --- step matrices ---------------------------------------------------------------------------
    def step_matrix(self, u: float) -> StepMatrix:
        """The step matrix of the nominal wing at speed ``u`` (cached)."""
        key = float(u)
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) >= _CACHED_SPEEDS:
                self._cache.clear()
            cfg = self.cfg
            hit = self._cache[key] = build_step_matrix(cfg, self.layout, plant_blocks(cfg, cfg.params, key), key)
        return hit

    def step_matrices(
        self, u: FloatArray, params: list[WingParams], u_obs: FloatArray, table: FloatArray | None = None
    ) -> StepMatrix:
        """Step matrices of k episodes at once (one batched zero-order hold; leading axis k; ``table``:
        the wings' numeric fields (k, 15), if at hand)."""
        return build_step_matrix(self.cfg, self.layout, plant_blocks(self.cfg, params, u, table), u_obs)

    def dryden(self, u: float) -> DrydenMatrices | None:
        """The discretized Dryden filter at speed ``u`` (cached), ``None`` without turbulence. (Apart from the
        step matrix: an episode of a drawn wing or speed needs the filter of its speed, not the nominal wing.)"""
        key = float(u)
        if key not in self._dryden:
            if len(self._dryden) >= _CACHED_SPEEDS:
                self._dryden.clear()
            cfg = self.cfg
            self._dryden[key] = dryden_matrices(cfg.gust, key, cfg.dt) if isinstance(cfg.gust, DrydenGust) else None
        return self._dryden[key]

    def channel_matrix(self) -> FloatArray:
        """``H`` (p, nx + n): the channels ``H [x; torque]`` of a state and a held torque, for the
        unlinearized dynamics (which observe no accelerometer: the rows do not depend on the wing)."""
        b = self.step_matrix(self.cfg.flow_speed[0]).blocks
        return np.ascontiguousarray(np.concatenate([b.Cx, b.Dv], axis=1))

    def reset_channels(self, x0: FloatArray, Cx: FloatArray, u_obs: FloatArray) -> FloatArray:
        """(k, obs_dim) noise-free channels at a reset (nothing held): ``Cx x0`` (``Cx`` (p, 8) or (k, p, 8)),
        then ``u_obs``."""
        cfg = self.cfg
        if cfg.observation == "state" and not cfg.observe_actuator:
            chan = x0
        else:
            chan = np.einsum("ij,kj->ki", Cx, x0) if Cx.ndim == 2 else np.einsum("kij,kj->ki", Cx, x0)
        if cfg.observe_flow_speed:
            return np.concatenate([chan, u_obs[:, None]], axis=1)
        return np.array(chan)

    # --- models ----------------------------------------------------------------------------------
    def linear_model(self, u: float, params: WingParams | None = None) -> LinearModel:
        """The linear plant the controllers design on (see :class:`~flutter_env.plant.linear.LinearModel`)."""
        p = self.cfg.params if params is None else params
        blocks = self.step_matrix(u).blocks if params is None else plant_blocks(self.cfg, p, u)
        return assemble_linear_model(self.cfg, p, float(u), blocks)

    def nonlinear_model(self, params: WingParams | list[WingParams] | None = None) -> Any:
        """The unlinearized model (:class:`flutter_env.nonlinear.NonlinearModel`) of one wing or of a list."""
        from flutter_env.nonlinear import NonlinearModel

        cfg = self.cfg
        nominal = params is None or params is cfg.params
        if nominal and self._nl_nominal is not None:
            return self._nl_nominal
        model = NonlinearModel(
            cfg.params if nominal else params,
            cubic_stiffness=cfg.cubic_stiffness,
            freeplay=cfg.freeplay,
            lift=cfg.lift,
            stall_angle=cfg.stall_angle,
        )
        if nominal:
            self._nl_nominal = model
        return model

    # --- checks of per-episode options -----------------------------------------------------------
    def check_state(self, x0: Any) -> FloatArray:
        """A reset's state: ``nx`` numbers, or (with lag states) the 8 of ``[q, q']``, the lag states then zero."""
        nx = self.cfg.n_x
        shapes = f"({nx},)" if nx == N_STATE else f"({nx},) or ({N_STATE},)"
        numbers_only("options['state']", x0, f"{nx} numbers")
        x = np.array(x0, dtype=float)
        if x.shape == (N_STATE,) and nx > N_STATE:
            x = np.concatenate([x, np.zeros(nx - N_STATE)])
        if x.shape != (nx,):
            raise InvalidParameterError(f"options['state'] must have shape {shapes}, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InvalidParameterError("options['state'] must be finite")
        return x

    def check_speed(self, u: Any) -> float:
        v = real("options['flow_speed']", u, low=0.0, high=MAX_FLOW_SPEED)
        lo, hi = self.cfg.flow_speed
        if self.cfg.observe_flow_speed and not lo <= v <= hi and hi > lo:
            raise InvalidParameterError(
                f"options['flow_speed'] must lie in the env's observed range [{lo:g}, {hi:g}], got {v:g}"
            )
        if self.cfg.observe_flow_speed and hi == lo and v != lo:
            raise InvalidParameterError(
                f"options['flow_speed'] must be the env's observed flow speed {lo:g}, got {v:g}; make the env with "
                "a flow_speed range to observe others"
            )
        return v

    def check_params(self, value: Any) -> WingParams:
        if not isinstance(value, WingParams):
            raise InvalidParameterError(f"options['params'] must be a WingParams, got {value!r}")
        return value
