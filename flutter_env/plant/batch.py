"""N wings' episodes: their state, their step matrices, new episodes and one step of all of them.

:class:`WingBatch` is what both environments hold: the single environment one of one wing, the
vector environment one of ``num_envs``. A step is :mod:`flutter_env.plant.step` (the linear plant
in one compiled call; the unlinearized dynamics in two around their compiled RK4); a new
episode (:meth:`WingBatch.start`) writes an :class:`~flutter_env.plant.starts.EpisodeStarts` into
the wings' rows and returns their first observations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from flutter_env.arrays import FloatArray
from flutter_env.errors import InvalidParameterError
from flutter_env.model import N_DOF
from flutter_env.plant.gusts import DrydenGust, OneMinusCosineGust
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.starts import EpisodeStarts, fault_step, observed_speeds
from flutter_env.plant.step import (
    Outputs,
    Plant,
    actions_in,
    actuator_path,
    columns_into,
    entry_point,
    fresh_columns,
    inputs,
    observe,
    outputs_nonlinear,
    start_noise,
    step_linear,
    wings,
)

__all__ = ["CommandPath", "WingBatch", "check_actions", "object_array", "transposed"]


class WingBatch:
    """The episodes of N wings of one :class:`~flutter_env.plant.kernel.Kernel` (see the module docstring).

    ``wings`` the compiled step's state (a record per wing: :func:`~flutter_env.plant.step.wings`),
    ``plant`` the step matrices and the product's columns (:class:`~flutter_env.plant.step.Plant`),
    ``out`` the last step's results (:class:`~flutter_env.plant.step.Outputs`), ``u`` and ``u_obs`` the true
    and observed flow speeds, ``params`` each wing's ``WingParams``, ``fault_time`` the drawn fault times.
    """

    def __init__(self, kernel: Kernel, N: int) -> None:
        cfg, L = kernel.cfg, kernel.layout
        self.kernel = kernel
        self.N = N
        self.wings = wings(kernel.record, N)
        self._sizes = (cfg.n_act, cfg.obs_dim, L.n_dyn, N)  # (of Outputs.empty)
        self.out = Outputs.empty(*self._sizes)
        self.u = np.full(N, cfg.flow_speed[0])
        self.u_obs = self.u.copy()
        self.params = object_array([cfg.params] * N)
        self.fault_time = np.zeros(N)
        # the step matrices' transposes (their used columns): the wing's rows (k_used, n_own, 1) every wing's, or
        # (..., N) each one's; the others (the lag's) every wing's
        T = transposed(kernel.step_matrix(cfg.flow_speed[0]).F[None], L.k_used)
        Z = np.zeros((L.z_dim, N))
        Z[L.z_one] = 1.0
        self.plant = Plant(np.ascontiguousarray(T[:, : L.n_own]), np.ascontiguousarray(T[:, L.n_own :]), Z)
        self.own = False
        self.Cx: FloatArray | None = None  # (N, p, 8) each wing's sensor matrix, where it varies
        # the unlinearized model of these wings (the nominal one until a wing is drawn or given) and its channels
        self._nonlinear: Any = kernel.nonlinear_model() if kernel.nonlinear else None
        self._drawn = False
        self._H = kernel.channel_matrix() if kernel.nonlinear else None
        # the exponential step's matrices (every wing's, or each one's once a wing has its own step matrix)
        self._exp: Any = self._nonlinear.exponential_matrices(cfg.flow_speed[0], self._h) if kernel.nonlinear else None
        self._every = np.arange(N)
        self._fresh = np.zeros((), dtype=self.wings.dtype)  # a wing's record at a start
        self._compiled: dict[tuple[Any, ...], Any] = {}  # the step's machine code per function and types
        self._dryden: dict[float, FloatArray] = {}  # the Dryden filters' coefficients (a wing's row) per speed
        self._nominal_entries = object_array([cfg.params] * N)  # (the started wings' where none is drawn or given)
        self._Cx0 = self._nominal_Cx()
        self._config = kernel.record[0]

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_compiled"] = {}  # (machine code is not pickled: found again at the next step)
        return state

    # --- new episodes --------------------------------------------------------------------------
    def start(
        self,
        idx: NDArray[np.intp],
        starts: EpisodeStarts,
        options: list[dict[str, Any]] | None = None,
        built: tuple[FloatArray, FloatArray | None] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Begin new episodes in wings ``idx`` from ``starts`` (rows matching ``idx``); ``options[i]``: wing ``i``'s
        reset options (``state``, ``flow_speed``, ``params``); ``built``: the episodes' step matrices made ahead
        (:class:`~flutter_env.plant.prefetch.Prefetch`): transposes of their own rows (k_used, n_own, len(idx)) and
        sensor matrices or ``None``.

        Returns the wings' first observations (len(idx), obs_dim) and ``{"x0", "u", "u_obs", "params",
        "explicit_params", "channels"}`` of the starts (``channels`` (obs_dim, len(idx)) noise-free).
        """
        kernel, cfg, L, W = self.kernel, self.kernel.cfg, self.kernel.layout, self.wings
        u, x0, params, explicit = starts.u, starts.x0, starts.params, None
        if options is not None and any(options[i] for i in idx):
            params = list(params) if params is not None else None
            u, x0, explicit = u.copy(), x0.copy(), np.zeros(len(idx), dtype=bool)
            for row, i in enumerate(idx):
                opt = options[i]
                if "flow_speed" in opt:
                    u[row] = kernel.check_speed(opt["flow_speed"])
                    built = None  # (matrices made ahead are of the drawn speed)
                if "state" in opt:
                    x0[row] = kernel.check_state(opt["state"])
                if "params" in opt:
                    params = params or [cfg.params] * len(idx)
                    params[row] = kernel.check_params(opt["params"])
                    explicit[row] = True
                    built = None
        u_obs = observed_speeds(u, starts.bias)
        if params is None:
            entries = self._nominal_entries[: len(idx)]
        else:
            drawn = isinstance(params, np.ndarray) and params.dtype == object  # (an object array from Prefetch)
            entries = params if drawn else object_array(list(params))
        own = params is not None or (
            (cfg.sampled or starts.bias is not None or options is not None)
            and bool((u_obs != cfg.flow_speed[0]).any() or (u != cfg.flow_speed[0]).any())
        )
        if own or self.own:
            self._own_matrices(idx, u, entries, u_obs, built)
        self.params[idx] = entries
        if kernel.nonlinear and (params is not None or self._drawn):  # each wing its own unlinearized model
            self._drawn = True
            self._nonlinear = kernel.nonlinear_model(list(self.params))
        if kernel.nonlinear and self.own:
            self._own_exponential(idx, u, entries)
        self.u[idx], self.u_obs[idx] = u, u_obs
        idx = np.ascontiguousarray(idx, dtype=np.intp)
        fresh_columns(self.plant.Z, idx, x0, L.z_one)
        W[idx] = self._fresh  # (every field zero: delay line, rate limiter, step count, ...)
        if isinstance(cfg.gust, OneMinusCosineGust):
            W["cosine"][idx] = starts.gust_params
        if isinstance(cfg.gust, DrydenGust):
            self._start_dryden(idx, u, starts.gust_normals)
        if starts.noise_key is not None:
            W["key"][idx] = starts.noise_key
            start_noise(kernel.record, W, idx)
        if cfg.faults:
            t = starts.fault_times[:, 0] if starts.fault_times is not None else np.full(len(idx), cfg.faults[0].at[0])
            self.fault_time[idx] = t
            W["fault_step"][idx] = [fault_step(float(v), cfg.dt) for v in t]
        Cx = self.Cx[idx] if self.Cx is not None else self._Cx0
        rows = np.ascontiguousarray(kernel.reset_channels(x0, Cx, u_obs).T)
        obs = np.empty((len(idx), cfg.obs_dim), dtype=np.float32)
        self._call(observe, idx.flags.writeable, self._config, W, idx, rows, obs)
        info = {"x0": x0, "u": u, "u_obs": u_obs, "params": params, "explicit_params": explicit, "channels": rows}
        return obs, info

    def _nominal_Cx(self) -> FloatArray:
        """The nominal wing's sensor matrix at the nominal speed (every wing's where it does not vary)."""
        return self.kernel.step_matrix(self.kernel.cfg.flow_speed[0]).blocks.Cx

    def _own_matrices(
        self,
        idx: NDArray[np.intp],
        u: FloatArray,
        params: np.ndarray,
        u_obs: FloatArray,
        built: tuple[FloatArray, FloatArray | None] | None,
    ) -> None:
        """The wings ``idx`` get their own step matrices (every wing from then on has its own store row)."""
        kernel, L = self.kernel, self.kernel.layout
        if built is None:
            m = kernel.step_matrices(u, list(params), u_obs)
            built = (transposed(m.F[:, : L.n_own], L.k_used), m.blocks.Cx if kernel.cx_varies else None)
        rows, Cx = built
        if not self.own:
            self.plant = self.plant._replace(T=np.repeat(self.plant.T, self.N, axis=2))
            if kernel.cx_varies:
                self.Cx = np.repeat(self._Cx0[None], self.N, axis=0)
            self.own = True
        columns_into(self.plant.T, idx, rows)
        if Cx is not None and self.Cx is not None:
            self.Cx[idx] = Cx

    def _own_exponential(self, idx: NDArray[np.intp], u: FloatArray, params: np.ndarray) -> None:
        """The exponential step's matrices of the wings ``idx`` (each wing's from then on)."""
        from flutter_env.nonlinear import exponential_matrices

        if self._exp.E.shape[2] == 1:
            self._exp = type(self._exp)(*(np.repeat(M, self.N, axis=2) for M in self._exp))
        for M, rows in zip(self._exp, exponential_matrices(list(params), u, self._h), strict=True):
            M[:, :, idx] = rows

    @property
    def _h(self) -> float:
        """The exponential step's substep."""
        cfg = self.kernel.cfg
        return cfg.dt / cfg.substeps

    def _start_dryden(self, idx: NDArray[np.intp], u: FloatArray, normals: FloatArray | None) -> None:
        """The Dryden filters of the wings' speeds and their first states ``g_0 = L0 n`` (stationary)."""
        kernel, W = self.kernel, self.wings
        speeds = u[:1] if (u == u[0]).all() else np.unique(u)
        for speed in speeds:
            d = kernel.dryden(float(speed))
            assert d is not None and normals is not None
            at = idx if len(speeds) == 1 else idx[u == speed]
            n = normals if len(speeds) == 1 else normals[u == speed]
            coefficients = self._dryden.get(float(speed))
            if coefficients is None:
                if len(self._dryden) >= 64:
                    self._dryden.clear()
                coefficients = self._dryden[float(speed)] = np.concatenate([d.c, d.Phi.ravel(), d.L.ravel()])
            W["dryden"][at] = coefficients
            (l00, l01), (l10, l11) = d.L0.tolist()
            W["gust"][at] = np.stack([l00 * n[:, 0] + l01 * n[:, 1], l10 * n[:, 0] + l11 * n[:, 1]], axis=1)

    # --- one step ------------------------------------------------------------------------------
    def step(self, A: np.ndarray) -> Outputs:
        """One step of every wing from the actions ``A`` (N, n) (of :func:`check_actions`); the results are :attr:`out`.
        A non-finite action raises before anything is done."""
        kernel, W = self.kernel, self.wings
        self.out = out = Outputs.empty(*self._sizes, self.plant.Z)
        kinds = (A.dtype, A.flags.c_contiguous, A.flags.writeable, self.own)  # (the types that vary)
        if not kernel.nonlinear:
            if not self._call(step_linear, kinds, kernel.record, W, self.plant, A, self._every, out):
                raise _not_finite(A)
            return out
        if not self._call(inputs, kinds, kernel.record, W, self.plant, A, out):
            raise _not_finite(A)
        Z = self.plant.Z
        X = np.ascontiguousarray(Z[: kernel.cfg.n_x])  # [q, q'] (and the lag states of aero="unsteady")
        tau = np.zeros((N_DOF, self.N))
        tau[kernel.act_index] = out.torque
        w = np.ascontiguousarray(Z[kernel.layout.z_w])
        ru = np.divide(1.0, self.u, out=np.zeros(self.N), where=self.u > 0)
        X_next = np.empty_like(X)
        self._nonlinear.step_exponential_columns(X, tau, w, self.u, ru, self._exp, self._h, kernel.cfg.substeps, X_next)
        self._call(outputs_nonlinear, self.own, kernel.record, W, self.plant, self._H, X_next, self._every, out)
        return out

    def _call(self, f: Any, kinds: Any, *args: Any) -> Any:
        """``f(*args)`` through its machine code for these types (found at the first call: ``kinds``, the
        types of ``args`` that vary, is the key), without numba's dispatch."""
        key = (f.__name__, kinds)
        g = self._compiled.get(key)
        result = (f if g is None else g)(*args)
        if g is None:
            self._compiled[key] = entry_point(f, *args)
        return result

    @property
    def states(self) -> FloatArray:
        """(N, nx) the wings' current states (a view): ``[q, q']``, then the lag states of ``aero="unsteady"``."""
        return self.plant.Z[: self.kernel.cfg.n_x].T


