"""Robustness of a linear controller with the env's plant: margins, closed-loop flutter speed, stability probability.

Any output-feedback controller of :mod:`agents.controllers` is a discrete state space from the
channels ``y`` to the torques (:func:`linear_feedback`, a :class:`LinearFeedback`), and
:func:`closed_loop_matrix` its sampled loop with a plant. On that loop:

- :func:`loop_margins`: gain, phase and disk margins with the loop broken at each actuator
  (python-control's ``stability_margins`` and ``disk_margins``);
- :func:`closed_loop_boundary`: the closed-loop flutter (or divergence) speed of the family
  plant(u) x controller (the env's model at each speed with the controller's fixed state space,
  grid + bisection);
- :func:`stability_probability`: the share of drawn wings whose sampled loop is stable, drawn
  until its 95 % interval is as narrow as asked (batched eigenvalues);
- :func:`margins`: the three at once (``flutter-env lqr|lqg|mpc|hinf``).

This is the one home of the analysis (the controllers' command-line handlers use it; the
simulation-based boundaries are in :mod:`agents.closed_loop`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from agents.controllers.base import StateFeedback
from agents.controllers.lqr import ScheduledLQRController, design_model
from agents.types import FloatArray
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.plant.config import EnvConfig
from flutter_env.plant.kernel import Kernel
from flutter_env.plant.linear import LinearModel
from flutter_env.uncertainty import CANDIDATES, draw_params
from flutter_env.validate import integer, real

__all__ = [
    "DEFAULT_UNCERTAINTY",
    "TOLERANCE",
    "Boundary",
    "LinearFeedback",
    "LoopMargins",
    "MarginsReport",
    "StabilityProbability",
    "closed_loop_boundary",
    "closed_loop_matrix",
    "linear_feedback",
    "loop_margins",
    "margins",
    "stability_probability",
    "static_feedback",
    "wilson_interval",
]

#: The default parameter spreads of the robustness analyses (log-normal spreads, see ``uncertainty=``).
DEFAULT_UNCERTAINTY: Mapping[str, float] = {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}


@dataclass(frozen=True)
class LinearFeedback:
    """A linear controller from the plant's channels ``y`` (p) to the torques (n): ``s+ = A s + B y``,
    ``tau = C s + D y`` (discrete, ``dt``; a static gain has no state)."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    dt: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def to_control(self) -> Any:
        """A discrete ``control.StateSpace``."""
        return control.ss(self.A, self.B, self.C, self.D, self.dt, inputs=list(self.inputs), outputs=list(self.outputs))


def static_feedback(K: FloatArray, model: LinearModel) -> LinearFeedback:
    """``tau = -K z`` read from the first ``nz`` channels (the state feedback of :class:`StateFeedback`)."""
    p, n, nz = model.C.shape[0], K.shape[0], K.shape[1]
    D = np.zeros((n, p))
    D[:, :nz] = -K
    return LinearFeedback(
        np.zeros((0, 0)),
        np.zeros((0, p)),
        np.zeros((n, 0)),
        D,
        model.dt,
        tuple(model.output_names),
        tuple(model.input_names),
    )


def linear_feedback(controller: Any, flow_speed: float | None = None) -> LinearFeedback:
    """The linear controller of ``controller`` (at ``flow_speed`` for a scheduled gain).

    LQR (fixed or scheduled): ``tau = -K(u) z`` on the observed state (with actuator states computed from
    the commands, :class:`~agents.controllers.base.ActuatorStates`, their linear rows are the controller's
    state); LQG, H-infinity and MPC:
    their ``state_space()`` (for MPC the unconstrained loop, which is the LQR's or the LQG's).
    """
    if hasattr(controller, "state_space"):
        return controller.state_space()
    if isinstance(controller, StateFeedback):
        config = controller.config
        if isinstance(controller, ScheduledLQRController):
            if flow_speed is None:
                raise InvalidParameterError("a scheduled gain needs the flow speed")
            K = controller.gain(float(flow_speed))
            u = float(flow_speed)
        else:
            K = controller.gain()
            u = float(getattr(controller, "design_speed", config.flow_speed[0]))
        model = Kernel(config).linear_model(u)
        if controller.actuator is None:
            return static_feedback(K, model)
        # z = [x, s], the actuator states s computed from the commands: s+ = A_s s + B_s tau, tau = -Kx x - Ks s
        A_s, B_s = controller.actuator.linear()
        p, n = model.C.shape[0], K.shape[0]
        Kx, Ks = K[:, :8], K[:, 8:]
        By = np.zeros((A_s.shape[0], p))
        By[:, :8] = -B_s @ Kx
        D = np.zeros((n, p))
        D[:, :8] = -Kx
        return LinearFeedback(A_s - B_s @ Ks, By, -Ks, D, model.dt, tuple(model.output_names), tuple(model.input_names))
    raise InvalidParameterError(
        f"controller must be a linear controller of agents.controllers (LQR, scheduled "
        f"LQR, LQG, H-infinity, MPC), got {type(controller).__name__}"
    )


