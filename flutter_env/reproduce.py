"""Reproduction of the paper's Figs. 2 and 3 and a report that sets our numbers beside its text.

``flutter-env reproduce --out DIR`` calls :func:`reproduce`. Figures are drawn
with matplotlib's object API on the Agg canvas (no global backend state).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flutter_env.analysis import CriticalSpeeds, EigenSweep, critical_speeds, eigen_sweep
from flutter_env.model import damping_matrix, mass_matrix, stiffness_matrix
from flutter_env.paper import SECTION5_STATEMENTS, printed_eq16
from flutter_env.params import PRESETS, WingParams

__all__ = ["FigureResult", "bending_only_flutter_speed", "lag_branches", "plot_eigenvalues", "reproduce"]

#: Axis ranges of the paper's figures: (alpha limits, omega limits).
PAPER_AXES = {"fig2": ((-2.0, 1.5), (-5.0, 5.0)), "fig3": ((-5.0, 3.0), (-2.0, 2.0))}
U_RANGE = (0.0, 2.5)


@dataclass(frozen=True)
class FigureResult:
    """What :func:`reproduce` computed for one figure."""

    name: str
    params: WingParams
    sweep: EigenSweep
    speeds: CriticalSpeeds
    bending_only_flutter_speed: float | None
    zero_crossings: list[dict[str, Any]]
    growth_at_paper_speed: float
    printed_eq16_max_difference: float
    png: Path


def bending_only_flutter_speed(params: WingParams, u_max: float = 2.5) -> float | None:
    """Flutter speed of the bending subsystem alone (torsion held at zero).

    Isolates the mechanism: ``M_pp q'' + C_pp(u) q' + K_pp q = 0`` with the
    bending blocks of eq. (16). Its damping block ``diag(c) - chi u s [[g1^2 + l,
    l g2], [l g2, l g2^2]]`` is negative aerodynamic damping growing with ``u``.
    """
    import scipy.optimize

    M = mass_matrix(params)[:2, :2]

    def growth(u: float) -> float:
        C = damping_matrix(params, u)[:2, :2]
        K = stiffness_matrix(params, u)[:2, :2]
        A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        return float(np.linalg.eigvals(A).real.max())

    grid = np.linspace(0, u_max, 251)
    values = np.array([growth(u) for u in grid])
    idx = np.flatnonzero(values > 0)
    if idx.size == 0:
        return None
    i = int(idx[0])
    if i == 0:
        return 0.0
    return float(scipy.optimize.brentq(growth, grid[i - 1], grid[i], xtol=1e-12))


def _zero_crossings(sweep: EigenSweep) -> list[dict[str, Any]]:
    """Where each tracked branch (upper half plane and real axis) changes the sign of its real part."""
    out = []
    re = sweep.eigenvalues.real
    for b in range(re.shape[1]):
        sign = np.sign(re[:, b])
        for t in np.flatnonzero(sign[:-1] * sign[1:] < 0):
            lam = sweep.eigenvalues[t + 1, b]
            if lam.imag < 0:
                continue  # the conjugate of a crossing listed with its upper-half partner
            out.append(
                {
                    "u": float(sweep.flow_speed[t + 1]),
                    "direction": "to unstable" if re[t + 1, b] > 0 else "to stable",
                    "frequency": float(abs(lam.imag)),
                    "bending_share": float(sweep.bending_share[t + 1, b]),
                }
            )
    return sorted(out, key=lambda r: r["u"])


def plot_eigenvalues(
    sweep: EigenSweep,
    speeds: CriticalSpeeds,
    path: Path,
    title: str,
    axes_limits: tuple[tuple[float, float], tuple[float, float]] | None = None,
    u_range: tuple[float, float] = U_RANGE,
    lag_branches: Any = None,
) -> None:
    """Real and imaginary parts versus ``u``, coloured by mode character, critical speeds marked.

    Panels (a) and (b) use the paper's axes; panel (c) zooms on the growth rate near zero.
    ``lag_branches`` (a boolean per column of the sweep) marks the lag states' own branches of the
    unsteady lift, drawn in grey (they carry no structural energy to colour them by).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.5, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax_a, ax_b, ax_c = fig.subplots(1, 3)
    cmap, norm = "coolwarm_r", Normalize(0.0, 1.0)
    u = sweep.flow_speed
    share = sweep.bending_share
    lag = np.zeros(sweep.eigenvalues.shape[1], dtype=bool) if lag_branches is None else np.asarray(lag_branches)
    for ax, values in ((ax_a, sweep.growth_rate), (ax_b, sweep.frequency), (ax_c, sweep.growth_rate)):
        for b in np.flatnonzero(lag):
            ax.plot(
                u,
                values[:, b],
                color="0.55",
                lw=1.2,
                ls=":",
                label="branches from the lag states" if b == lag.argmax() else None,
            )
        for b in np.flatnonzero(~lag):
            pts = np.column_stack([u, values[:, b]])
            segs = np.stack([pts[:-1], pts[1:]], axis=1)
            lc = LineCollection(segs, cmap=cmap, norm=norm, linewidths=1.8, capstyle="round")
            lc.set_array(0.5 * (share[:-1, b] + share[1:, b]))
            ax.add_collection(lc)
        ax.set_xlim(*u_range)
        ax.set_xlabel("flow speed u")
        ax.grid(alpha=0.3)
    ax_a.set_ylabel(r"growth rate $\alpha$ = Re $\lambda$")
    ax_b.set_ylabel(r"frequency $\omega$ = Im $\lambda$")
    if axes_limits is not None:
        ax_a.set_ylim(*axes_limits[0])
        ax_b.set_ylim(*axes_limits[1])
    else:
        for ax, values in ((ax_a, sweep.growth_rate), (ax_b, sweep.frequency)):
            ax.set_ylim(values.min() * 1.05 - 0.05, values.max() * 1.05 + 0.05)
    ax_c.set_ylim(-0.06, 0.16)
    ax_c.axhline(0.0, color="k", lw=0.8)
    ax_a.axhline(0.0, color="k", lw=0.8)
    marks = [(speeds.flutter_speed, "flutter", "tab:red"), (speeds.divergence_speed, "divergence", "tab:purple")]
    for ax in (ax_a, ax_b, ax_c):
        for value, label, color in marks:
            if value is not None and value <= u_range[1]:
                ax.axvline(value, color=color, ls="--", lw=1.2, label=f"{label} u = {value:.4f}")
    which = ", paper's axes" if axes_limits is not None else ""
    ax_a.set_title(f"(a) real parts{which}")
    ax_b.set_title(f"(b) imaginary parts{which}")
    ax_c.set_title(r"(c) zoom on $\alpha$ near 0")
    ax_c.legend(loc="upper left", fontsize=9)
    cbar = fig.colorbar(ax_c.collections[0], ax=[ax_a, ax_b, ax_c], shrink=0.9, pad=0.01)
    cbar.set_label("bending share of mode energy (1 = bending, 0 = torsion)")
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def _figure(name: str, out: Path, n_speeds: int) -> FigureResult:
    params = PRESETS[name]
    u = np.linspace(*U_RANGE, n_speeds)
    sweep = eigen_sweep(params, u)
    speeds = critical_speeds(params, u_max=U_RANGE[1] * 2)
    png = out / f"{name}.png"
    p = params
    title = f"Langthjem & Sugiyama (2011) Fig. {name[-1]}: g1 = {p.g1:g}, g2 = {p.g2:g}, k1 = {p.k1:g}, k2 = {p.k2:g}"
    plot_eigenvalues(sweep, speeds, png, title, PAPER_AXES[name])
    u_paper = SECTION5_STATEMENTS[name]["flutter_speed"]
    growth = float(eigen_sweep(params, [u_paper]).max_growth_rate[0])
    diffs = []
    for us in (0.0, 0.7, 1.9):
        printed = printed_eq16(params, us)
        coded = (mass_matrix(params), damping_matrix(params, us), stiffness_matrix(params, us))
        diffs += [float(np.abs(printed[k] - c).max()) for k, c in zip("MCK", coded, strict=True)]
    return FigureResult(
        name, params, sweep, speeds, bending_only_flutter_speed(params), _zero_crossings(sweep), growth, max(diffs), png
    )


#: Speeds shown for the quasi-steady lift law (its instabilities lie near the divergence speed).
QUASI_STEADY_RANGE = (0.0, 3.2)


def _quasi_steady_figure(name: str, out: Path, n_speeds: int) -> tuple[CriticalSpeeds, Path]:
    """The loci of preset ``name`` under the quasi-steady lift law (``aero="quasi-steady"``)."""
    params = PRESETS[name].replace(aero="quasi-steady")
    sweep = eigen_sweep(params, np.linspace(*QUASI_STEADY_RANGE, n_speeds))
    speeds = critical_speeds(params, u_max=QUASI_STEADY_RANGE[1] * 2)
    png = out / f"{name}_quasi_steady.png"
    plot_eigenvalues(
        sweep,
        speeds,
        png,
        f"{name} wing, quasi-steady lift law (alpha_eff = -(theta + z'/U))",
        u_range=QUASI_STEADY_RANGE,
    )
    return speeds, png


#: Speeds shown for the unsteady lift law (fig2's flutter moves beyond the quasi-steady range).
UNSTEADY_RANGE = (0.0, 3.4)


def lag_branches(sweep: EigenSweep) -> Any:
    """The columns of a sweep from ``u = 0`` that are the lag states' own branches (unsteady lift).

    At ``u = 0`` the wake is frozen: the lag states' rows and columns of ``A`` vanish, so their
    four eigenvalues are exactly zero there, while every structural eigenvalue is not (the springs).
    """
    if sweep.flow_speed[0] != 0.0:
        raise ValueError("lag_branches needs a sweep that starts at u = 0")
    return np.abs(sweep.eigenvalues[0]) < 1e-12


def _unsteady_figure(name: str, out: Path, n_speeds: int) -> tuple[CriticalSpeeds, Path, EigenSweep]:
    """The loci of preset ``name`` under the unsteady lift law (``aero="unsteady"``, Jones' constants)."""
    params = PRESETS[name].replace(aero="unsteady")
    sweep = eigen_sweep(params, np.linspace(*UNSTEADY_RANGE, n_speeds))
    speeds = critical_speeds(params, u_max=UNSTEADY_RANGE[1] * 2)
    png = out / f"{name}_unsteady.png"
    plot_eigenvalues(
        sweep,
        speeds,
        png,
        f"{name} wing, unsteady lift (quasi-steady lift through Wagner's function, Jones' two lag terms per plate)",
        u_range=UNSTEADY_RANGE,
        lag_branches=lag_branches(sweep),
    )
    return speeds, png, sweep


def _change(new: float | None, old: float | None) -> str:
    if new is None or old is None:
        return "–"
    return f"{new - old:+.4f} ({(new - old) / old:+.1%})"


def _unsteady_section(
    results: list[FigureResult],
    quasi: dict[str, tuple[CriticalSpeeds, Path]],
    unsteady: dict[str, tuple[CriticalSpeeds, Path, EigenSweep]],
) -> list[str]:
    rows = [
        "## Unsteady lift: Wagner's function",
        "",
        '`aero="unsteady"` passes the quasi-steady (physically signed) lift of each plate through',
        "Wagner's indicial function in R. T. Jones' form, phi(s) = 1 - 0.165 exp(-0.0455 s) - 0.335 exp(-0.3 s),",
        "s = 2 u tau / (a + b) semi-chords travelled: two lag states per plate, twelve states in all",
        "(`docs/guide/unsteady-lift.md`, `flutter-env analyze --aero unsteady`). Computed by this run:",
        "",
        "| preset | lift law | first instability | flutter speed | frequency | flutter mode | divergence |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for law, cs in (("quasi-steady", quasi[r.name][0]), ("unsteady", unsteady[r.name][0])):
            rows.append(
                f"| {r.name} | {law} | {cs.instability} at {_fmt(cs.critical_speed)} | "
                f"{_fmt(cs.flutter_speed)} | {_fmt(cs.flutter_frequency)} | "
                f"{_character(_at_flutter(r.params.replace(aero=law), cs))} | "
                f"{_fmt(cs.divergence_speed)} |"
            )
    rows += ["", "How the lag moves them (unsteady minus quasi-steady):", ""]
    for r in results:
        q, un = quasi[r.name][0], unsteady[r.name][0]
        div_num = _change(un.divergence_speed_numeric, q.divergence_speed_numeric)
        rows.append(
            f"- **{r.name}**: flutter speed {_change(un.flutter_speed, q.flutter_speed)}, flutter "
            f"frequency {_change(un.flutter_frequency, q.flutter_frequency)}, divergence speed "
            f"{_change(un.divergence_speed, q.divergence_speed)} (numerical crossing {div_num}); "
            f"first instability {q.instability} -> {un.instability}."
        )

    def moves(attr: str) -> str:
        signs = {
            np.sign((getattr(unsteady[r.name][0], attr) or np.nan) - (getattr(quasi[r.name][0], attr) or np.nan))
            for r in results
        }
        return {frozenset({1.0}): "rises", frozenset({-1.0}): "falls"}.get(frozenset(signs), "moves both ways")

    rows += [
        "",
        "Divergence is static, and a steady angle of attack gives the full quasi-steady lift (phi -> 1),",
        "so the divergence speed is eq. (19) for both laws. The lag delays the lift and halves it at first",
        f"(phi(0) = 1/2): for both wings the flutter speed {moves('flutter_speed')} and the flutter frequency "
        f"{moves('flutter_frequency')}.",
        "",
        "Grey, dotted in the figures: the four branches that start from the lag states' eigenvalues, which",
        "are exactly 0 at u = 0 (a frozen wake: the lag rates are 2 b_j u / (a + b)) and negative just above.",
        "They are real throughout; where they meet the real eigenvalues of the structure they exchange",
        "roles with them, and the real eigenvalue that passes through zero at divergence (the sign change",
        "of det A) lies on one of them:",
        "",
    ]
    for name, (cs, _, sw) in unsteady.items():
        lag = lag_branches(sw)
        re, im = sw.eigenvalues.real[:, lag], sw.eigenvalues.imag[:, lag]
        ups = sorted(
            float(sw.flow_speed[t + 1])
            for b in range(re.shape[1])
            for t in np.flatnonzero((re[:-1, b] <= 0) & (re[1:, b] > 0))
        )
        where = ", ".join(f"{x:.3f}" for x in ups) or "nowhere"
        rows.append(
            f"- **{name}**: largest |Im| on these branches {np.abs(im).max():.1e}; they cross to Re > 0 at "
            f"u ≈ {where} (grid resolution; divergence speed {_fmt(cs.divergence_speed)}), "
            "static crossings, never flutter."
        )
    rows.append("")
    rows += [f"![{name} unsteady]({png.name})" for name, (_, png, _) in unsteady.items()]
    return [*rows, ""]


def _lift_law_section(results: list[FigureResult], quasi: dict[str, tuple[CriticalSpeeds, Path]]) -> list[str]:
    rows = [
        "## The physically signed lift law",
        "",
        "The paper's lift (2)-(3) grows when a plate moves up (negative aerodynamic damping of bending);",
        "quasi-steady theory has the opposite sign, `alpha_eff = -(theta + z'/U)`",
        '(`aero="quasi-steady"`, `flutter-env analyze --aero quasi-steady`). Computed by this run:',
        "",
        "| preset | lift law | first instability | flutter speed | frequency | flutter mode | divergence |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for law, cs in (("paper", r.speeds), ("quasi-steady", quasi[r.name][0])):
            rows.append(
                f"| {r.name} | {law} | {cs.instability} at {_fmt(cs.critical_speed)} | "
                f"{_fmt(cs.flutter_speed)} | {_fmt(cs.flutter_frequency)} | "
                f"{_character(_at_flutter(r.params.replace(aero=law), cs))} | "
                f"{_fmt(cs.divergence_speed)} |"
            )
    rows += [
        "",
        "With the physical sign the bending mode is aerodynamically damped, and flutter becomes the",
        "coupled bending-torsion instability close to divergence that the paper's title names: for fig2",
        "the critical mode shares its energy between bending and the outer plate's torsion; for fig3",
        "divergence comes first.",
        "",
    ]
    rows += [f"![{name} quasi-steady]({png.name})" for name, (_, png) in quasi.items()]
    return [*rows, ""]


def _at_flutter(params: WingParams, cs: CriticalSpeeds) -> CriticalSpeeds:
    """The character of the flutter mode even when divergence comes first: the energy shares of the
    oscillatory eigenvalue with the largest real part at the flutter speed (the one that crosses)."""
    if cs.flutter_speed is None or cs.instability == "flutter":
        return cs
    sweep = eigen_sweep(params, [cs.flutter_speed])
    s = sweep.eigenvalues[0]
    i = int(np.argmax(np.where(s.imag > 1e-9, s.real, -np.inf)))
    shares = dict(zip(("phi1", "phi2", "theta1", "theta2"), sweep.dof_energy[0, i].tolist(), strict=True))
    dominant = tuple(sorted((k for k, v in shares.items() if v >= 0.1), key=lambda k: -shares[k]))
    return dataclasses.replace(cs, critical_eigenvalue=complex(s[i]), dof_energy_share=shares, dominant_dofs=dominant)


def _torsion_frequencies(r: FigureResult) -> str:
    """The torsion-dominated modes at u = 0: damped frequencies, and how many are overdamped."""
    s0, share0 = r.sweep.eigenvalues[0], r.sweep.torsion_share[0]
    torsion = share0 > 0.5
    freqs = sorted(float(v) for v in s0[torsion & (s0.imag > 1e-9)].imag)
    n_real = int(np.sum(torsion & (np.abs(s0.imag) <= 1e-9)))
    parts = [f"ω = {f:.3f}" for f in freqs]
    if n_real:
        parts.append(f"{n_real} real (overdamped) eigenvalues")
    return " and ".join(parts)


def _pair_turns_real(r: FigureResult) -> float | None:
    """First speed after flutter onset at which the critical branch becomes real."""
    cs, sw = r.speeds, r.sweep
    if cs.flutter_speed is None or cs.critical_eigenvalue is None:
        return None
    i0 = int(np.searchsorted(sw.flow_speed, cs.flutter_speed))
    if i0 >= len(sw.flow_speed):
        return None
    b = int(np.argmin(np.abs(sw.eigenvalues[i0] - cs.critical_eigenvalue)))
    real = np.flatnonzero(np.abs(sw.eigenvalues[i0:, b].imag) < 1e-9)
    return None if real.size == 0 else float(sw.flow_speed[i0 + real[0]])


def _divergence_bending_share(r: FigureResult) -> float:
    """Bending share of the spring energy of the null vector of K(u_div)."""
    from flutter_env.model import structural_stiffness

    u = r.speeds.divergence_speed
    if u is None:
        return float("nan")
    _, _, vh = np.linalg.svd(stiffness_matrix(r.params, u))
    v = vh[-1]
    e = np.diag(structural_stiffness(r.params)) * v**2
    return float(e[:2].sum() / e.sum())


def _fmt(v: float | None, digits: int = 4) -> str:
    return "none" if v is None else f"{v:.{digits}f}"


def _report(results: list[FigureResult]) -> str:
    r2, r3 = results
    lines = [
        "# Reproduction of Langthjem & Sugiyama (2011), Figs. 2 and 3",
        "",
        "Generated by `flutter-env reproduce`. All numbers below are computed by this run from the",
        "model in `flutter_env/model.py` (eq. 16 re-derived by Lagrange's equations, see",
        "`docs/paper_errata.md`); the paper's statements are quoted from its Section 5.",
        "",
        "| quantity | Fig. 2 (paper) | Fig. 2 (ours) | Fig. 3 (paper) | Fig. 3 (ours) |",
        "|---|---|---|---|---|",
        f"| flutter speed u_f | ≈ {SECTION5_STATEMENTS['fig2']['flutter_speed']} | "
        f"{_fmt(r2.speeds.flutter_speed, 6)} | ≈ {SECTION5_STATEMENTS['fig3']['flutter_speed']} | "
        f"{_fmt(r3.speeds.flutter_speed, 6)} |",
        f"| flutter frequency at onset | – | {_fmt(r2.speeds.flutter_frequency)} | – | "
        f"{_fmt(r3.speeds.flutter_frequency)} |",
        f"| flutter mode | bending | {_character(r2.speeds)} | torsion | {_character(r3.speeds)} |",
        f"| divergence speed, eq. (19) | (not stated) | {_fmt(r2.speeds.divergence_speed)} | "
        f"(not stated) | {_fmt(r3.speeds.divergence_speed)} |",
        f"| divergence speed, numerical (sign of det A) | – | "
        f"{_fmt(r2.speeds.divergence_speed_numeric, 10)} | – | "
        f"{_fmt(r3.speeds.divergence_speed_numeric, 10)} |",
        f"| first instability | flutter | {r2.speeds.instability} | flutter | {r3.speeds.instability} |",
        f"| bending subsystem alone: flutter speed | – | {_fmt(r2.bending_only_flutter_speed, 6)} | – | "
        f"{_fmt(r3.bending_only_flutter_speed, 6)} |",
        f"| growth rate α at the paper's u_f | – | {r2.growth_at_paper_speed:.4f} (u = 0.55) | – | "
        f"{r3.growth_at_paper_speed:.4f} (u = 0.15) |",
        f"| max abs difference of printed eq. (16) and ours | – | {r2.printed_eq16_max_difference:.1e} | – | "
        f"{r3.printed_eq16_max_difference:.1e} |",
        "",
        "![Fig. 2](fig2.png)",
        "",
        "![Fig. 3](fig3.png)",
        "",
        "Colour: the share of each mode's energy in the bending coordinates (blue = bending,",
        "red = torsion). Dashed lines: flutter (red) and divergence (purple) speeds.",
        "",
        "## Where the branches cross α = 0 (0 <= u <= 2.5, grid resolution)",
        "",
    ]
    for r in results:
        lines.append(
            f"**{r.name}**: "
            + "; ".join(
                f"u ≈ {c['u']:.3f} {c['direction']} (ω = {c['frequency']:.3f}, bending {c['bending_share']:.0%})"
                for c in r.zero_crossings
            )
            + "."
        )
        lines.append("")
    alpha_span = PAPER_AXES["fig2"][0][1] - PAPER_AXES["fig2"][0][0]
    merge = _pair_turns_real(r2)
    lines += [
        "## The differences, explained",
        "",
        f"1. **Fig. 2 flutter speed: ours {_fmt(r2.speeds.flutter_speed)}, the paper ≈ 0.55.** In our",
        "   model the first instability of both presets is the lower bending mode losing its damping:",
        "   the bending block of C(u) is `diag(c1, c2) - chi u (a+b) [[gamma1^2 + l, l gamma2],",
        "   [l gamma2, l gamma2^2]]`, i.e. the lift law (2)-(3) gives *negative* aerodynamic damping in",
        "   bending that grows linearly with u. The bending subsystem alone (torsion held at zero)",
        f"   flutters at u = {_fmt(r2.bending_only_flutter_speed)}, next to the full model's",
        f"   {_fmt(r2.speeds.flutter_speed)}: torsion plays almost no part. The bending stiffnesses of",
        f"   Figs. 2 and 3 are proportional ({r2.params.k1:g}, {r2.params.k2:g} and {r3.params.k1:g},",
        f"   {r3.params.k2:g}) and the mass matrix is the same, so the bending mode shapes and their",
        "   aerodynamic damping are the same, and both presets go unstable at nearly the same speed",
        f"   (ours: {_fmt(r2.speeds.flutter_speed)} and {_fmt(r3.speeds.flutter_speed)}).",
        f"   The misprint of eq. (16) cannot be the cause: with l = {r2.params.l:g} it has no effect, and",
        "   the printed matrices equal ours at both presets (difference in the table). Nor did any other",
        "   reading of eqs. (11)-(16) we tried give 0.55 (see `docs/paper_errata.md`). The growth rate is",
        f"   small near onset: at u = 0.55 it is α = {r2.growth_at_paper_speed:.3f},",
        f"   {r2.growth_at_paper_speed / alpha_span:.1%} of the height of the paper's α axis in Fig. 2(a);",
        f"   panel (c) shows the crossing at {_fmt(r2.speeds.flutter_speed, 3)}. We believe the paper's",
        "   0.55 is where the curve visibly leaves zero at the printed scale; we cannot confirm this.",
        f"2. **Fig. 3 flutter speed: ours {_fmt(r3.speeds.flutter_speed)}, the paper ≈ 0.15: agreement.**",
        f"3. **Fig. 3 flutter mode: the paper says torsion-dominated; ours is {_character(r3.speeds)}.**",
        f"   The critical eigenvalue has ω = {_fmt(r3.speeds.flutter_frequency)}, the lower bending mode",
        f"   (k1 = {r3.params.k1:g}, k2 = {r3.params.k2:g}); the torsion-dominated modes of Fig. 3 at",
        f"   u = 0 are {_torsion_frequencies(r3)}. By the same mechanism as in Fig. 2 the bending",
        "   mode is the first to go. Torsion drives the divergence, eq. (19), at",
        f"   u = {_fmt(r3.speeds.divergence_speed)}: the torsional stiffness g2 - chi u^2 xi l (a+b)",
        "   vanishes there; the static shape that diverges twists the outer plate and, through the",
        "   aerodynamic stiffness, bends both plates, so that most of its spring energy",
        f"   ({_divergence_bending_share(r3):.0%}) sits in the stiffer bending springs.",
        f"4. **Fig. 2 flutter mode: bending, as the paper says ({_character(r2.speeds)}).**",
        "5. **Divergence.** The paper gives eq. (19) but no numbers; our closed form and the numerical",
        "   crossing (sign change of det A, found by bisection) are in the table. In Fig. 2 divergence",
        f"   (u = {_fmt(r2.speeds.divergence_speed)}) lies beyond the plotted range; the unstable bending",
        f"   pair turns into two real eigenvalues at u ≈ {_fmt(merge, 3)}, which is not divergence (no",
        "   eigenvalue passes through zero there).",
        "",
    ]
    return "\n".join(lines)


def _character(cs: CriticalSpeeds) -> str:
    share = cs.bending_share
    if share is None:
        return "–"
    kind = "bending" if share >= 0.5 else "torsion"
    return f"{kind} ({share:.2%} bending energy; {', '.join(cs.dominant_dofs)})"


def reproduce(out: str | Path, n_speeds: int = 2501) -> list[FigureResult]:
    """Write ``fig2.png``, ``fig3.png``, ``report.md`` and ``results.json`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = [_figure(name, out, n_speeds) for name in ("fig2", "fig3")]
    quasi = {name: _quasi_steady_figure(name, out, n_speeds) for name in ("fig2", "fig3")}
    unsteady = {name: _unsteady_figure(name, out, n_speeds) for name in ("fig2", "fig3")}
    sections = _lift_law_section(results, quasi) + _unsteady_section(results, quasi, unsteady)
    (out / "report.md").write_text(_report(results) + "\n" + "\n".join(sections), encoding="utf-8")
    summary = {
        r.name: {
            "params": r.params.to_dict(),
            "paper": {k: v for k, v in SECTION5_STATEMENTS[r.name].items() if k != "text"},
            **r.speeds.to_dict(),
            "bending_only_flutter_speed": r.bending_only_flutter_speed,
            "zero_crossings": r.zero_crossings,
            "figure": r.png.name,
            "quasi_steady": {**quasi[r.name][0].to_dict(), "figure": quasi[r.name][1].name},
            "unsteady": {
                **unsteady[r.name][0].to_dict(),
                "figure": unsteady[r.name][1].name,
                "lag": PRESETS[r.name].unsteady.to_dict(),
            },
        }
        for r in results
    }
    (out / "results.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return results