class CommandPath:
    """The path of ``k`` rows' actions to the actuator inputs, run outside an environment by the functions
    every env step runs: :func:`~flutter_env.plant.step.actions_in` (``tau_cmd = max_torque clip(a, -1, 1)``)
    and :func:`~flutter_env.plant.step.actuator_path` (delay line, rate limit).

    For controllers that compute the actuator states from the commands they sent
    (:class:`agents.controllers.base.ActuatorStates`): a new element of the actuator path is then theirs
    too. A fault is not run (its time and kind are the episode's draw, unknown outside the env): a
    configuration with ``faults`` is refused. Every row starts at zero, as an episode does.
    """

    def __init__(self, kernel: Kernel, k: int) -> None:
        if kernel.cfg.faults:
            raise InvalidParameterError("CommandPath: a faulted actuator's path is the episode's draw (faults=...)")
        L = kernel.layout
        self.n, self.delay = kernel.cfg.n_act, kernel.cfg.delay
        self._c = kernel.record[0]
        self._v = L.z_v if L.pipeline else None
        self.wings = wings(kernel.record, k)
        self._Z = np.zeros((L.z_dim, k))

    def step(self, actions: Any) -> tuple[FloatArray, FloatArray]:
        """One step of every row from its actions (k, n) (normalized, as the env receives them): ``(cmd, v)``,
        the commanded torques and the actuator inputs (each (k, n); ``v`` is ``cmd`` without an actuator path)."""
        k = self.wings.shape[0]
        A = check_actions(actions, (k, self.n))
        if not np.isfinite(A).all():
            raise _not_finite(A)
        cmd = np.empty((self.n, k))
        actions_in(self._c, np.ascontiguousarray(A), self._Z, cmd)
        actuator_path(self._c, self.wings, self._Z, cmd)
        self.wings["steps"] += 1
        return cmd.T.copy(), (self._Z[self._v].T.copy() if self._v is not None else cmd.T.copy())

    def pending(self) -> FloatArray:
        """(k, delay n) the commands of the delay line not yet applied, newest first (the last step's first)."""
        k, d, n = self.wings.shape[0], self.delay, self.n
        if d == 0:
            return np.zeros((k, 0))
        last = self.wings["steps"] - 1  # (the slot of step s is s % d)
        slots = (last[:, None] - np.arange(d)[None, :]) % d
        ring = self.wings["ring"]  # (k, d, n)
        return np.take_along_axis(ring, slots[:, :, None], axis=1).reshape(k, d * n)  # (zeros before the first)

    def restart(self, rows: NDArray[np.bool_]) -> None:
        """The rows ``rows`` (a (k,) mask) back to an episode's start (nothing sent yet)."""
        self.wings[rows] = np.zeros((), dtype=self.wings.dtype)
        self._Z[:, rows] = 0.0


