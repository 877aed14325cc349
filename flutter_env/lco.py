r"""Limit cycles of the unlinearized wing: bifurcation diagrams by simulation.

Above the flutter speed ``u_f`` the linear model's oscillation grows without bound; with a
nonlinearity that limits the power the flow feeds in (a saturating ``lift="stall"`` curve,
a hardening ``cubic_stiffness``), it ends on a limit cycle (LCO). :func:`lco_diagram` maps
the LCO amplitude and frequency against the flow speed ``u`` by simulating
:class:`~flutter_env.nonlinear.NonlinearModel`:

* **fresh starts**: every speed from every initial amplitude (a displacement of the chosen
  coordinate, at rest otherwise), all in one batch; an LCO that does not depend on the start
  is stable, different end states at one speed mean coexisting attractors;
* **continuation**: a sweep up (from the smallest initial amplitude at the lowest speed) and a
  sweep down (from the largest at the highest speed), each speed starting from the previous
  speed's final state (the up sweep re-perturbs the rest state by the smallest amplitude
  where it has decayed below it). A subcritical (hysteretic) branch shows as sweeps that
  settle on different attractors (:meth:`LCODiagram.hysteresis`).

The amplitude is the peak ``max |q_c|`` of the chosen coordinate over the final part
(``window``) of each run, the frequency ``omega`` (rad per unit of nondimensional time) from
its upward mean crossings there; ``growth`` compares the half-range of the window's second
half to its first (1 on a settled cycle, < 1 decaying, > 1 still growing). Everything is
nondimensional (eq. 15).

Named configurations with a stable LCO above the flutter speed (``tests/test_nonlinear.py``):
:data:`STALL_LCO` (the paper's lift law with stall, fig2 wing) and :data:`QS_HARDENING_LCO`
(the quasi-steady law with hardening torsion springs)::

    >>> from flutter_env.lco import STALL_LCO, lco_diagram, plot_lco_diagram
    >>> d = lco_diagram(speeds=[0.1, 0.2, 0.3], **STALL_LCO)          # doctest: +SKIP
    >>> plot_lco_diagram(d, "lco.png")                                 # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flutter_env.errors import InvalidParameterError
from flutter_env.model import DOF_NAMES
from flutter_env.nonlinear import NonlinearModel, accurate_substeps, fastest_rate
from flutter_env.params import WingParams, get_preset
from flutter_env.validate import choice, integer, real

__all__ = [
    "QS_HARDENING_LCO",
    "STALL_LCO",
    "LCODiagram",
    "Sweep",
    "cycle_measures",
    "lco_diagram",
    "plot_lco_diagram",
]

FloatArray = NDArray[np.float64]

#: The paper's lift law (``aero="paper"``) on the fig2 wing with the saturating lift curve
#: ``alpha_s tanh(alpha/alpha_s)``, ``alpha_s = 0.1`` rad: bending flutter at ``u_f = 0.1518``
#: turns into a stable limit cycle whose phi1 amplitude grows with ``u`` (about 0.106 rad at
#: ``u = 0.2``, 0.315 rad at ``u = 0.3``) until the angles leave the model (~ ``u = 0.6``).
STALL_LCO: Mapping[str, Any] = {"params": get_preset("fig2"), "lift": "stall", "stall_angle": 0.1}

#: The quasi-steady lift law on the fig2 wing with hardening cubic torsion springs
#: (``kappa = 10`` on ``g1`` and ``g2``): coupled bending-torsion flutter at ``u_f = 2.7588``
#: (just below the divergence speed 2.8284) turns into a small stable limit cycle, theta2
#: amplitude about 0.06 rad at ``u = 2.79`` and 0.083 rad at ``u = 2.82``.
QS_HARDENING_LCO: Mapping[str, Any] = {
    "params": get_preset("fig2", aero="quasi-steady"),
    "cubic_stiffness": {"g1": 10.0, "g2": 10.0},
}


def cycle_measures(t: ArrayLike, q: ArrayLike) -> tuple[float, float, float, float]:
    """Peak, half-range, frequency and growth of a sampled oscillation ``q(t)``.

    Parameters
    ----------
    t, q:
        Equally long 1-D samples (a NaN in ``q`` gives NaN everywhere).

    Returns
    -------
    peak:
        ``max |q|``.
    half_range:
        ``(max q - min q) / 2``.
    frequency:
        ``2 pi (n - 1) / (t_n - t_1)`` over the ``n`` upward crossings of the mean (linearly
        interpolated), NaN with fewer than two; rad per unit time.
    growth:
        Half-range of the second half over that of the first (NaN if the first is 0).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.shape != q.shape or t.ndim != 1 or t.size < 4:
        raise InvalidParameterError(f"t and q must be equal 1-D arrays of >= 4 samples, got {t.shape}, {q.shape}")
    if not np.all(np.isfinite(q)):
        return math.nan, math.nan, math.nan, math.nan
    peak = float(np.max(np.abs(q)))
    half = float(np.ptp(q) / 2)
    d = q - q.mean()
    up = np.nonzero((d[:-1] < 0) & (d[1:] >= 0))[0]
    if up.size >= 2:
        tc = t[up] + (t[up + 1] - t[up]) * (-d[up]) / (d[up + 1] - d[up])
        freq = float(2 * math.pi * (tc.size - 1) / (tc[-1] - tc[0]))
    else:
        freq = math.nan
    m = q.size // 2
    first, second = np.ptp(q[:m]), np.ptp(q[m:])
    growth = float(second / first) if first > 0 else math.nan
    return peak, half, freq, growth