def closed_loop_matrix(model: LinearModel, fb: LinearFeedback) -> FloatArray:
    """``[[A + B D C, B Cc], [Bc C, Ac]]``: the sampled loop of the plant ``model`` with ``fb``
    (the state ``[z; s]``; ``D = 0`` in the plant, so the loop is well posed)."""
    A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
    if fb.D.shape != (B.shape[1], C.shape[0]):
        raise InvalidParameterError(
            f"the controller maps {fb.D.shape[1]} channels to {fb.D.shape[0]} torques, "
            f"the plant has {C.shape[0]} channels and {B.shape[1]} torques"
        )
    top = np.hstack([A + B @ fb.D @ C, B @ fb.C])
    bottom = np.hstack([fb.B @ C, fb.A])
    return np.vstack([top, bottom])


def _controller_family(controller: Any) -> tuple[Callable[[float], LinearFeedback], float, EnvConfig]:
    """``(u -> feedback at u, design speed, config)``: a fixed controller, or a scheduled gain's K(u)."""
    config = controller.config
    if isinstance(controller, ScheduledLQRController):
        return (lambda u: linear_feedback(controller, u)), float(controller.speeds[0]), config
    fb = linear_feedback(controller)
    speed = getattr(controller, "design_speed", None)
    return (lambda u: fb), float(config.flow_speed[0] if speed is None else speed), config


def _spectral_radius(model: LinearModel, fb: LinearFeedback) -> tuple[float, complex]:
    ev = np.linalg.eigvals(closed_loop_matrix(model, fb))
    i = int(np.argmax(np.abs(ev)))
    return float(abs(ev[i])), complex(ev[i])


@dataclass(frozen=True)
class Boundary:
    """The first closed-loop instability above the design speed (:func:`closed_loop_boundary`).

    Attributes
    ----------
    flow_speed:
        The speed at which an eigenvalue of the sampled loop reaches the unit circle (``None``: stable up to
        ``u_max``); ``design_speed`` itself if the loop is unstable there.
    kind:
        ``"flutter"`` (a complex pair leaves), ``"divergence"`` (a real eigenvalue through +1),
        ``"sampling"`` (through -1) or ``None``.
    eigenvalue:
        The eigenvalue on the circle at ``flow_speed``.
    tolerance:
        Width of the final bracket: the true crossing lies within ``[flow_speed - tolerance, flow_speed]``
        unless the loop is unstable in a band narrower than the grid step (see the function).
    """

    flow_speed: float | None
    kind: str | None
    eigenvalue: complex | None
    design_speed: float
    u_max: float
    tolerance: float
    open_loop_flutter_speed: float | None

    @property
    def ratio(self) -> float | None:
        """``flow_speed / u_f``."""
        if self.flow_speed is None or not self.open_loop_flutter_speed:
            return None
        return self.flow_speed / self.open_loop_flutter_speed

    def to_dict(self) -> dict[str, Any]:
        ev = self.eigenvalue
        return {
            "flow_speed": self.flow_speed,
            "kind": self.kind,
            "eigenvalue": None if ev is None else [ev.real, ev.imag],
            "design_speed": self.design_speed,
            "u_max": self.u_max,
            "tolerance": self.tolerance,
            "open_loop_flutter_speed": self.open_loop_flutter_speed,
            "ratio": self.ratio,
        }


