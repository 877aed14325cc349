"""The model and analysis commands of ``flutter-env`` (``analyze``, ``reproduce``), and the parser helpers.

The console script and its full command table live in the top layer (:mod:`agents.cli`),
which adds these commands with :func:`add_commands`; this layer never imports it.
``python -m flutter_env`` runs these commands alone (:func:`main`), without the agents.

Every command is a thin wrapper around an importable function. A usage error is a
``ValueError`` or ``TypeError`` that the caller reports as one line,
``flutter-env COMMAND: error: ...``, with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flutter_env.errors import USER_ERRORS, InvalidParameterError
from flutter_env.params import AERO_LAWS, PRESETS, UnsteadyLift, WingParams, get_preset
from flutter_env.validate import integer, real

__all__ = ["add_commands", "add_model_arguments", "integer_arg", "main", "number", "params_from_args", "run"]


def number(*, low: float | None = None, high: float | None = None, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` for a number checked with :func:`flutter_env.validate.real`."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        try:
            return real("value", value, low=low, high=high, low_open=low_open)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("value must be", "expected a number")) from None

    return parse


def integer_arg(*, low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type`` for an integer checked with :func:`flutter_env.validate.integer`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        try:
            return integer("value", value, low=low, high=high)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("value must be", "expected")) from None

    return parse


def parse_param(text: str) -> tuple[str, float]:
    """``"k1=0.2"`` -> ``("k1", 0.2)``, with the allowed names in the error."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep:
        raise argparse.ArgumentTypeError(f"--param takes NAME=VALUE, got {text!r}")
    if name not in WingParams.names():
        raise argparse.ArgumentTypeError(f"unknown parameter {name!r}; known: {', '.join(WingParams.names())}")
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name} needs a number, got {value!r}") from None


def parse_lag(text: str) -> tuple[str, float | bool]:
    """``"b1=0.1"`` -> ``("b1", 0.1)``: a field of :class:`~flutter_env.params.UnsteadyLift`
    (``apparent_mass=true`` or ``false``)."""
    known = [f.name for f in dataclasses.fields(UnsteadyLift)]
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or name not in known:
        raise argparse.ArgumentTypeError(f"--lag takes NAME=VALUE, NAME one of {', '.join(known)}, got {text!r}")
    if name == "apparent_mass":
        flags = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
        if value.strip().lower() not in flags:
            raise argparse.ArgumentTypeError(f"--lag apparent_mass takes true or false, got {value!r}")
        return name, flags[value.strip().lower()]
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--lag {name} needs a number, got {value!r}") from None


def params_from_args(args: argparse.Namespace) -> WingParams:
    """The preset of ``--preset`` with every ``--param``, ``--aero`` and ``--lag`` applied (validated)."""
    overrides: dict[str, Any] = dict(args.param or [])
    if getattr(args, "aero", None) is not None:
        overrides["aero"] = args.aero
    lag = dict(getattr(args, "lag", None) or [])
    if lag:
        if (overrides.get("aero") or get_preset(args.preset).aero) != "unsteady":
            raise InvalidParameterError("--lag sets the lag of the unsteady lift: it needs --aero unsteady")
        overrides["unsteady"] = UnsteadyLift(**lag)
    return get_preset(args.preset, **overrides)


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    """Add the wing's options to a command's parser: ``--preset``, ``--param NAME=VALUE`` and the lift law."""
    p.add_argument(
        "--preset",
        default="fig2",
        choices=sorted(PRESETS),
        help="parameter set of the paper's Section 5 (default: fig2)",
    )
    p.add_argument(
        "--param",
        action="append",
        type=parse_param,
        metavar="NAME=VALUE",
        help="override one nondimensional parameter, e.g. k1=0.2 (repeatable)",
    )
    p.add_argument(
        "--aero",
        default=None,
        choices=AERO_LAWS,
        help="lift law: the paper's (default), quasi-steady (the physical sign) or unsteady (the "
        "quasi-steady lift lagged by Wagner's function, 4 lag states)",
    )
    p.add_argument(
        "--lag",
        action="extend",
        nargs="+",
        type=parse_lag,
        metavar="NAME=VALUE",
        help="with --aero unsteady: a lag constant of phi(s) = 1 - A1 exp(-b1 s) - A2 exp(-b2 s) "
        "(A1, b1, A2, b2; Jones' 0.165, 0.0455, 0.335, 0.3), downwash_x, apparent_mass=true, "
        "lift_slope",
    )


