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
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from flutter_env.errors import USER_ERRORS
from flutter_env.params import AERO_LAWS, PRESETS, WingParams, get_preset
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


def params_from_args(args: argparse.Namespace) -> WingParams:
    """The preset of ``--preset`` with every ``--param`` and ``--aero`` applied (validated)."""
    overrides: dict[str, Any] = dict(args.param or [])
    if getattr(args, "aero", None) is not None:
        overrides["aero"] = args.aero
    return get_preset(args.preset, **overrides)


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="fig2", choices=sorted(PRESETS),
                   help="parameter set of the paper's Section 5 (default: fig2)")  # fmt: skip
    p.add_argument("--param", action="append", type=parse_param, metavar="NAME=VALUE",
                   help="override one nondimensional parameter, e.g. k1=0.2 (repeatable)")  # fmt: skip
    p.add_argument("--aero", default=None, choices=AERO_LAWS,
                   help="lift law: the paper's (default) or quasi-steady (the physical sign)")  # fmt: skip


def parse_spread(text: str) -> tuple[str, Any]:
    """``"k1=0.2"`` -> ``("k1", 0.2)``; ``"k1=0.8:1.2"`` -> ``("k1", [0.8, 1.2])`` (uniform factors)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or name not in WingParams.names():
        raise argparse.ArgumentTypeError(f"--uncertainty takes NAME=SPREAD or NAME=LO:HI with NAME one of "
                                         f"{', '.join(WingParams.names())}, got {text!r}")  # fmt: skip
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
        dist = flutter_speed_distribution(params, dict(args.uncertainty), args.samples, seed=args.seed,
                                          u_max=args.u_max, n_grid=args.n_grid)  # fmt: skip
        if args.json:
            print(json.dumps({**dist.to_dict(), "params": params.to_dict(), "uncertainty": dict(args.uncertainty)},
                             indent=2))  # fmt: skip
            return 0
        q = dist.quantiles()
        print(f"preset {args.preset} ({params.aero} lift), {args.samples} draws of "
              + ", ".join(f"{k}: {v}" for k, v in args.uncertainty) + f" (seed {args.seed})")
        print(f"  {'quantile':>9} " + " ".join(f"{x:>8.0%}" for x in q["q"]))
        for name in ("flutter_speed", "divergence_speed", "critical_speed"):
            cells = " ".join(f"{'>' + format(args.u_max, 'g'):>8}" if v is None else f"{v:8.4f}" for v in q[name])
            print(f"  {name[:-6]:>9} {cells}")
        nominal = critical_speeds(params, u_max=args.u_max, n_grid=args.n_grid)
        if nominal.critical_speed is not None:
            print(f"nominal wing: {nominal.instability} at u = {nominal.critical_speed:.6f}; draws without an "
                  f"instability up to it: {_share_at(dist, nominal.critical_speed):.1%}")  # fmt: skip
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


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from flutter_env.reproduce import reproduce

    results = reproduce(args.out, n_speeds=args.n_speeds)
    for r in results:
        cs = r.speeds
        print(f"{r.name}: flutter u_f = {cs.flutter_speed}, divergence u_div = "
              f"{cs.divergence_speed}, first: {cs.instability} -> {r.png}")  # fmt: skip
    print(f"report: {args.out}/report.md")
    return 0


def add_commands(sub: Any) -> None:
    """Add ``analyze`` and ``reproduce`` to the subparsers ``sub``."""
    p = sub.add_parser("analyze", help="critical speeds of a parameter set",
                       description="Flutter and divergence speeds, onset frequency and "
                       "the character of the critical mode.")  # fmt: skip
    add_model_arguments(p)
    p.add_argument("--u-max", type=number(low=0.0, high=1e6, low_open=True), default=5.0,
                   help="largest flow speed examined (default 5)")  # fmt: skip
    p.add_argument("--n-grid", type=integer_arg(low=2, high=1_000_000), default=201,
                   help="grid points used to bracket the crossings (default 201)")  # fmt: skip
    p.add_argument("--uncertainty", nargs="+", type=parse_spread, metavar="NAME=SPREAD",
                   help="draw the wing: lognormal spreads (k1=0.2) or uniform factors (k1=0.8:1.2); prints the "
                   "quantiles of the critical speeds")  # fmt: skip
    p.add_argument("--samples", type=integer_arg(low=1, high=1_000_000), default=2000,
                   help="draws with --uncertainty (default 2000)")  # fmt: skip
    p.add_argument("--seed", type=integer_arg(low=0), default=0, help="seed of the draws (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_analyze)

    p = sub.add_parser("reproduce", help="the paper's Figs. 2 and 3 and a comparison report")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--n-speeds", type=integer_arg(low=2, high=1_000_000), default=2501,
                   help="flow speeds in 0..2.5 (default 2501)")  # fmt: skip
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
    parser = argparse.ArgumentParser(prog="flutter-env", description="Flutter analysis of the Langthjem-Sugiyama "
                                     "two-plate wing (the model commands; `flutter-env` adds control and "
                                     "training).")  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_commands(sub)
    return run(parser, argv)
