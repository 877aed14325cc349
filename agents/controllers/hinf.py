r"""Output-feedback H-infinity control on the environment's own discrete model, weighted for parameter spreads.

The generalized plant is built on the env's nominal ``linear_model()`` (:class:`~flutter_env.plant.
linear.LinearModel`, discrete, the state ``z`` with the actuator, held and delay states), with the
exogenous inputs ``w = [d, n, f]`` and the regulated outputs ``e = [e_d, e_x, e_u]``:

.. math::

    z_{k+1} &= A z_k + B \tau_k + \kappa B_\Delta d_k + \sigma_f B f_k \\
    e_{d,k} &= C_\Delta z_k + D_\Delta \tau_k, \qquad e_{x,k} = \rho\, (Q\,dt)^{1/2} x_k,
    \qquad e_{u,k} = \rho\, (R\,dt)^{1/2} \tau_k \\
    y_k &= C z_k + \kappa D_{y\Delta} d_k + \operatorname{diag}(\sigma_n) n_k

*The weights, and why*

- **Parameter spreads** (``uncertainty``, default ``{"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}``,
  log-normal spreads as the env's ``uncertainty=`` keyword): for each parameter ``p_i`` the change of
  the model between the wings ``p_i e^{+s_i}`` and ``p_i e^{-s_i}`` (half of it, built by the env's own
  ``linear_model(u, params)``), ``[[dA, dB], [dC, 0]]_i``, is factored by its singular value
  decomposition (rank of the values above ``rank_tol``, default 1e-4, of the largest) into ``U_i V_i'``;
  stacking them gives
  ``[A + dA, B + dB; C + dC] = [A, B; C] + [B_D; D_yD] Delta [C_D, D_D]`` with
  ``Delta = diag(delta_i I)``, ``|delta_i| <= 1`` for a one-sigma wing (to first order). The channel
  ``d -> e_d`` is this uncertainty's loop: by the small-gain theorem the closed loop is stable for
  *every* ``Delta`` (even unstructured) with ``||Delta|| < 1 / ||T_{e_d d}||_inf``; ``kappa`` (``level``,
  default 1) scales the spreads (``kappa = 2``: two sigma). The channels are first-order in the spreads
  (their error is of the order of the squared spread, a few per cent), so directions below 1e-4 of the
  largest carry nothing the model knows; kept, their gains of 1e-3 make the problem too ill-conditioned
  for ``SB10AD`` (with a cut at 1e-6 no ``gamma``, even 1e6, is admissible on the actuator lag and on
  the quasi-steady lift; at 1e-4 the ideal track's ``gamma`` and uncertainty gain are unchanged to four
  digits, 0.3624 and 0.3234 at 3 u_f). Stiffness, damping and load-factor errors
  are generalized forces on the structure, and the accelerometers' rows move with the wing: both enter.
- **Performance**: the reward's own weights, ``(Q dt)^{1/2}`` on the structural state and
  ``(R dt)^{1/2}`` on the torque, times ``rho`` (``performance``, default 1): with ``d = 0`` and white
  ``n, f`` this is the LQG problem, with the worst case instead of the average.
- **Measurement noise** ``sigma_n``: ``noise_weight`` (default 10) times the env's ``obs_noise``. The
  H-infinity problem bounds the response to unit-energy inputs, while white sensor noise keeps
  feeding energy for the whole episode: weighted by its own standard deviation it is undercounted and
  the design turns out noise-sensitive (on the default accelerometers with ``obs_noise = 0.01`` at
  2 u_f, with ``gamma_factor`` 1.1, the episode cost falls from 0.30 at weight 1 to 0.13 at 10 and 0.12
  at 30, while the uncertainty channel's gain rises from 0.49 to 0.56 and 0.66; at the default
  ``gamma_factor`` 2: 0.096 at 10, 0.071 at 30 with the gain 0.70 and 0.94: 10 is the compromise). A channel
  without noise gets ``noise_floor`` (default 1e-3, nondimensional like the channel): the problem
  needs ``D21`` of full row rank, and no sensor can be trusted at every frequency anyway.
- **Force disturbance** ``sigma_f`` (``force_noise``, default 0.005, torque units, as the LQG filter's
  allowance): an unknown torque on the structure; it keeps every structural mode excited by ``w``
  (the rank condition of the problem) and stands for what the spreads' model leaves out.

*Synthesis*. python-control's ``hinfsyn`` is continuous-time (SLICOT ``SB10AD``). The discrete problem
is mapped to it exactly by the bilinear transform ``z = (1 + s T/2) / (1 - s T/2)``, which maps the unit
disk onto the left half plane and the unit circle onto the imaginary axis, so H-infinity norms and
stability are the same on both sides; the controller is mapped back with the inverse (Tustin,
``control.sample_system(..., "tustin")``). The result is the discrete controller for the env's
``dt``: no discretization error. ``SB10AD`` (the routine behind ``hinfsyn``) is called first by
bisection for the least ``gamma`` (``gamma_opt``), then for the suboptimal ``gamma = gamma_factor *
gamma_opt`` (default 2): near-optimal H-infinity controllers are fragile (controller poles far outside
the unit circle, closed-loop poles on it, small loop margins); on the default accelerometers with
``obs_noise = 0.01`` at 2 u_f, factor 1.1 gives the episode cost 0.13 and a disk margin of 0.08 at
``phi1``, factor 2 gives 0.096 and 0.27 (factor 3: 0.100 and 0.31); with the whole state observed the
factor hardly matters (cost 0.0157 to 0.0155). The achieved ``gamma`` is checked on the discrete loop
(``control.norm``).

The controller ``s_{k+1} = A_k s_k + B_k y_k``, ``tau_k = C_k s_k + D_k y_k`` reads the observation
before the action (``D_k`` acts at once); it keeps one state per observation row (``episode_start``,
``reset()``, as the LQG). Saturation is not part of the design: the clipped torque is applied, the
controller's state does not know it (no anti-windup).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike

from agents.controllers.base import env_config, episode_starts
from agents.controllers.lqg import FORCE_NOISE, observation_rows, restart_rows
from agents.controllers.lqr import design_model
from agents.controllers.margins import DEFAULT_UNCERTAINTY, LinearFeedback, closed_loop_matrix
from agents.types import ComplexArray, FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError, require
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.validate import real

__all__ = ["RANK_TOL", "HinfController", "HinfDesign", "bilinear_to_continuous", "uncertainty_channels"]

#: Singular values of a parameter's model change below this fraction of its largest are dropped (module docstring).
RANK_TOL = 1e-4


def bilinear_to_continuous(
    A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    r"""The continuous system with ``G_c(s) = G_d(z)`` at ``z = (1 + s dt/2) / (1 - s dt/2)`` (the w-plane).

    With ``alpha = 2 / dt`` and ``E = (A + I)^{-1}``: ``A_c = alpha (A - I) E``, ``B_c = sqrt(2 alpha) E B``,
    ``C_c = sqrt(2 alpha) C E``, ``D_c = D - C E B`` (``A`` must not have the eigenvalue -1).
    """
    n = A.shape[0]
    alpha = 2.0 / dt
    I = np.eye(n)
    try:
        E = np.linalg.inv(A + I)
    except np.linalg.LinAlgError:
        raise ControlDesignError("the discrete model has an eigenvalue at z = -1: no bilinear transform") from None
    return alpha * (A - I) @ E, math.sqrt(2 * alpha) * E @ B, math.sqrt(2 * alpha) * C @ E, D - C @ E @ B


def uncertainty_channels(
    kernel: Kernel, u: float, spreads: Mapping[str, Any], level: float = 1.0, rank_tol: float = RANK_TOL
) -> tuple[FloatArray, FloatArray, dict[str, int]]:
    """``(BD, CD, ranks)``: ``[[dA, dB], [dC, 0]] = BD Delta CD`` for the spreads (see the module docstring).

    ``BD`` is ((nz + p), r) (state rows, then channel rows), ``CD`` (r, (nz + n)) (state, then torque
    columns); ``ranks`` the rank kept per parameter: its singular values above ``rank_tol`` times the largest.
    """
    tol = real("rank_tol", rank_tol, low=0.0, low_open=True, high=1.0)
    cfg = kernel.cfg
    parsed = EnvConfig(uncertainty=dict(spreads)).uncertainty
    nominal = cfg.params
    Bs, Cs, ranks = [], [], {}
    for name, spread in parsed:
        v = getattr(nominal, name)
        if spread.kind == "lognormal":
            lo, hi = math.exp(-level * spread.scale), math.exp(level * spread.scale)
        else:
            mid = 0.5 * (spread.low + spread.high)
            half = 0.5 * level * (spread.high - spread.low)
            lo, hi = mid - half, mid + half
        try:
            up = kernel.linear_model(u, nominal.replace(**{name: v * hi}))
            down = kernel.linear_model(u, nominal.replace(**{name: v * lo}))
        except InvalidParameterError as exc:
            raise InvalidParameterError(f"uncertainty[{name!r}] at level {level:g} gives no valid wing: {exc}") from exc
        p, n = up.C.shape[0], up.discrete.Bd.shape[1]
        dM = 0.5 * np.block(
            [[up.discrete.Ad - down.discrete.Ad, up.discrete.Bd - down.discrete.Bd], [up.C - down.C, np.zeros((p, n))]]
        )
        U, s, Vt = np.linalg.svd(dM)
        if s[0] == 0.0:
            ranks[name] = 0
            continue
        r = int(np.sum(s > tol * s[0]))
        root = np.sqrt(s[:r])
        Bs.append(U[:, :r] * root)
        Cs.append(root[:, None] * Vt[:r])
        ranks[name] = r
    if not Bs:
        raise InvalidParameterError(f"the uncertainty {dict(spreads)} does not change the model")
    return np.hstack(Bs), np.vstack(Cs), ranks


@dataclass(frozen=True)
class HinfDesign:
    """The result of :meth:`HinfController.design`.

    Attributes
    ----------
    feedback:
        The discrete controller (channels -> torques).
    gamma, gamma_opt:
        The achieved closed-loop H-infinity norm of the weighted problem (checked on the discrete loop)
        and the least one ``SB10AD``'s bisection found.
    robust_gain:
        ``||T_{e_d d}||_inf`` of the uncertainty channel alone: the loop is stable for every
        ``||Delta|| < 1 / robust_gain`` (``level``-sigma spreads scaled by ``Delta``).
    closed_loop_eigenvalues:
        Of the nominal sampled loop.
    weights:
        The weights used (``level``, ``performance``, ``noise``, ``force_noise``, ``gamma_factor``, ranks).
    """

    feedback: LinearFeedback
    gamma: float
    gamma_opt: float
    robust_gain: float
    closed_loop_eigenvalues: ComplexArray
    weights: dict[str, Any]


class HinfController:
    """H-infinity output feedback on the env's own model (module docstring); SB3 predictor protocol.

    Attributes
    ----------
    design:
        The :class:`HinfDesign` (``gamma``, ``gamma_opt``, ``robust_gain``, weights).
    gamma:
        The achieved H-infinity norm of the weighted closed loop.
    Ak, Bk, Ck, Dk:
        The discrete controller ``s+ = Ak s + Bk y``, ``tau = Ck s + Dk y``.
    closed_loop_eigenvalues, design_speed, config:
        Of the nominal loop at the design speed, and the env.
    """

    def __init__(self, design: HinfDesign, config: EnvConfig, design_speed: float) -> None:
        self.design = design
        fb = design.feedback
        self.Ak, self.Bk, self.Ck, self.Dk = fb.A, fb.B, fb.C, fb.D
        self.gamma = design.gamma
        self.closed_loop_eigenvalues = design.closed_loop_eigenvalues
        self.config = config
        self.design_speed = design_speed
        self.dt = config.dt
        self.actuated = config.actuated
        self.max_torque = np.asarray(config.max_torque, dtype=float)
        self._obs_dim = config.obs_dim
        self._p = config.n_channels
        self._A_T, self._B_T = np.ascontiguousarray(fb.A.T), np.ascontiguousarray(fb.B.T)
        self._C_T, self._D_T = np.ascontiguousarray(fb.C.T), np.ascontiguousarray(fb.D.T)
        self._s: FloatArray | None = None
        self._single = False

    @classmethod
    def from_env(
        cls,
        env: Any,
        flow_speed: float | None = None,
        *,
        uncertainty: Mapping[str, Any] | None = None,
        level: float = 1.0,
        performance: float = 1.0,
        noise_weight: float = 10.0,
        noise_floor: float = 1e-3,
        force_noise: float = FORCE_NOISE,
        gamma_factor: float = 2.0,
        rank_tol: float = RANK_TOL,
    ) -> HinfController:
        """Design on ``env``'s nominal model at its (or the given) flow speed with the weights of the module
        docstring (``uncertainty`` default :data:`~agents.controllers.margins.DEFAULT_UNCERTAINTY`)."""
        config = env_config(env)
        model = design_model(env, flow_speed)
        kernel = Kernel(config)
        design = cls.design(
            model,
            kernel,
            uncertainty=DEFAULT_UNCERTAINTY if uncertainty is None else uncertainty,
            level=level,
            performance=performance,
            noise_weight=noise_weight,
            noise_floor=noise_floor,
            force_noise=force_noise,
            gamma_factor=gamma_factor,
            rank_tol=rank_tol,
        )
        return cls(design, config, model.flow_speed)

    @staticmethod
    def design(
        model: LinearModel,
        kernel: Kernel,
        *,
        uncertainty: Mapping[str, Any],
        level: float = 1.0,
        performance: float = 1.0,
        noise_weight: float = 10.0,
        noise_floor: float = 1e-3,
        force_noise: float = FORCE_NOISE,
        gamma_factor: float = 2.0,
        rank_tol: float = RANK_TOL,
    ) -> HinfDesign:
        """The synthesis of the module docstring on ``model`` (``kernel`` builds the perturbed wings)."""
        require("slycot", "control")
        from slycot import sb10ad

        kappa = real("level", level, low=0.0)
        rho = real("performance", performance, low=0.0, low_open=True)
        nweight = real("noise_weight", noise_weight, low=0.0, low_open=True)
        floor = real("noise_floor", noise_floor, low=0.0, low_open=True)
        sf = real("force_noise", force_noise, low=0.0)
        factor = real("gamma_factor", gamma_factor, low=1.0, low_open=True, high=10.0)
        u, dt = model.flow_speed, model.dt
        A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
        nz, n = B.shape
        p = C.shape[0]
        sensors = list(model.output_names)
        if kappa > 0:
            BD, CD, ranks = uncertainty_channels(kernel, u, uncertainty, kappa, rank_tol)
        else:
            BD, CD, ranks = np.zeros((nz + p, 0)), np.zeros((0, nz + n)), {}
        nd = BD.shape[1]
        Qh = np.zeros((8, nz))
        w, V = np.linalg.eigh(np.asarray(model.Q, dtype=float)[:8, :8] * dt)
        Qh[:, :8] = np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T
        w, V = np.linalg.eigh(np.asarray(model.R, dtype=float) * dt)
        Rh = np.sqrt(w)[:, None] * V.T
        sigma = np.asarray(model.noise_std, dtype=float)
        noise = np.where(sigma > 0, nweight * sigma, floor)
        # w = [d (nd), n (p), f (n)], e = [e_d (nd), e_x (8), e_u (n)]
        B1 = np.hstack([BD[:nz], np.zeros((nz, p)), sf * B])
        D21 = np.hstack([BD[nz:], np.diag(noise), np.zeros((p, n))])
        C1 = np.vstack([CD[:, :nz], rho * Qh, np.zeros((n, nz))])
        D12 = np.vstack([CD[:, nz:], np.zeros((8, n)), rho * Rh])
        nw, ne = B1.shape[1], C1.shape[0]
        Bf = np.hstack([B1, B])
        Cf = np.vstack([C1, C])
        Df = np.block([[np.zeros((ne, nw)), D12], [D21, np.zeros((p, n))]])
        Ac, Bc, Cc, Dc = bilinear_to_continuous(A, Bf, Cf, Df, dt)
        where = f"at u = {u:g} for the sensors {sensors} and the actuators {list(model.actuated)}"
        try:
            gamma_opt = float(sb10ad(nz, nw + n, ne + p, n, p, 1e6, Ac, Bc, Cc, Dc, job=1, gtol=1e-4)[0])
            out = sb10ad(nz, nw + n, ne + p, n, p, factor * gamma_opt, Ac, Bc, Cc, Dc, job=4)
        except Exception as exc:  # slycot's errors say which condition of the problem fails
            raise ControlDesignError(
                f"the H-infinity synthesis has no solution {where}: "
                f"{str(exc).strip().splitlines()[0] if str(exc).strip() else exc}"
            ) from exc
        Kc = control.ss(out[1], out[2], out[3], out[4])
        Kd = control.sample_system(Kc, dt, method="tustin")
        fb = LinearFeedback(
            np.asarray(Kd.A, dtype=float),
            np.asarray(Kd.B, dtype=float),
            np.asarray(Kd.C, dtype=float),
            np.asarray(Kd.D, dtype=float),
            dt,
            tuple(sensors),
            tuple(model.input_names),
        )
        Acl = closed_loop_matrix(model, fb)
        ev = np.linalg.eigvals(Acl)
        if np.abs(ev).max() >= 1.0:
            raise ControlDesignError(
                f"the H-infinity controller does not stabilize the nominal model {where} "
                f"(closed-loop |z| = {np.abs(ev).max():.6f})"
            )
        # the discrete weighted loop, from w to e: gamma, and the uncertainty channel alone
        ns = fb.n_states
        Bw = np.vstack([B1 + B @ fb.D @ D21, fb.B @ D21])
        Ce = np.hstack([C1 + D12 @ fb.D @ C, D12 @ fb.C])
        De = D12 @ fb.D @ D21
        T = control.ss(Acl, Bw, Ce, De, dt)
        gamma = float(control.norm(T, p="inf"))
        robust = float(control.norm(control.ss(Acl, Bw[:, :nd], Ce[:nd], De[:nd, :nd], dt), p="inf")) if nd else 0.0
        weights = {
            "uncertainty": dict(uncertainty),
            "level": kappa,
            "performance": rho,
            "noise_weight": nweight,
            "noise": noise.tolist(),
            "force_noise": sf,
            "gamma_factor": factor,
            "rank_tol": rank_tol,
            "ranks": ranks,
            "controller_states": ns,
        }
        return HinfDesign(fb, gamma, gamma_opt, robust, ev.astype(complex), weights)

    # --- the SB3 protocol -------------------------------------------------------------------------
    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Normalized actions ``clip((Ck s + Dk y) / max_torque, -1, 1)`` (float32); ``state`` unchanged."""
        Y, single = observation_rows(observation, self._obs_dim, self._p)
        k = Y.shape[0]
        s = self._s = restart_rows(self._s, k, self.Ak.shape[0], episode_starts(episode_start, k))
        torque = s @ self._C_T + Y @ self._D_T
        self._s = s @ self._A_T + Y @ self._B_T
        bad = ~np.all(np.isfinite(self._s), axis=1) | ~np.all(np.isfinite(torque), axis=1)
        if bad.any():  # a row whose loop is broken (a failed wing, saturation): restart it rather than overflow
            self._s[bad] = 0.0
            torque[bad] = 0.0
        action = np.clip(torque / self.max_torque, -1.0, 1.0).astype(np.float32)
        self._single = single
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Every row's controller state back to 0."""
        self._s = None

    def __call__(self, observation: ArrayLike) -> np.ndarray:
        return self.predict(observation)[0]

    def state_space(self) -> LinearFeedback:
        return self.design.feedback