def parse_spread(text: str) -> tuple[str, Any]:
    """``"k1=0.2"`` -> ``("k1", 0.2)``; ``"k1=0.8:1.2"`` -> ``("k1", [0.8, 1.2])`` (uniform factors)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or name not in WingParams.names():
        raise argparse.ArgumentTypeError(
            f"--uncertainty takes NAME=SPREAD or NAME=LO:HI with NAME one of "
            f"{', '.join(WingParams.names())}, got {text!r}"
        )
    try:
        if ":" in value:
            lo, hi = value.split(":", 1)
            return name, [float(lo), float(hi)]
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--uncertainty {name} needs a number or LO:HI, got {value!r}") from None


def _cmd_analyze(args: argparse.Namespace) -> int:
    from flutter_env.analysis import critical_speeds, flutter_speed_distribution

    params = params_from_args(args)
    if args.uncertainty:
        dist = flutter_speed_distribution(
            params, dict(args.uncertainty), args.samples, seed=args.seed, u_max=args.u_max, n_grid=args.n_grid
        )
        if args.json:
            print(
                json.dumps(
                    {**dist.to_dict(), "params": params.to_dict(), "uncertainty": dict(args.uncertainty)}, indent=2
                )
            )
            return 0
        q = dist.quantiles()
        print(
            f"preset {args.preset} ({params.aero} lift), {args.samples} draws of "
            + ", ".join(f"{k}: {v}" for k, v in args.uncertainty)
            + f" (seed {args.seed})"
        )
        print(f"  {'quantile':>9} " + " ".join(f"{x:>8.0%}" for x in q["q"]))
        for name in ("flutter_speed", "divergence_speed", "critical_speed"):
            cells = " ".join(f"{'>' + format(args.u_max, 'g'):>8}" if v is None else f"{v:8.4f}" for v in q[name])
            print(f"  {name[:-6]:>9} {cells}")
        nominal = critical_speeds(params, u_max=args.u_max, n_grid=args.n_grid)
        if nominal.critical_speed is not None:
            print(
                f"nominal wing: {nominal.instability} at u = {nominal.critical_speed:.6f}; draws without an "
                f"instability up to it: {_share_at(dist, nominal.critical_speed):.1%}"
            )
        return 0
    result = critical_speeds(params, u_max=args.u_max, n_grid=args.n_grid)
    if args.json:
        print(json.dumps({**result.to_dict(), "params": params.to_dict()}, indent=2))
    else:
        print(f"preset {args.preset}: {params}")
        print(result.summary())
    return 0


def _share_at(dist: Any, u: float) -> float:
    """Share of the draws without an instability at or below ``u``."""
    import numpy as np

    return float(np.mean(~(dist.critical_speed <= u)))


def _mapping_arg(kind: str) -> Callable[[str], tuple[str, float]]:
    """``"g1=10"`` -> ``("g1", 10.0)`` for --cubic-stiffness / --freeplay."""

    def parse(text: str) -> tuple[str, float]:
        name, sep, value = text.partition("=")
        try:
            return name.strip(), float(value) if sep else float("nan")
        except ValueError:
            raise argparse.ArgumentTypeError(f"{kind} takes SPRING=VALUE (e.g. g1=10), got {text!r}") from None

    return parse


def _cmd_lco(args: argparse.Namespace) -> int:
    import numpy as np

    from flutter_env.analysis import flutter_speed
    from flutter_env.lco import lco_diagram, plot_lco_diagram

    params = params_from_args(args)
    u_f = flutter_speed(params, u_max=10.0)
    if u_f is None:
        raise InvalidParameterError(f"this wing has no flutter speed below u = 10 ({params.aero} lift)")
    lo, hi = args.speed_range
    if not 0 < lo < hi:
        raise InvalidParameterError(f"--speed-range must be 0 < LOW < HIGH (factors of u_f), got {lo:g} {hi:g}")
    speeds = np.linspace(lo * u_f, hi * u_f, args.n_speeds)
    diagram = lco_diagram(
        params,
        speeds,
        cubic_stiffness=dict(args.cubic_stiffness or []) or None,
        freeplay=dict(args.freeplay or []) or None,
        lift=args.lift,
        stall_angle=args.stall_angle,
        coordinate=args.coordinate,
        t_end=args.t_end,
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = {**diagram.to_dict(), "flutter_speed": u_f, "params": params.to_dict()}
    (out / "lco.json").write_text(json.dumps(data, indent=2), encoding="utf-8")
    plot_lco_diagram(diagram, out / "lco.png")
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    up = diagram.up
    print(
        f"limit cycles of the {args.preset} wing ({params.aero} lift, lift curve {args.lift}), u_f = {u_f:.6f}; "
        f"amplitude of {args.coordinate} (rad) after t = {args.t_end:g}:"
    )
    print(f"  {'u':>8} {'u/u_f':>6} {'sweep up':>9} {'sweep down':>10} {'frequency':>9}")

    def cell(sweep: Any, i: int, value: float, width: int) -> str:  # a diverged run has no amplitude
        if sweep.failed[i]:
            return f"{'diverged':>{width}}"
        return f"{'-':>{width}}" if math.isnan(value) else f"{value:{width}.4f}"

    for i, u in enumerate(diagram.speeds):
        print(
            f"  {u:8.4f} {u / u_f:6.2f} {cell(up, i, up.amplitude[i], 9)} "
            f"{cell(diagram.down, i, diagram.down.amplitude[i], 10)} {cell(up, i, up.frequency[i], 9)}"
        )
    print(diagram.verdict())
    print(f"-> {out / 'lco.png'}, {out / 'lco.json'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from flutter_env.reproduce import reproduce

    results = reproduce(args.out, n_speeds=args.n_speeds)
    for r in results:
        cs = r.speeds
        print(
            f"{r.name}: flutter u_f = {cs.flutter_speed}, divergence u_div = "
            f"{cs.divergence_speed}, first: {cs.instability} -> {r.png}"
        )
    print(f"report: {args.out}/report.md")
    return 0


def add_commands(sub: Any) -> None:
    """Add ``analyze`` and ``reproduce`` to the subparsers ``sub``."""
    p = sub.add_parser(
        "analyze",
        help="critical speeds of a parameter set",
        description="Flutter and divergence speeds, onset frequency and the character of the critical mode.",
    )
    add_model_arguments(p)
    p.add_argument(
        "--u-max",
        type=number(low=0.0, high=1e6, low_open=True),
        default=5.0,
        help="largest flow speed examined (default 5)",
    )
    p.add_argument(
        "--n-grid",
        type=integer_arg(low=2, high=1_000_000),
        default=201,
        help="grid points used to bracket the crossings (default 201)",
    )
    p.add_argument(
        "--uncertainty",
        nargs="+",
        type=parse_spread,
        metavar="NAME=SPREAD",
        help="draw the wing: lognormal spreads (k1=0.2) or uniform factors (k1=0.8:1.2); prints the "
        "quantiles of the critical speeds",
    )
    p.add_argument(
        "--samples",
        type=integer_arg(low=1, high=1_000_000),
        default=2000,
        help="draws with --uncertainty (default 2000)",
    )
    p.add_argument("--seed", type=integer_arg(low=0), default=0, help="seed of the draws (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_analyze)

    p = sub.add_parser(
        "lco",
        help="limit cycles of the unlinearized wing: a bifurcation diagram by simulation",
        description="Limit-cycle amplitude and frequency versus flow speed (sweeps up and down, "
        "fresh starts), written as lco.png and lco.json into --out.",
    )
    add_model_arguments(p)
    p.add_argument("--lift", default="linear", choices=("linear", "stall"), help="lift curve (default linear)")
    p.add_argument(
        "--stall-angle",
        type=number(low=0.0, low_open=True, high=1.5),
        default=0.2,
        help="alpha_s of the stall curve, rad (default 0.2)",
    )
    p.add_argument(
        "--cubic-stiffness",
        nargs="+",
        type=_mapping_arg("--cubic-stiffness"),
        metavar="SPRING=KAPPA",
        help="nonlinear springs, e.g. g1=10 g2=10 (k (e + kappa e^3))",
    )
    p.add_argument(
        "--freeplay",
        nargs="+",
        type=_mapping_arg("--freeplay"),
        metavar="SPRING=DELTA",
        help="dead bands, rad, e.g. theta1=0.01",
    )
    p.add_argument("--coordinate", default="phi1", choices=("phi1", "phi2", "theta1", "theta2"))
    p.add_argument(
        "--speed-range",
        nargs=2,
        type=number(low=0.0, low_open=True),
        default=(0.8, 2.5),
        metavar=("LOW", "HIGH"),
        help="speeds as factors of the flutter speed (default 0.8 2.5)",
    )
    p.add_argument("--n-speeds", type=integer_arg(low=2, high=400), default=18)
    p.add_argument(
        "--t-end",
        type=number(low=0.0, low_open=True, high=1e5),
        default=1500.0,
        help="simulated time per speed (default 1500)",
    )
    p.add_argument("--out", default="results/lco", help="output folder (default results/lco)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_lco)

    p = sub.add_parser("reproduce", help="the paper's Figs. 2 and 3 and a comparison report")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--n-speeds", type=integer_arg(low=2, high=1_000_000), default=2501, help="flow speeds in 0..2.5 (default 2501)"
    )
    p.set_defaults(run=_cmd_reproduce)


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the command; a usage error is one line on stderr and exit status 2."""
    raw = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(raw)
    args.argv = raw
    try:
        return int(args.run(args))
    except (*USER_ERRORS, OSError) as exc:  # OSError: an unwritable or missing path, named by the OS
        parser.exit(2, f"{parser.prog} {args.command}: error: {exc}\n")
    return 0  # pragma: no cover - parser.exit raises


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flutter_env``: the model and analysis commands only (``flutter-env`` has them all)."""
    parser = argparse.ArgumentParser(
        prog="flutter-env",
        description="Flutter analysis of the Langthjem-Sugiyama "
        "two-plate wing (the model commands; `flutter-env` adds control and "
        "training).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_commands(sub)
    return run(parser, argv)
