"""Command-line interface: ``flutter-env <command>`` (or ``python -m flutter_env <command>``).

Each command is a thin wrapper around an importable function. Commands that
need controllers or training import :mod:`agents` lazily, so the model and
analysis commands work without the ``train`` extra.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from flutter_env.params import PRESETS, WingParams, get_preset

__all__ = ["build_parser", "main"]


class CLIError(Exception):
    """A user error to report as ``flutter-env <cmd>: error: ...`` with exit status 2."""


def parse_param(text: str) -> tuple[str, float]:
    """``"k1=0.2"`` -> ``("k1", 0.2)``, with the allowed names in the error."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep:
        raise argparse.ArgumentTypeError(f"--param takes NAME=VALUE, got {text!r}")
    if name not in WingParams.names():
        raise argparse.ArgumentTypeError(
            f"unknown parameter {name!r}; known: {', '.join(WingParams.names())}"
        )
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name} needs a number, got {value!r}") from None


def params_from_args(args: argparse.Namespace) -> WingParams:
    """The preset of ``--preset`` with every ``--param`` applied (validated)."""
    try:
        return get_preset(args.preset, **dict(args.param or []))
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from None


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="fig2", choices=sorted(PRESETS),
                   help="parameter set of the paper's Section 5 (default: fig2)")  # fmt: skip
    p.add_argument("--param", action="append", type=parse_param, metavar="NAME=VALUE",
                   help="override one nondimensional parameter, e.g. k1=0.2 (repeatable)")  # fmt: skip


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def _cmd_analyze(args: argparse.Namespace) -> int:
    from flutter_env.analysis import critical_speeds

    params = params_from_args(args)
    try:
        result = critical_speeds(params, u_max=args.u_max, n_grid=args.n_grid)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if args.json:
        print(json.dumps({**result.to_dict(), "params": params.to_dict()}, indent=2))
    else:
        print(f"preset {args.preset}: {params}")
        print(result.summary())
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from flutter_env.reproduce import reproduce

    results = reproduce(args.out, n_speeds=args.n_speeds)
    for r in results:
        cs = r.speeds
        print(f"{r.name}: flutter u_f = {cs.flutter_speed}, divergence u_div = "
              f"{cs.divergence_speed}, first: {cs.instability} -> {r.png}")  # fmt: skip
    print(f"report: {args.out}/report.md")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flutter-env",
        description="Flutter analysis and control benchmark of the Langthjem-Sugiyama "
        "two-plate wing.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("analyze", help="critical speeds of a parameter set",
                       description="Flutter and divergence speeds, onset frequency and "
                       "the character of the critical mode.")  # fmt: skip
    add_model_arguments(p)
    p.add_argument("--u-max", type=positive_float, default=5.0,
                   help="largest flow speed examined (default 5)")  # fmt: skip
    p.add_argument("--n-grid", type=int, default=201,
                   help="grid points used to bracket the crossings (default 201)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_analyze)

    p = sub.add_parser("reproduce", help="the paper's Figs. 2 and 3 and a comparison report")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--n-speeds", type=int, default=2501, help="flow speeds in 0..2.5")
    p.set_defaults(run=_cmd_reproduce)

    _add_agent_commands(sub)
    return parser


def _add_agent_commands(sub: Any) -> None:
    """Subcommands implemented in :mod:`agents`; their heavy imports happen only when one runs."""
    import importlib.util

    if importlib.util.find_spec("agents.cli") is None:
        return
    from agents.cli import register

    register(sub)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(raw)
    args.argv = raw
    try:
        return int(args.run(args))
    except CLIError as exc:
        parser.exit(2, f"flutter-env {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