@dataclass(frozen=True)
class Sweep:
    """One continuation sweep: per speed (in the order of :attr:`LCODiagram.speeds`).

    Attributes
    ----------
    direction:
        ``"up"`` or ``"down"``: the order in which the speeds were run.
    amplitude, half_range, frequency, growth:
        As in :func:`cycle_measures`, ``(n_speeds,)``; NaN where the run failed.
    failed:
        ``(n_speeds,)``: the angles left ``angle_limit``.
    """

    direction: str
    amplitude: FloatArray
    half_range: FloatArray
    frequency: FloatArray
    growth: FloatArray
    failed: NDArray[np.bool_]

    def settled(self, *, rest: float, tolerance: float = 0.02) -> NDArray[np.bool_]:
        """Speeds where the sweep ended settled: at rest (peak < ``rest``) or on a cycle (see :func:`_settled`)."""
        return _settled(self.amplitude, self.growth, self.failed, tolerance, rest)

    def to_dict(self) -> dict[str, Any]:
        return {
            "direction": self.direction,
            "amplitude": _json(self.amplitude),
            "half_range": _json(self.half_range),
            "frequency": _json(self.frequency),
            "growth": _json(self.growth),
            "failed": self.failed.tolist(),
        }


@dataclass(frozen=True)
class LCODiagram:
    """A bifurcation diagram of limit-cycle amplitude and frequency against the flow speed.

    Attributes
    ----------
    speeds:
        ``(n_u,)`` nondimensional flow speeds, increasing.
    initial_amplitudes:
        ``(n_a,)`` initial displacements of :attr:`coordinate` (rad) of the fresh starts.
    coordinate:
        The observed (and initially displaced) coordinate.
    flutter_speed:
        ``u_f`` of the linear model (:func:`flutter_env.analysis.flutter_speed`), or ``None``.
    amplitude, half_range, frequency, growth, failed:
        Fresh starts, ``(n_u, n_a)``: see :func:`cycle_measures`.
    up, down:
        The continuation sweeps.
    settings:
        The model and simulation settings (JSON-able).
    """

    speeds: FloatArray
    initial_amplitudes: FloatArray
    coordinate: str
    flutter_speed: float | None
    amplitude: FloatArray
    half_range: FloatArray
    frequency: FloatArray
    growth: FloatArray
    failed: NDArray[np.bool_]
    up: Sweep
    down: Sweep
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def rest_amplitude(self) -> float:
        """Below this peak a run counts as at rest: 5 % of the smallest initial amplitude."""
        return 0.05 * float(self.initial_amplitudes.min())

    def settled(self, *, tolerance: float = 0.02, rest: float | None = None) -> NDArray[np.bool_]:
        """``(n_u, n_a)``: fresh starts that ended settled, at rest (peak < ``rest``, default
        :attr:`rest_amplitude`) or on a cycle (``|growth - 1| < tolerance``)."""
        rest = self.rest_amplitude if rest is None else rest
        return _settled(self.amplitude, self.growth, self.failed, tolerance, rest)

    def on_cycle(self, *, tolerance: float = 0.02, rest: float | None = None) -> NDArray[np.bool_]:
        """``(n_u, n_a)``: fresh starts that ended on a limit cycle (settled, peak >= ``rest``)."""
        rest = self.rest_amplitude if rest is None else rest
        return self.settled(tolerance=tolerance, rest=rest) & (self.amplitude >= rest)

    def hysteresis(self, *, tolerance: float = 0.1, rest: float | None = None) -> list[float]:
        """Speeds where both sweeps settled (at rest or on a cycle) on different attractors.

        Different: one at rest and one on a cycle, two cycles whose amplitudes differ by more than
        ``tolerance`` relative to the larger, or one sweep failed (diverged) while the other
        settled. Unsettled transients never count.
        """
        rest = self.rest_amplitude if rest is None else rest
        up, down = self.up, self.down
        su, sd = up.settled(rest=rest), down.settled(rest=rest)
        out = []
        for k, u in enumerate(self.speeds):
            x, y = up.amplitude[k], down.amplitude[k]
            if (up.failed[k] and sd[k]) or (down.failed[k] and su[k]):
                out.append(float(u))
            elif su[k] and sd[k] and (x < rest) != (y < rest):  # one at rest, one on a cycle
                out.append(float(u))
            elif su[k] and sd[k] and x >= rest and abs(x - y) > tolerance * max(x, y):  # two cycles
                out.append(float(u))
        return out

    def diverged(self) -> list[float]:
        """Speeds where every run (each fresh start and both sweeps) diverged (left ``angle_limit``)."""
        every = self.failed.all(axis=1) & self.up.failed & self.down.failed
        return [float(u) for u in self.speeds[every]]

    def verdict(self) -> str:
        """One sentence on what the diagram shows: no limit cycle where every run diverged, the speeds
        of hysteresis, or that the sweeps agree where both settled (with the speeds where they did not)."""
        rest = self.rest_amplitude
        gone = self.diverged()
        texts = []
        if len(gone) == len(self.speeds):
            texts.append("no limit cycle: every run diverged (the angles left angle_limit) at every speed")
        else:
            hyst = self.hysteresis()
            if hyst:
                texts.append(
                    "hysteresis (the sweeps settle on different attractors) at u = "
                    + ", ".join(f"{u:.4f}" for u in hyst)
                )
            else:
                texts.append("no hysteresis: the sweeps agree where both settled")
            if gone:
                texts.append("every run diverged at u = " + ", ".join(f"{u:.4f}" for u in gone))
            some = ~np.isin(self.speeds, gone)
            one_failed = some & (self.up.failed | self.down.failed)
            unsettled = some & ~one_failed & ~(self.up.settled(rest=rest) & self.down.settled(rest=rest))
            for mask, what in ((one_failed, "a sweep diverged"), (unsettled, "a sweep had not settled at the end")):
                if mask.any():
                    texts.append(f"{what} at u = " + ", ".join(f"{u:.4f}" for u in self.speeds[mask]))
        soft = {k: 1.0 / math.sqrt(-v) for k, v in self.settings.get("cubic_stiffness", {}).items() if v < 0}
        small = {k: e for k, e in soft.items() if e < float(self.initial_amplitudes.max())}
        if small:
            texts.append(
                "the softening spring moment vanishes at "
                + ", ".join(f"|e| = {e:.3g} rad ({k})" for k, e in small.items())
                + ", inside the initial amplitudes: beyond it "
                "the structure diverges"
            )
        return "; ".join(texts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable (NaN as ``None``)."""
        return {
            "speeds": self.speeds.tolist(),
            "initial_amplitudes": self.initial_amplitudes.tolist(),
            "coordinate": self.coordinate,
            "flutter_speed": self.flutter_speed,
            "amplitude": _json(self.amplitude),
            "half_range": _json(self.half_range),
            "frequency": _json(self.frequency),
            "growth": _json(self.growth),
            "failed": self.failed.tolist(),
            "up": self.up.to_dict(),
            "down": self.down.to_dict(),
            "hysteresis": self.hysteresis(),
            "diverged": self.diverged(),
            "verdict": self.verdict(),
            "settings": self.settings,
        }


def _settled(
    peak: FloatArray, growth: FloatArray, failed: NDArray[np.bool_], tolerance: float, rest: float
) -> NDArray[np.bool_]:
    """At rest (``peak < rest``) or on a cycle (``|growth - 1| < tolerance``), and not failed."""
    with np.errstate(invalid="ignore"):
        return ~failed & ((peak < rest) | (np.abs(growth - 1) < tolerance))


def _json(a: FloatArray) -> Any:
    """Nested lists with NaN as None."""
    return np.where(np.isfinite(a), a, None).tolist() if np.ndim(a) else (float(a) if np.isfinite(a) else None)


def _measure(t: FloatArray, x: FloatArray, c: int) -> tuple[FloatArray, ...]:
    """cycle_measures of coordinate ``c`` for each row of ``x`` (N, n, 8)."""
    res = np.array([cycle_measures(t, x[i, :, c]) for i in range(x.shape[0])]).reshape(-1, 4)
    return res[:, 0], res[:, 1], res[:, 2], res[:, 3]


def _speeds(speeds: ArrayLike) -> FloatArray:
    arr = np.asarray(speeds, dtype=float)
    if arr.ndim != 1 or arr.size < 1:
        raise InvalidParameterError(f"speeds must be a 1-D sequence of flow speeds, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InvalidParameterError(f"speeds must be finite and >= 0 (nondimensional), got {arr.tolist()}")
    if np.any(np.diff(arr) <= 0):
        raise InvalidParameterError(f"speeds must be strictly increasing, got {arr.tolist()}")
    return arr


def _amplitudes(amplitudes: ArrayLike, limit: float) -> FloatArray:
    arr = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    if arr.ndim != 1 or arr.size < 1:
        raise InvalidParameterError(f"amplitudes must be a number or a 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0) or np.any(arr >= limit):
        raise InvalidParameterError(f"amplitudes must be > 0 and < angle_limit = {limit:g} rad, got {arr.tolist()}")
    return arr


def lco_diagram(
    params: WingParams,
    speeds: ArrayLike,
    *,
    cubic_stiffness: Mapping[str, float] | None = None,
    freeplay: Mapping[str, float] | None = None,
    lift: str = "linear",
    stall_angle: float = 0.2,
    coordinate: str = "phi1",
    amplitudes: ArrayLike = (0.01, 0.2),
    t_end: float = 1500.0,
    t_sweep: float | None = None,
    dt: float = 0.2,
    substeps: int | None = None,
    window: float = 0.2,
    angle_limit: float = 1.4,
) -> LCODiagram:
    """Limit-cycle amplitude and frequency against the flow speed, by simulation.

    Parameters
    ----------
    params:
        The wing (its ``aero`` picks the lift law: the plunge sign, or ``"unsteady"`` the quasi-steady
        law's lift lagged by Wagner's function, with its lag states starting at zero).
    speeds:
        Strictly increasing nondimensional flow speeds.
    cubic_stiffness, freeplay, lift, stall_angle:
        The nonlinearities, as in :class:`~flutter_env.nonlinear.NonlinearModel`.
    coordinate:
        The coordinate displaced initially and observed (one of ``DOF_NAMES``).
    amplitudes:
        Initial displacements (rad) of the fresh starts; the up sweep starts from the smallest,
        the down sweep from the largest.
    t_end:
        Duration of each fresh run (nondimensional time).
    t_sweep:
        Duration of each continuation stage (default ``t_end / 2``; the first stage of each
        sweep runs ``t_end``).
    dt, substeps:
        Sampling step and RK4 substeps per step; ``substeps=None`` (default) takes the fewest that keep
        the error within :data:`~flutter_env.nonlinear.ERROR_RATE` of the amplitude per unit time at
        the fastest speed (:func:`~flutter_env.nonlinear.accurate_substeps`).
    window:
        The final fraction of each run that is measured, ``0 < window <= 0.5`` (of the run's
        duration).
    angle_limit:
        Runs whose angles exceed this (rad) count as failed (diverged).

    Returns
    -------
    LCODiagram
    """
    from flutter_env.analysis import flutter_speed  # analysis is a heavier import; only here

    u = _speeds(speeds)
    coordinate = choice("coordinate", coordinate, DOF_NAMES)
    c = DOF_NAMES.index(coordinate)
    angle_limit = real("angle_limit", angle_limit, low=0.0, high=math.pi / 2, low_open=True, high_open=True, what="rad")
    a0 = _amplitudes(amplitudes, angle_limit)
    t_end = real("t_end", t_end, low=0.0, low_open=True, what="nondimensional time")
    t_sweep = t_end / 2 if t_sweep is None else real("t_sweep", t_sweep, low=0.0, low_open=True)
    dt = real("dt", dt, low=0.0, low_open=True, what="step, nondimensional time")
    window = real("window", window, low=0.0, high=0.5, low_open=True, what="fraction of a run")
    model = NonlinearModel(
        params, cubic_stiffness=cubic_stiffness, freeplay=freeplay, lift=lift, stall_angle=stall_angle
    )
    if substeps is None:
        substeps = accurate_substeps(dt, fastest_rate(params, u, cubic_stiffness=cubic_stiffness))
    substeps = integer("substeps", substeps, low=1, what="RK4 steps per step")

    def steps(duration: float) -> tuple[int, int]:
        n = max(round(duration / dt), 8)
        return n, n - max(round(window * n), 4)

    # Fresh starts: every speed from every amplitude, one batch.
    n_u, n_a = u.size, a0.size
    x0 = np.zeros((n_u * n_a, model.n_state))  # (the lag states of aero="unsteady" start at zero)
    x0[:, c] = np.tile(a0, n_u)
    n, rec = steps(t_end)
    fresh = model.simulate(
        x0, np.repeat(u, n_a), dt=dt, n_steps=n, substeps=substeps, record_from=rec, angle_limit=angle_limit
    )
    peak, half, freq, growth = (m.reshape(n_u, n_a) for m in _measure(fresh.t, fresh.x, c))

    # Continuation: the up and the down sweep side by side (row 0 up, row 1 down).
    start = np.zeros((2, model.n_state))
    start[0, c], start[1, c] = a0.min(), a0.max()
    x = start.copy()
    res = {k: np.full((2, n_u), np.nan) for k in ("peak", "half", "freq", "growth")}
    failed = np.zeros((2, n_u), dtype=bool)
    for k in range(n_u):
        idx = (k, n_u - 1 - k)
        n, rec = steps(t_end if k == 0 else t_sweep)
        tr = model.simulate(
            x, u[list(idx)], dt=dt, n_steps=n, substeps=substeps, record_from=rec, angle_limit=angle_limit
        )
        meas = _measure(tr.t, tr.x, c)
        for row in range(2):
            for key, m in zip(("peak", "half", "freq", "growth"), meas, strict=True):
                res[key][row, idx[row]] = m[row]
            failed[row, idx[row]] = tr.failed[row]
            # The next speed starts from this final state; from the sweep's start again after a
            # failed run, and the up sweep from its small start when it has decayed below it (the
            # rest state, perturbed as at the first speed, so that growth need not start from ~0).
            if tr.failed[row] or (row == 0 and meas[0][row] < a0.min()):
                x[row] = start[row]
            else:
                x[row] = tr.x[row, -1]
    sweeps = [
        Sweep(d, res["peak"][r], res["half"][r], res["freq"][r], res["growth"][r], failed[r])
        for r, d in enumerate(("up", "down"))
    ]
    settings = {
        "params": params.to_dict(),
        **model.nonlinearity,
        "t_end": t_end,
        "t_sweep": t_sweep,
        "dt": dt,
        "substeps": substeps,
        "window": window,
        "angle_limit": angle_limit,
    }
    return LCODiagram(
        u,
        a0,
        coordinate,
        flutter_speed(params),
        peak,
        half,
        freq,
        growth,
        fresh.failed.reshape(n_u, n_a),
        sweeps[0],
        sweeps[1],
        settings,
    )


def plot_lco_diagram(diagram: LCODiagram, path: str | Path | None = None, *, title: str | None = None) -> Any:
    """Amplitude and frequency against the flow speed (matplotlib object API on the Agg canvas).

    Fresh starts as markers (one per initial amplitude), the sweeps as lines (up: triangles
    up, down: triangles down), failed runs as crosses at the top, ``u_f`` as a dashed line.
    Writes a PNG to ``path`` if given. Returns the :class:`matplotlib.figure.Figure`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = diagram
    fig = Figure(figsize=(8.0, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_a, ax_f = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    markers = "osD^vp*h"
    finite = d.amplitude[np.isfinite(d.amplitude)]
    top = max(
        float(finite.max()) if finite.size else 0.0,
        float(np.nanmax(d.up.amplitude)) if np.isfinite(d.up.amplitude).any() else 0.0,
        float(np.nanmax(d.down.amplitude)) if np.isfinite(d.down.amplitude).any() else 0.0,
        1e-3,
    )
    cyc = d.on_cycle()
    for j, a in enumerate(d.initial_amplitudes):
        mk, col = markers[j % len(markers)], f"C{j + 2}"
        ok = d.settled()[:, j]
        ax_a.plot(
            d.speeds[ok],
            d.amplitude[ok, j],
            mk,
            mfc="none",
            color=col,
            ms=7,
            label=f"fresh start, {d.coordinate}(0) = {a:g}",
        )
        ax_a.plot(d.speeds[~ok], d.amplitude[~ok, j], mk, mfc="none", color=col, ms=7, alpha=0.35)
        ax_f.plot(d.speeds[cyc[:, j]], d.frequency[cyc[:, j], j], mk, mfc="none", color=col, ms=7)
        bad = d.failed[:, j]
        if bad.any():
            ax_a.plot(d.speeds[bad], np.full(bad.sum(), 1.05 * top), "x", color=col)
    for sw, mk, col in ((d.up, "^-", "C0"), (d.down, "v--", "C1")):
        ax_a.plot(d.speeds, sw.amplitude, mk, color=col, ms=5, lw=1.2, label=f"continuation, sweep {sw.direction}")
        on = sw.settled(rest=d.rest_amplitude) & (sw.amplitude >= d.rest_amplitude)
        ax_f.plot(d.speeds[on], sw.frequency[on], mk, color=col, ms=5, lw=1.2)
        if sw.failed.any():
            ax_a.plot(d.speeds[sw.failed], np.full(sw.failed.sum(), 1.1 * top), "x", color=col, ms=8)
    if d.flutter_speed is not None:
        for ax in (ax_a, ax_f):
            ax.axvline(d.flutter_speed, color="k", ls=":", lw=1)
        # (y in axes fraction: a data height outside the plotted range would collapse the layout)
        ax_a.text(
            d.flutter_speed,
            0.5,
            f" u_f = {d.flutter_speed:.4f} (linear)",
            rotation=90,
            va="center",
            ha="right",
            fontsize=9,
            transform=ax_a.get_xaxis_transform(),
        )
    ax_f.set_title("frequency of the settled limit cycles", fontsize=9)
    ax_a.set_ylabel(f"LCO amplitude max |{d.coordinate}| (rad)")
    ax_f.set_ylabel("frequency (rad / unit time)")
    ax_f.set_xlabel("flow speed u (nondimensional)")
    ax_a.legend(fontsize=8, loc="upper left", title="faint: not settled at the end; x: diverged", title_fontsize=7)
    ax_a.grid(alpha=0.3)
    ax_f.grid(alpha=0.3)
    s = d.settings
    nl = [f"lift={s.get('lift')}" + (f" (alpha_s={s['stall_angle']:g})" if s.get("stall_angle") else "")]
    if s.get("cubic_stiffness"):
        nl.append(f"cubic={s['cubic_stiffness']}")
    if s.get("freeplay"):
        nl.append(f"freeplay={s['freeplay']}")
    aero = s.get("params", {}).get("aero", "")
    ax_a.set_title(title or f"Limit cycles, aero={aero}, " + ", ".join(nl), fontsize=10)
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig
