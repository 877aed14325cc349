"""Stability under parameter uncertainty: open loop, fixed LQR and gain-scheduled LQR.

Draws ``--samples`` wings of the default spreads (``{"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}``),
designs the controllers on the *nominal* wing (the LQR at ``--design-factor`` times the
nominal flutter speed; the scheduled LQR on a grid of speeds), and reports, for each, the
quantiles of the critical speed and the probability that the sampled closed loop is stable
at each flow speed (:func:`flutter_env.analysis.flutter_speed_distribution`). Writes
``stability_probability.png`` and ``uncertainty.json`` into ``--out``.

Run: ``python scripts/uncertainty_analysis.py --out docs/uncertainty``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agents.controllers import LQRController, ScheduledLQRController
from agents.storage import replacing, write_json
from flutter_env.analysis import flutter_speed, flutter_speed_distribution
from flutter_env.params import get_preset
from flutter_env.plant.config import EnvConfig

DEFAULT_SPREADS = {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/uncertainty")
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--design-factor", type=float, default=2.0)
    parser.add_argument("--u-max", type=float, default=2.5)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wing = get_preset("fig2")
    u_f = flutter_speed(wing)
    assert u_f is not None
    design = args.design_factor * u_f
    fixed = LQRController.from_env(EnvConfig(flow_speed=design))
    sched = ScheduledLQRController.from_env(EnvConfig(flow_speed=(0.05, args.u_max)), speeds=31)
    speeds = np.unique(np.concatenate([np.linspace(0.02, 0.6, 59), np.linspace(0.6, args.u_max, 40)]))
    loops = {
        "open loop": None,
        f"LQR fixed (designed at {args.design_factor:g} u_f)": fixed.K,
        "LQR gain-scheduled": sched.gain,
    }
    results = {}
    for name, gain in loops.items():
        t0 = time.perf_counter()
        dt = None if gain is None else 0.1
        dist = flutter_speed_distribution(
            wing, DEFAULT_SPREADS, args.samples, gain=gain, dt=dt, speeds=speeds, u_max=args.u_max
        )
        results[name] = {**dist.to_dict(), "seconds": time.perf_counter() - t0}
        q = dist.quantiles()
        crit = ", ".join("beyond" if v is None else f"{v:.4f}" for v in q["critical_speed"])
        print(f"{name:40s} critical speed quantiles {q['q']}: {crit}  ({time.perf_counter() - t0:.0f} s)")
        for u_probe in (design, 3 * u_f, 6 * u_f):
            i = int(np.argmin(np.abs(speeds - u_probe)))
            print(f"    P(stable at u = {speeds[i]:.3f} = {speeds[i] / u_f:.1f} u_f) = {dist.stable_share[i]:.3f}")
    write_json(
        out / "uncertainty.json",
        {"spreads": DEFAULT_SPREADS, "samples": args.samples, "nominal_flutter_speed": u_f, "loops": results},
    )
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for (name, r), color in zip(results.items(), ("0.4", "tab:blue", "tab:green"), strict=True):
        ax.plot(np.array(r["speeds"]) / u_f, r["stable_share"], color=color, lw=2, label=name)
    ax.axvline(1.0, color="k", ls=":", lw=1, label="nominal u_f")
    ax.axvline(args.design_factor, color="tab:blue", ls="--", lw=1, label="LQR design speed")
    ax.set_xlabel("flow speed / nominal flutter speed u_f")
    ax.set_ylabel("P(closed loop stable)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"fig2 wing, {args.samples} draws of {DEFAULT_SPREADS} (sampled loop, dt = 0.1)", fontsize=9)
    with replacing(out / "stability_probability.png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    print(f"-> {out / 'stability_probability.png'}, {out / 'uncertainty.json'}")


if __name__ == "__main__":
    main()