def closed_loop_boundary(
    controller: Any,
    *,
    u_max: float = 5.0,
    n_grid: int = 200,
    rtol: float = 1e-7,
    u_min: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> Boundary:
    """First speed above the design speed where the sampled loop of the nominal plant and ``controller`` loses
    stability (its closed-loop flutter, or divergence, speed).

    At each speed ``u`` the plant is the env's own model ``linear_model(u)`` and the controller its fixed
    state space (a scheduled LQR its ``K(u)``). The spectral radius of :func:`closed_loop_matrix` is
    evaluated on ``n_grid`` evenly spaced speeds from the design speed (or ``u_min``) to ``u_max``; the
    first interval where it reaches 1 is bisected to a width of ``rtol * max(u, 1)``. Accuracy: the
    reported speed is at most that width above the crossing; an unstable band narrower than the grid
    step ``(u_max - u_min) / (n_grid - 1)`` can be missed. ``progress`` is called with a line after each speed.
    """
    family, design, config = _controller_family(controller)
    lo = design if u_min is None else real("u_min", u_min, low=0.0)
    u_max = real("u_max", u_max, low=lo, low_open=True)
    n_grid = integer("n_grid", n_grid, low=2)
    kernel = Kernel(config)
    from flutter_env.analysis import flutter_speed

    u_f = flutter_speed(config.params, u_max=max(u_max, 1.0))

    def radius(u: float) -> tuple[float, complex]:
        out = _spectral_radius(kernel.linear_model(u), family(u))
        if progress is not None:
            progress(f"closed-loop boundary: spectral radius {out[0]:.6f} at u = {u:.6g}")
        return out

    grid = np.linspace(lo, u_max, n_grid)
    prev = float(grid[0])
    r, ev = radius(prev)
    if r >= 1.0:
        return Boundary(prev, _kind(ev), ev, design, u_max, 0.0, u_f)
    for u in grid[1:]:
        r, ev = radius(float(u))
        if r >= 1.0:
            a, b = prev, float(u)
            while b - a > rtol * max(b, 1.0):
                mid = 0.5 * (a + b)
                rm, em = radius(mid)
                if rm >= 1.0:
                    b, ev = mid, em
                else:
                    a = mid
            return Boundary(b, _kind(ev), ev, design, u_max, b - a, u_f)
        prev = float(u)
    return Boundary(None, None, None, design, u_max, float(grid[1] - grid[0]), u_f)


def _kind(ev: complex) -> str:
    if abs(ev.imag) > 1e-6 * max(1.0, abs(ev)):
        return "flutter"
    return "divergence" if ev.real > 0 else "sampling"


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins with the loop broken at each actuator (the others closed), and disk margins.

    Per actuator (lists in the order of ``actuated``):

    - ``gain_margin_lower``, ``gain_margin_upper``: the loop stays stable for gains ``k`` in between
      (factors on that actuator; ``0`` and ``inf`` when there is no bound), ``gain_margin_db`` the smaller
      distance to them in dB;
    - ``phase_margin``: the least phase (deg, either sign) at that actuator that destabilizes the loop
      (``inf`` if the loop gain never reaches 1); ``gain_crossover``, ``phase_crossover`` the frequencies
      (rad per unit time) where those bounds are reached;
    - ``disk_margin``: the balanced disk margin ``alpha = 1 / max_w |S - T| / 2`` (``S = 1/(1 + L)``), with
      its gain range ``disk_gain_margin`` ``(1 + alpha/2) / (1 - alpha/2)`` (``1 / that`` below) and phase
      ``disk_phase_margin`` ``2 atan(alpha / 2)`` (deg): simultaneous gain and phase changes within the disk
      keep the loop stable.

    ``mimo_disk_margin`` etc.: the balanced disk margin for simultaneous, independent perturbations at every
    actuator (python-control's ``disk_margins`` of the input loop matrix, a mu bound by SLICOT ``AB13MD``).
    """

    actuated: tuple[str, ...]
    gain_margin_lower: list[float]
    gain_margin_upper: list[float]
    gain_margin_db: list[float]
    phase_margin: list[float]
    gain_crossover: list[float]
    phase_crossover: list[float]
    disk_margin: list[float]
    disk_gain_margin: list[float]
    disk_phase_margin: list[float]
    mimo_disk_margin: float | None
    mimo_disk_gain_margin: float | None
    mimo_disk_phase_margin: float | None

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _disk(alpha: float) -> tuple[float, float]:
    """Gain (upper factor) and phase (deg) of a balanced disk margin ``alpha``."""
    gain = math.inf if alpha >= 2.0 else (1.0 + alpha / 2.0) / (1.0 - alpha / 2.0)
    return gain, math.degrees(2.0 * math.atan(alpha / 2.0))


def _input_loop(
    A: FloatArray, B: FloatArray, C: FloatArray, fb: LinearFeedback, i: int | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(AL, BL, CL)`` of ``L = -(controller output) / (injected input)``: at actuator ``i`` with the others
    closed, or (``i=None``) at every actuator at once."""
    n, ns, nz = B.shape[1], fb.n_states, A.shape[0]
    if i is None:
        AL = np.block([[A, np.zeros((nz, ns))], [fb.B @ C, fb.A]])
        return AL, np.vstack([B, np.zeros((ns, n))]), -np.hstack([fb.D @ C, fb.C])
    E = np.eye(n)
    E[i, i] = 0.0
    AL = np.block([[A + B @ E @ fb.D @ C, B @ E @ fb.C], [fb.B @ C, fb.A]])
    BL = np.vstack([B[:, i : i + 1], np.zeros((ns, 1))])
    return AL, BL, -np.hstack([fb.D[i : i + 1] @ C, fb.C[i : i + 1]])


def loop_margins(
    controller: Any,
    model: LinearModel | None = None,
    *,
    n_freq: int = 1500,
    progress: Callable[[str], None] | None = None,
) -> LoopMargins:
    """Margins of ``controller`` on ``model`` (default: its env's nominal model at the design speed).

    Loop ``i``: inject ``v`` at actuator ``i`` (its controller output cut), the other actuators driven by
    the controller; ``L_i = -(controller output i) / v``, so that the real loop is the negative feedback
    of ``L_i`` (python-control's convention). The classical margins come from python-control's
    ``stability_margins`` on the frequency response (``n_freq`` frequencies log-spaced from 1e-4 to the
    Nyquist frequency ``pi / dt``): with the nominal loop stable, a gain ``k`` destabilizes first where
    ``k L`` passes through -1 (a phase crossover) and a phase ``phi`` where ``e^{j phi} L`` does (a gain
    crossover), whether or not ``L_i`` itself is stable; the bounds nearest to ``k = 1``, ``phi = 0`` are
    the margins. The disk margins use the same response (single loops) and python-control's
    ``disk_margins`` on 160 frequencies refined around its minimum (all loops at once). ``progress`` is called
    with a line before each loop.
    """
    _, design, config = _controller_family(controller)
    fb = linear_feedback(controller, design)
    if model is None:
        model = Kernel(config).linear_model(design)
    A, B, C = model.discrete.Ad, model.discrete.Bd, model.C
    if np.abs(np.linalg.eigvals(closed_loop_matrix(model, fb))).max() >= 1.0:
        raise ControlDesignError(
            f"the loop of {type(controller).__name__} and the plant at u = {model.flow_speed:g} is unstable: no margins"
        )
    n, dt = B.shape[1], model.dt
    omega = np.logspace(-4, math.log10(0.999 * math.pi / dt), integer("n_freq", n_freq, low=10))
    out: dict[str, list[float]] = {k: [] for k in ("lo", "hi", "db", "pm", "wgc", "wpc", "dm", "dgm", "dpm")}
    import warnings

    for i in range(n):
        if progress is not None:
            progress(f"loop margins: the loop broken at {config.actuated[i]}")
        L = control.ss(*_input_loop(A, B, C, fb, i), np.zeros((1, 1)), dt)
        F = control.frd(L, omega)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # python-control warns about crossings it cannot refine
            gm, pm, _, wpc, wgc, _ = control.stability_margins(F, returnall=True, method="frd")
        gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (gm, pm, wpc, wgc))
        below, above = gm[gm < 1.0], gm[gm > 1.0]
        lo = float(below.max()) if below.size else 0.0
        hi = float(above.min()) if above.size else math.inf
        out["lo"].append(lo)
        out["hi"].append(hi)
        out["db"].append(
            min(20 * math.log10(hi) if math.isfinite(hi) else math.inf, -20 * math.log10(lo) if lo > 0 else math.inf)
        )
        j = int(np.argmin(np.abs(pm))) if pm.size else -1
        out["pm"].append(float(abs(pm[j])) if j >= 0 else math.inf)
        out["wgc"].append(float(wgc[j]) if j >= 0 else math.nan)
        k = int(np.argmin(np.abs(np.log(gm)))) if gm.size else -1
        out["wpc"].append(float(wpc[k]) if k >= 0 else math.nan)
        resp = np.asarray(getattr(F, "frdata", None) if hasattr(F, "frdata") else F.fresp).reshape(-1)
        alpha = 1.0 / float(np.max(np.abs((1.0 - resp) / (2.0 * (1.0 + resp)))))
        dg, dp = _disk(alpha)
        out["dm"].append(alpha)
        out["dgm"].append(dg)
        out["dpm"].append(dp)
    mimo: tuple[float | None, float | None, float | None] = (None, None, None)
    if progress is not None:
        progress("loop margins: all actuators at once (disk margin)")
    try:
        Lm = control.ss(*_input_loop(A, B, C, fb, None), np.zeros((n, n)), dt)
        coarse = np.logspace(-3, math.log10(0.999 * math.pi / dt), 120)
        dms = np.asarray(control.disk_margins(Lm, coarse, returnall=True)[0], dtype=float)
        j = int(np.argmin(dms))
        fine = np.linspace(coarse[max(j - 1, 0)], coarse[min(j + 1, coarse.size - 1)], 40)
        alpha = float(min(dms.min(), np.min(control.disk_margins(Lm, fine, returnall=True)[0])))
        dg, dp = _disk(alpha)
        mimo = (alpha, dg, dp)
    except Exception:  # the MIMO disk margin needs slycot's mu analysis: None without it
        pass
    return LoopMargins(
        tuple(config.actuated),
        out["lo"],
        out["hi"],
        out["db"],
        out["pm"],
        out["wgc"],
        out["wpc"],
        out["dm"],
        out["dgm"],
        out["dpm"],
        *mimo,
    )


#: Default 95 % interval half-width at which :func:`stability_probability` stops drawing wings.
TOLERANCE = 0.02
#: Wings per batch of :func:`stability_probability` (one batched eigenvalue call, one progress report).
BATCH = 50
_Z95 = 1.959963984540054


def wilson_interval(stable: int, draws: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) of a share ``stable / draws``."""
    if draws < 1:
        return 0.0, 1.0
    p = stable / draws
    denom = 1.0 + z * z / draws
    centre = (p + z * z / (2 * draws)) / denom
    half = z * math.sqrt(p * (1.0 - p) / draws + z * z / (4 * draws * draws)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class StabilityProbability:
    """Share of drawn wings whose sampled loop with the controller is stable (:func:`stability_probability`).

    ``draws`` wings were evaluated (at most ``max_draws``; fewer once the 95 % Wilson interval
    ``interval`` was within ``tolerance`` of its centre).
    """

    share: float
    stable: int
    draws: int
    standard_error: float
    flow_speed: float
    uncertainty: dict[str, Any]
    seed: int
    max_draws: int = 0
    tolerance: float = 0.0
    interval: tuple[float, float] = (0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out["interval"] = list(self.interval)
        return out


def stability_probability(
    controller: Any,
    *,
    uncertainty: Mapping[str, Any] | None = None,
    draws: int = 1000,
    seed: int = 0,
    flow_speed: float | None = None,
    tolerance: float = TOLERANCE,
    progress: Callable[[int, int, int], None] | None = None,
) -> StabilityProbability:
    """Share of wings drawn with ``uncertainty`` (default :data:`DEFAULT_UNCERTAINTY`) whose sampled loop with
    ``controller`` is stable at ``flow_speed`` (default: the design speed).

    The wings come from :func:`~flutter_env.uncertainty.draw_params` (the env's own draws, redraws of
    invalid wings included) with uniforms from ``numpy.random.default_rng(seed)`` (``draws`` rows, drawn at
    once: the first ``n`` wings are the same whatever the stopping point); each plant is the env's
    ``linear_model(u, params)`` (the sensors move with the wing), the controller its fixed design.

    Sequential: the wings are evaluated in batches of :data:`BATCH` (one batched eigenvalue call each), and
    drawing stops after a batch once the 95 % Wilson interval of the share is within ``tolerance`` of its
    centre (at least ``min(draws, 100)`` wings; ``tolerance=0``: all ``draws``). A share of 1 stops at 100
    wings (interval ``[0.963, 1]``), a share of 0.95 near 460, one of 0.5 runs all ``draws``. A large plant
    (an actuator delay of 50 steps gives a loop of ~400 states, ~0.3 s an eigenvalue problem) thus costs what
    the accuracy needs. ``progress(done, draws, stable)`` is called after every batch.
    ``standard_error`` is ``sqrt(share (1 - share) / n)`` over the ``n`` wings evaluated.
    """
    family, design, config = _controller_family(controller)
    spreads_in = dict(DEFAULT_UNCERTAINTY if uncertainty is None else uncertainty)
    spreads = EnvConfig(uncertainty=spreads_in).uncertainty
    if not spreads:
        raise InvalidParameterError("uncertainty must name at least one parameter spread")
    draws = integer("draws", draws, low=1)
    tolerance = real("tolerance", tolerance, low=0.0, high=0.5)
    u = design if flow_speed is None else real("flow_speed", flow_speed, low=0.0)
    rng = np.random.default_rng(seed)
    uniforms = rng.random((draws, CANDIDATES * len(spreads)))
    kernel = Kernel(config)
    fb = family(u)
    stable = done = 0
    least = min(draws, 100)
    while done < draws:
        rows = uniforms[done : min(done + BATCH, draws)]
        wings = draw_params(config.params, spreads, rows)
        loops = np.stack([closed_loop_matrix(kernel.linear_model(u, params), fb) for params in wings])
        stable += int((np.abs(np.linalg.eigvals(loops)).max(axis=1) < 1.0).sum())
        done += len(wings)
        if progress is not None:
            progress(done, draws, stable)
        if tolerance > 0 and done >= least:
            lo, hi = wilson_interval(stable, done)
            if (hi - lo) / 2 <= tolerance:
                break
    share = stable / done
    return StabilityProbability(
        share,
        stable,
        done,
        math.sqrt(share * (1.0 - share) / done),
        u,
        {name: s.to_config() for name, s in spreads},
        int(seed),
        draws,
        tolerance,
        wilson_interval(stable, done),
    )


@dataclass(frozen=True)
class MarginsReport:
    """:func:`margins`: loop margins at each actuator, the closed-loop flutter speed, the stability probability."""

    controller: str
    design_speed: float
    loop: LoopMargins
    boundary: Boundary
    stability: StabilityProbability | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "design_speed": self.design_speed,
            "margins": self.loop.to_dict(),
            "closed_loop_boundary": self.boundary.to_dict(),
            "stability_probability": None if self.stability is None else self.stability.to_dict(),
        }


def margins(
    controller: Any,
    env: Any = None,
    *,
    uncertainty: Mapping[str, Any] | None = None,
    draws: int = 1000,
    seed: int = 0,
    u_max: float = 5.0,
    n_grid: int = 200,
    tolerance: float = TOLERANCE,
    progress: Callable[[str], None] | None = None,
) -> MarginsReport:
    """Gain, phase and disk margins at each actuator (:func:`loop_margins`), the first closed-loop instability
    above the design speed (:func:`closed_loop_boundary`) and the share of stable loops over ``draws``
    wings of ``uncertainty`` (:func:`stability_probability`; ``draws=0`` skips it) of a linear controller
    (LQR, scheduled LQR at its first design speed, LQG, H-infinity, MPC's unconstrained loop).

    ``env`` (default: the controller's own configuration) gives the nominal plant the loop is broken on.
    ``tolerance``: the stability probability's stopping interval; ``progress``: called with a line
    before each part and after each batch of wings.
    """
    _, design, config = _controller_family(controller)
    draws = integer("draws", draws, low=0)
    say = progress if progress is not None else (lambda line: None)
    model = design_model(env if env is not None else config, design)
    n = closed_loop_matrix(model, linear_feedback(controller, design)).shape[0]
    say(f"loop margins at each actuator (a loop of {n} states)")
    loop = loop_margins(controller, model, progress=progress)
    say(f"closed-loop boundary ({n_grid} speeds up to u_max = {u_max:g})")
    boundary = closed_loop_boundary(controller, u_max=u_max, n_grid=n_grid, progress=progress)
    prob = None
    if draws:

        def each(done: int, most: int, stable: int) -> None:
            say(
                f"stability probability: {stable}/{done} wings stable (at most {most}; stops at a 95 % interval "
                f"of +-{tolerance:g})"
            )

        prob = stability_probability(
            controller, uncertainty=uncertainty, draws=draws, seed=seed, tolerance=tolerance, progress=each
        )
    return MarginsReport(type(controller).__name__, design, loop, boundary, prob)
