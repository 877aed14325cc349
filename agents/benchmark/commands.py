"""The ``flutter-env benchmark`` and ``flutter-env report`` commands (their arguments and handlers).

Exit status of both: 0 when the store holds every cell of its set, :data:`INCOMPLETE` (3) when
cells are missing or failed (the report lists them), 2 for a usage error or an unreadable store,
130 when interrupted.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from flutter_env.commands import integer_arg
from flutter_env.errors import InvalidParameterError

__all__ = ["INCOMPLETE", "add_commands", "resume_command"]

#: The exit status of a run or a report whose store lacks cells (missing or failed).
INCOMPLETE = 3

_STATUS = (
    f"Exit status: 0 when every cell of the set is in the store; {INCOMPLETE} when cells are missing or "
    "failed (results.md lists them; --resume runs them); 2 for a usage error or an unreadable store; 130 "
    "when interrupted."
)


def resume_command(args: argparse.Namespace) -> str:
    """The command line that continues the benchmark run of ``args`` (every option its set depends on)."""
    words = ["flutter-env", "benchmark"]
    if args.config is not None:
        words += ["--config", str(args.config)]
    words += ["--set", args.set, "--out", str(args.out)]
    if args.episodes is not None:
        words += ["--episodes", str(args.episodes)]
    if args.workers:
        words += ["--workers", str(args.workers)]
    if args.ray_address is not None:
        words += ["--ray-address", args.ray_address]
    if getattr(args, "trust_config", False):
        words += ["--trust-config"]
    if getattr(args, "shard", None) is not None:
        words += ["--shard", args.shard]
    return shlex.join([*words, "--resume"])


def _status(folder: Path) -> int:
    """Print a one-line note on stderr and return :data:`INCOMPLETE` if the report says cells are absent."""
    status = json.loads((folder / "results.json").read_text(encoding="utf-8")).get("status") or {}
    if status.get("complete", True):
        return 0
    if status.get("expected") is None:
        print(f"incomplete: {status.get('note')}", file=sys.stderr)
    else:
        print(
            f"incomplete: {status['present']} of {status['expected']} cells in the store "
            f"({len(status['missing'])} not run, {len(status['failed'])} failed; listed in "
            f"{folder / 'results.md'})",
            file=sys.stderr,
        )
    return INCOMPLETE


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from agents.benchmark import load_benchmark, run_benchmark

    bset = load_benchmark(args.config, args.set, episodes=args.episodes, trust_config=args.trust_config)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError(f"--out {out} is a file, not a folder")
    try:
        from agents.benchmark.run import parse_shard

        shard = None if args.shard is None else parse_shard(args.shard)
        run_benchmark(bset, out, resume=args.resume, workers=args.workers, ray_address=args.ray_address, shard=shard)
    except KeyboardInterrupt:
        from agents.benchmark.store import ResultsStore

        kept = 0
        if (out / ResultsStore.FILE).is_file():
            try:
                kept = len(ResultsStore(out, readonly=True))
            except InvalidParameterError:
                kept = 0
        print(
            f"\ninterrupted: {kept} finished cells are kept in {out / ResultsStore.FILE}; continue with "
            f"{resume_command(args)}",
            file=sys.stderr,
        )
        return 130
    print((out / "results.md").read_text(encoding="utf-8"))
    return _status(out)


def _cmd_report(args: argparse.Namespace) -> int:
    from agents.benchmark.report import write_reports
    from agents.benchmark.store import ResultsStore

    folder = Path(args.dir)
    if args.merge:
        from agents.benchmark.store import merge_stores
        from agents.storage import exclusive_lock

        if folder.exists() and not folder.is_dir():
            raise InvalidParameterError(f"{folder} is a file, not a folder")
        with exclusive_lock(folder, "report --merge"):
            merge_stores(folder, list(args.merge), log=lambda line: print(line, file=sys.stderr))
    write_reports(folder, ResultsStore(folder, readonly=True))
    print((folder / "results.md").read_text(encoding="utf-8"))
    return _status(folder)


def add_commands(sub: Any) -> None:
    """Add ``benchmark`` and ``report`` to the subparsers ``sub``."""
    p = sub.add_parser(
        "benchmark",
        help="every controller on every track, on matched seeded episodes",
        description="Runs a benchmark set of configs/benchmark.yml: trains the learned controllers "
        "of each track (reusing complete runs), runs every cell on matched episodes, commits each "
        "finished cell to DIR/results.db and writes results.md, results.csv, results.json and the "
        "figures into --out. Progress: a line every few seconds at most (steps of the trainings, "
        "cells done), with the elapsed and the estimated remaining time. One benchmark at a time "
        "writes into a folder.",
        epilog=_STATUS,
    )
    p.add_argument("--config", default=None, help="benchmark sets (default: the shipped configs/benchmark.yml)")
    p.add_argument("--set", default="quick", help="benchmark set of the config (default quick)")
    p.add_argument("--out", default="results/benchmark", help="output folder")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the cells a killed or earlier run left undone (and rerun failed ones)",
    )
    p.add_argument("--episodes", type=integer_arg(low=1), default=None, help="override episodes per cell")
    p.add_argument(
        "--workers",
        type=integer_arg(low=0, high=256),
        default=0,
        help="run trainings and cells on a local Ray with this many CPUs (default 0: sequential)",
    )
    p.add_argument("--ray-address", default=None, help="submit the same tasks to an existing Ray cluster")
    p.add_argument(
        "--shard",
        default=None,
        metavar="K/N",
        help="run only shard K of N of the cells (one machine's share; merge the N stores with report --merge)",
    )
    p.add_argument(
        "--trust-config",
        action="store_true",
        help="the training configs may name any importable class (see docs/guide/trust.md)",
    )
    p.set_defaults(run=_cmd_benchmark)

    p = sub.add_parser(
        "report",
        help="rebuild a benchmark's tables and figures from its results store",
        description="Reads DIR/results.db (without writing to it, unless --merge) and rewrites results.md, "
        "results.csv, results.json and the figures. A store that lacks cells (a killed or running "
        "benchmark, failed cells) gives a report that lists them and marks the partial rows.",
        epilog=_STATUS,
    )
    p.add_argument("dir", help="output folder of flutter-env benchmark (with --merge: the merged store's folder)")
    p.add_argument(
        "--merge",
        nargs="+",
        metavar="STORE_DIR",
        default=None,
        help="first merge the stores of these folders (runs of the same config hash, e.g. on several machines) "
        "into DIR's store; stores of different configs are refused",
    )
    p.set_defaults(run=_cmd_report)