def transposed(F: FloatArray, k_used: int) -> FloatArray:
    """``F``'s (k, rows, >= k_used) first ``k_used`` columns, transposed as the product reads them:
    (k_used, rows, k), a wing last."""
    return np.ascontiguousarray(F[:, :, :k_used].transpose(2, 1, 0))


def object_array(items: list[Any]) -> np.ndarray:
    """A 1-D object array of ``items`` (numpy would otherwise unpack dataclasses it can iterate)."""
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out


def check_actions(A: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``A`` as a real array of ``shape`` (one action ``(n,)``, or ``(N, n)`` of the vector env), else an
    ``InvalidParameterError`` naming what is wrong; booleans, float16 and longdouble become float64. (Whether
    it is finite the step checks, before it does anything.)"""
    if type(A) is np.ndarray and A.shape == shape and (A.dtype == np.float32 or A.dtype == np.float64):  # (fast path)
        return A
    name = "action" if len(shape) == 1 else "actions"
    try:
        A = np.asarray(A)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a real numeric array of shape {shape}, got {A!r}") from None
    if A.shape != shape or A.dtype.kind not in "fiub":
        raise InvalidParameterError(f"{name} must be a real numeric array of shape {shape}, got {A.dtype} {A.shape}")
    if A.dtype.kind == "b" or (A.dtype.kind == "f" and A.dtype not in (np.float32, np.float64)):  # (numba's types)
        A = A.astype(np.float64)
    return A


def _not_finite(A: np.ndarray) -> InvalidParameterError:
    if A.shape[0] == 1:
        return InvalidParameterError(f"action must be finite, got {A[0].tolist()}")
    bad = np.flatnonzero(~np.isfinite(A).all(axis=1))
    return InvalidParameterError(f"actions must be finite; not for sub-environment(s) {bad[:8].tolist()}")
