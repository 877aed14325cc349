r"""Linear MPC on the environment's own model: torque bounds (and the rate limit) as hard constraints, OSQP.

At every step, from the state ``z_0`` (the observation when the env observes its whole state, the
Kalman estimate of :mod:`agents.controllers.lqg` otherwise), the controller solves

.. math::

    \min_{a_0..a_{N-1}} \; \sum_{k=0}^{N-1} \left(z_k' Q_d z_k + \tau_k' R_d \tau_k\right) + z_N' P z_N
    \quad \text{s.t.} \quad z_{k+1} = A z_k + B \tau_k,\; \tau_k = \operatorname{diag}(\tau_{max}) a_k,\;
    -1 \le a_k \le 1,\; |\tau_k - \tau_{k-1}| \le r\,dt,

over the normalized actions ``a`` (``Q_d = Q dt``, ``R_d = R dt``; ``P`` the LQR's Riccati solution,
``r`` the env's ``actuator={"rate_limit": r}``, ``tau_{-1}`` the last command, zero at an episode
start), and applies ``a_0``. ``A, B`` are the LQR's model: the env's ``linear_model()`` (with the
Dryden filter's states when the state comes from the Kalman filter, so the MPC then equals the LQG).

Because the terminal cost is the Riccati solution, the unconstrained optimum is the LQR plan
``tau_k = -K z_k`` along its own prediction (``z_N' P z_N`` is the cost-to-go of the LQR from
``z_N``): with no constraint active the MPC *is* the LQR. The controller uses this exactly: when
the LQR plan over the horizon satisfies every bound (checked entry by entry), it is the QP's
solution and no QP is solved (``stats["unconstrained"]``); otherwise OSQP solves the condensed QP

.. math::

    \min_a \tfrac12 a' H a + (F z_0)' a \quad \text{s.t.} \quad l \le A_c a \le u,

with ``H`` and ``A_c = [I; D]`` (``D`` the first differences) built once; a step updates ``q =
F z_0`` (and, with a rate limit, the first bounds). OSQP is warm started from the row's previous
plan shifted by one step, with the LQR move at the predicted end state as its last move (the exact
continuation when nothing disturbed the prediction), and its duals shifted alike. A solve that does
not report ``solved`` (infeasible, not converged within ``max_iter``) falls back to the clipped LQR
action (``stats["fallback"]``). Batches: one QP per observation row, each row with its own warm start,
last command and filter state; ``episode_start`` and :meth:`MPCController.reset` clear them and
return OSQP's adaptive step size ``rho`` to its start (rows of a batch share the one solver, so its
adapted ``rho``: a row's solution then depends on the others' only within OSQP's tolerance).

Tolerances: OSQP's ``eps_abs = eps_rel = 1e-5`` on the normalized actions, i.e. 1e-5 of each torque
limit, checked every 5 iterations (checking every one costs more than it saves: on the saturated
benchmark scenario the median solved step took 0.55 ms checking each iteration, 0.34 ms every fifth);
the bounds hold to that tolerance and the applied action is clipped to ``[-1, 1]``. OSQP's polishing
is off (it prints to stdout and costs a second factorization).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from agents.controllers.base import env_config, episode_starts
from agents.controllers.lqg import (
    FORCE_NOISE,
    FilterRows,
    LQGController,
    applied_torque,
    observation_rows,
)
from agents.controllers.lqr import design_dlqr, design_model
from agents.controllers.margins import LinearFeedback
from agents.types import FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError, require
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.linear import LinearModel
from flutter_env.validate import choice, integer, real

__all__ = ["ESTIMATORS", "MPCController"]

ESTIMATORS = ("auto", "observation", "kalman")
#: OSQP's initial step size (its default), restored when a row restarts (see the module docstring).
RHO = 0.1


def _state_observed(model: LinearModel) -> bool:
    nz = model.n_states
    return model.C.shape[0] >= nz and bool(np.array_equal(model.C[:nz], np.eye(nz)))


class _QP:
    """One OSQP problem, set up once; :meth:`solve` updates ``q`` (and ``l, u``), warm starts and solves.

    OSQP's Python wrapper spends ~0.1 ms per ``solve()`` building its result namespace, more than a
    warm-started solve of this size takes; where the wrapper exposes its compiled solver
    (``OSQP._solver``, osqp >= 1.0), the handle calls it directly, otherwise the public API.
    """

    def __init__(self, H: sp.csc_matrix, A: sp.csc_matrix, l: FloatArray, u: FloatArray, settings: dict[str, Any]):
        require("osqp", "control")
        import osqp

        self.solver = osqp.OSQP()
        try:
            self.solver.setup(H, np.zeros(H.shape[0]), A, l, u, **settings)
        except ValueError:  # an osqp without the duality-gap check (< 1.0)
            self.solver = osqp.OSQP()
            self.solver.setup(
                H, np.zeros(H.shape[0]), A, l, u, **{k: v for k, v in settings.items() if k != "check_dualgap"}
            )
        raw = getattr(self.solver, "_solver", None)
        self._raw = raw if raw is not None and hasattr(raw, "update_data_vec") and hasattr(raw, "solution") else None
        self._rho = float(settings.get("rho", RHO))
        status = getattr(osqp, "SolverStatus", None)
        self._solved = int(status.OSQP_SOLVED if status is not None else osqp.constant("OSQP_SOLVED"))

    def reset_rho(self) -> None:
        """Back to the initial step size (OSQP adapts it from solve to solve)."""
        raw = self._raw
        if raw is not None and hasattr(raw, "update_rho"):
            raw.update_rho(self._rho)
        else:
            self.solver.update_settings(rho=self._rho)

    def solve(
        self, q: FloatArray, l: FloatArray | None, u: FloatArray | None, x0: FloatArray, y0: FloatArray
    ) -> tuple[bool, FloatArray, FloatArray, int]:
        """``(solved, x, y, iterations)`` for the linear term ``q`` and bounds (``None``: unchanged)."""
        raw = self._raw
        if raw is not None:
            raw.update_data_vec(q=q, l=l, u=u)
            raw.warm_start(x0, y0)
            raw.solve()
            info = raw.info
            return (
                int(info.status_val) == self._solved,
                np.array(raw.solution.x),
                np.array(raw.solution.y),
                int(info.iter),
            )
        kwargs: dict[str, Any] = {"q": q}
        if l is not None:
            kwargs.update(l=l, u=u)
        self.solver.update(**kwargs)
        self.solver.warm_start(x=x0, y=y0)
        res = self.solver.solve(raise_error=False)
        return int(res.info.status_val) == self._solved, np.array(res.x), np.array(res.y), int(res.info.iter)


class MPCController:
    """Linear MPC with hard torque (and rate) bounds and the LQR terminal cost (module docstring).

    Attributes
    ----------
    horizon:
        ``N`` moves.
    K, P:
        The LQR gain and Riccati solution on the MPC's model (the terminal cost).
    estimator:
        ``"observation"`` (the state is read from the observation) or ``"kalman"``.
    lqg:
        The :class:`~agents.controllers.lqg.LQGController` whose filter gives the state (``"kalman"``).
    stats:
        Counts over all rows since construction or :meth:`reset_stats`: ``steps``, ``unconstrained``
        (the LQR plan was feasible), ``solved``, ``fallback`` (OSQP did not report solved: the clipped
        LQR action was applied), ``iterations`` (OSQP's, summed).
    """

    def __init__(
        self,
        A: FloatArray,
        B: FloatArray,
        K: FloatArray,
        P: FloatArray,
        Qd: FloatArray,
        Rd: FloatArray,
        config: EnvConfig,
        horizon: int,
        *,
        design_speed: float,
        lqg: LQGController | None = None,
        eps: float = 1e-5,
        max_iter: int = 1000,
        shortcut: bool = True,
    ) -> None:
        self.config = config
        self.horizon = N = integer("horizon", horizon, low=1, high=500)
        self.K, self.P = K, P
        self.lqg = lqg
        self.estimator = "kalman" if lqg is not None else "observation"
        self.design_speed = design_speed
        self.dt = config.dt
        self.actuated = config.actuated
        self.max_torque = mt = np.asarray(config.max_torque, dtype=float)
        self.shortcut = bool(shortcut)
        self._obs_dim = config.obs_dim
        self._p = config.n_channels
        nz, n = B.shape
        self._nz, self._n = nz, n
        rate = config.rate_limit
        self.rate_limit = None if rate is None else np.asarray(rate, dtype=float)
        # predictions: Z = Sx z0 + Su tau (Z = [z_1..z_N]); the LQR plan tau = Mz z0 along A - B K
        Sx = np.zeros((N * nz, nz))
        Su = np.zeros((N * nz, N * n))
        Mz = np.zeros((N * n, nz))
        power = np.eye(nz)
        closed = np.eye(nz)
        Acl = A - B @ K
        for k in range(N):
            Mz[k * n : (k + 1) * n] = -K @ closed
            closed = Acl @ closed
            power = A @ power
            Sx[k * nz : (k + 1) * nz] = power
            for j in range(k + 1):
                Su[k * nz : (k + 1) * nz, j * n : (j + 1) * n] = (
                    B if j == k else A @ Su[(k - 1) * nz : k * nz, j * n : (j + 1) * n]
                )
        Qbar = np.kron(np.eye(N), Qd)
        Qbar[(N - 1) * nz :, (N - 1) * nz :] = P
        D = np.diag(np.tile(mt, N))  # tau = D a
        Rbar = np.kron(np.eye(N), Rd)
        # the cost's Hessian in a, minus the part of z0 alone: J = a' Ha a + 2 a' Fa z0 + const
        Ha = D @ (Su.T @ Qbar @ Su + Rbar) @ D
        Ha = 0.5 * (Ha + Ha.T)
        self._F = 2.0 * D @ Su.T @ Qbar @ Sx
        self._Mz = Mz
        self._Mz_a = Mz / np.tile(mt, N)[:, None]
        self._K_T = np.ascontiguousarray(K.T)
        # the end of the horizon, for the warm start's last move: z_N = AN z0 + BN tau
        self._AN = Sx[(N - 1) * nz :]
        self._BN = Su[(N - 1) * nz :] @ D
        # constraints: |a| <= 1, and |tau_k - tau_{k-1}| <= r dt as rows of first differences
        rows = [sp.identity(N * n, format="csc")]
        lower = [-np.ones(N * n)]
        upper = [np.ones(N * n)]
        if self.rate_limit is not None:
            step = self.rate_limit * self.dt / mt  # in actions
            Diff = sp.identity(N * n, format="csc") - sp.eye(N * n, k=-n, format="csc")
            rows.append(Diff)
            lower.append(-np.tile(step, N))
            upper.append(np.tile(step, N))
            self._rate_step = step
        self._l = np.concatenate(lower)
        self._u = np.concatenate(upper)
        self._m = self._l.size
        settings = {
            "verbose": False,
            "eps_abs": real("eps", eps, low=0.0, low_open=True),
            "eps_rel": eps,
            "max_iter": integer("max_iter", max_iter, low=1),
            "polishing": False,
            "warm_starting": True,
            "check_termination": 5,
            "rho": RHO,
            "check_dualgap": False,
        }
        self._qp = _QP(sp.csc_matrix(np.triu(2.0 * Ha)), sp.vstack(rows, format="csc"), self._l, self._u, settings)
        self.stats = {"steps": 0, "unconstrained": 0, "solved": 0, "fallback": 0, "iterations": 0}
        self._rows = FilterRows(lqg.kalman) if lqg is not None else None
        self._x: FloatArray | None = None  # warm start per row (k, N n) and duals (k, m)
        self._y: FloatArray | None = None
        self._last: FloatArray | None = None  # last applied action per row (k, n)

    @classmethod
    def from_env(
        cls,
        env: Any,
        horizon: int = 20,
        *,
        flow_speed: float | None = None,
        estimator: str = "auto",
        force_noise: float = FORCE_NOISE,
        eps: float = 1e-5,
        max_iter: int = 1000,
        shortcut: bool = True,
    ) -> MPCController:
        """MPC on ``env``'s nominal model at its (or the given) flow speed.

        ``estimator``: ``"auto"`` reads the state from the observation when the env observes its whole
        state (as the LQR does) and uses the Kalman filter otherwise; ``"observation"``, ``"kalman"``
        force one. ``force_noise``: the filter's model-error allowance (:mod:`agents.controllers.lqg`).
        ``shortcut``: skip the QP when the LQR plan is feasible (exact; ``False`` solves every step).
        """
        config = env_config(env)
        choice("estimator", estimator, ESTIMATORS)
        model = design_model(env, flow_speed)
        observed = _state_observed(model)
        if estimator == "observation" and not observed:
            raise ControlDesignError(
                f"estimator='observation' needs the plant's whole state {list(model.state_names)} at the start of "
                f"the observation, which has {list(model.output_names)}: use estimator='kalman'"
            )
        if estimator == "kalman" or (estimator == "auto" and not observed):
            lqg = LQGController.from_env(env, flow_speed, force_noise=force_noise)
            am = lqg.model
            return cls(
                am.A,
                am.B,
                lqg.K,
                lqg.P,
                am.Q,
                am.R,
                config,
                horizon,
                design_speed=model.flow_speed,
                lqg=lqg,
                eps=eps,
                max_iter=max_iter,
                shortcut=shortcut,
            )
        try:
            design = design_dlqr(model)  # the observed state has no turbulence states: the LQR's own model
        except ControlDesignError as exc:
            raise ControlDesignError(
                f"{exc} (actuators {list(config.actuated)}, sensors {list(config.channel_names)})"
            ) from exc
        return cls(
            model.discrete.Ad,
            model.discrete.Bd,
            design.K,
            design.P,
            model.Q * model.dt,
            np.asarray(model.R, dtype=float) * model.dt,
            config,
            horizon,
            design_speed=model.flow_speed,
            eps=eps,
            max_iter=max_iter,
            shortcut=shortcut,
        )

    # --- the SB3 protocol -------------------------------------------------------------------------
    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions (float32): the first move of each row's QP; ``state`` returned unchanged."""
        Y, single = observation_rows(observation, self._obs_dim, self._p)
        k = Y.shape[0]
        starts = episode_starts(episode_start, k)
        if self._x is None or self._x.shape[0] != k:
            self._new_rows(k)
            starts = np.ones(k, dtype=bool)
        assert self._x is not None and self._y is not None and self._last is not None
        if starts.any():
            self._x[starts] = 0.0
            self._y[starts] = 0.0
            self._last[starts] = 0.0
            self._qp.reset_rho()
        if self._rows is not None:
            Z = self._rows.correct(Y, starts)
        else:
            Z = Y[:, : self._nz]
        action = np.empty((k, self._n), dtype=np.float32)
        for i in range(k):
            action[i] = self._step(i, Z[i])
        if self._rows is not None:
            self._rows.advance(applied_torque(action, self.max_torque))
        self._last = action.astype(np.float64)
        return (action[0] if single else action), state

    def applied(self, action: ArrayLike) -> None:
        """Tell the controller that the plant received ``action`` (normalized, one row per row of the last
        ``predict``) instead of the action that ``predict`` returned: its filter's prediction of the next
        state is made again with that torque, and the rate bound of the next move counts from it. For a
        controller that labels another controller's episodes (DAgger)."""
        if self._last is None:
            raise InvalidParameterError("applied() needs a predict() first")
        A = np.clip(np.asarray(action, dtype=float).reshape(self._last.shape), -1.0, 1.0)
        if self._rows is not None:
            self._rows.advance(applied_torque(A, self.max_torque))
        self._last = A

    def _new_rows(self, k: int) -> None:
        N, n = self.horizon, self._n
        self._x = np.zeros((k, N * n))
        self._y = np.zeros((k, self._m))
        self._last = np.zeros((k, n))
        if self._rows is not None:
            self._rows.reset()

    def _feasible(self, plan: FloatArray, last: FloatArray) -> bool:
        if np.abs(plan).max() > 1.0:
            return False
        if self.rate_limit is None:
            return True
        n = self._n
        moves = np.diff(np.concatenate([last, plan]).reshape(-1, n), axis=0)
        return bool(np.all(np.abs(moves) <= self._rate_step))

    def _step(self, i: int, z: FloatArray) -> np.ndarray:
        """The first move for row ``i`` from its state ``z`` (and its warm start and last command)."""
        assert self._x is not None and self._y is not None and self._last is not None
        st = self.stats
        st["steps"] += 1
        n = self._n
        torque = -(z @ self._K_T)
        lqr = np.clip(torque / self.max_torque, -1.0, 1.0)
        plan = self._Mz_a @ z  # the LQR plan in actions (entry 0 is -K z / max_torque)
        last = self._last[i]
        if self.shortcut and self._feasible(plan, last):
            st["unconstrained"] += 1
            self._shift(i, z, plan, np.zeros(self._m))
            return (torque / self.max_torque).astype(np.float32)
        l = u = None
        if self.rate_limit is not None:  # the first move's rate bound is relative to the last command
            N = self.horizon
            l, u = self._l.copy(), self._u.copy()
            l[N * n : N * n + n] += last
            u[N * n : N * n + n] += last
        ok, x, y, iters = self._qp.solve(self._F @ z, l, u, self._x[i], self._y[i])
        st["iterations"] += iters
        if not ok or not np.all(np.isfinite(x)):
            st["fallback"] += 1
            self._shift(i, z, plan, np.zeros(self._m))
            return lqr.astype(np.float32)
        st["solved"] += 1
        self._shift(i, z, x, y)
        return np.clip(x[:n], -1.0, 1.0).astype(np.float32)

    def _shift(self, i: int, z: FloatArray, plan: FloatArray, duals: FloatArray) -> None:
        """The warm start for row ``i``'s next step: the plan one move on, the LQR move at its end state."""
        assert self._x is not None and self._y is not None
        n, N = self._n, self.horizon
        zN = self._AN @ z + self._BN @ plan
        tail = np.clip(-(zN @ self._K_T) / self.max_torque, -1.0, 1.0)
        x = self._x[i]
        x[: (N - 1) * n] = plan[n:]
        x[(N - 1) * n :] = tail
        y = self._y[i]
        y[:] = 0.0
        for start in range(0, self._m, N * n):  # each block of N n rows (bounds, rates) shifts alike
            y[start : start + (N - 1) * n] = duals[start + n : start + N * n]

    def reset(self) -> None:
        """Forget every row's warm start, last command and filter state; OSQP's step size back to its start."""
        self._x = self._y = self._last = None
        self._qp.reset_rho()
        if self._rows is not None:
            self._rows.reset()

    def reset_stats(self) -> None:
        for key in self.stats:
            self.stats[key] = 0

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]

    @property
    def estimate(self) -> FloatArray | None:
        """The Kalman estimate of the last ``predict`` (``"kalman"`` only; see :class:`LQGController`)."""
        if self._rows is None or self._rows.posterior is None:
            return None
        post = self._rows.posterior
        return post[0].copy() if post.shape[0] == 1 else post.copy()

    def state_space(self) -> LinearFeedback:
        """The small-signal controller (no constraint active): the LQR's static gain, or the LQG's filter."""
        if self.lqg is not None:
            return self.lqg.state_space()
        from flutter_env.plant.kernel import Kernel

        model = Kernel(self.config).linear_model(self.design_speed)
        p, nz = model.C.shape[0], self._nz
        D = np.zeros((self._n, p))
        D[:, :nz] = -self.K
        return LinearFeedback(
            np.zeros((0, 0)),
            np.zeros((0, p)),
            np.zeros((self._n, 0)),
            D,
            self.dt,
            tuple(model.output_names),
            tuple(model.input_names),
        )
