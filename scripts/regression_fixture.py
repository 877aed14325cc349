"""Regenerate the regression fixture ``tests/data/regression.npz`` from the code of this checkout.

The cases, the recording and the comparison are those of ``tests/test_regression.py`` (imported
from there, so that the fixture and the test can never record differently); this script runs every
case and writes the arrays, compressed, with a ``__meta__`` entry: the cases' configurations and
calls, the commit (``git describe --always --dirty``) and the numpy version.

Regenerate only for a deliberate change of behaviour (the dynamics, the reward, the random
streams, the cases), in its own commit with a CHANGELOG.md line saying what changed and why;
never to make a refactor's deviation pass (``tests/test_regression.py`` says more).

    python scripts/regression_fixture.py            # all cases, the slow benchmark tracks included
    python scripts/regression_fixture.py --check    # compare this checkout with the file, write nothing
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # (as tests/conftest.py: the tests run with one BLAS thread)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_regression as regression  # noqa: E402  (the test module is the single definition of the cases)


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=regression.FIXTURE, help="the file to write (default: %(default)s)")
    parser.add_argument("--check", action="store_true", help="compare with --out instead of writing it")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    cases, meta = regression.generate()
    meta["commit"], meta["numpy"] = _commit(), np.__version__
    if args.check:
        old, old_meta = regression.read(args.out)
        problems = 0
        for name, new in cases.items():
            entry = old_meta["cases"].get(name, {})
            lines = regression.compare(
                name,
                old.get(name, {}),
                new,
                events=entry.get("events"),
                new_events=meta["cases"][name].get("events"),
                loop=not name.startswith(("single/", "vector/")),
            )
            problems += bool(lines)
            if lines:
                print("\n".join(lines))
        print(f"{len(cases)} cases, {problems} differ ({time.perf_counter() - t0:.1f} s)")
        return 1 if problems else 0
    regression.write(args.out, cases, meta)
    print(
        f"wrote {args.out}: {len(cases)} cases, {args.out.stat().st_size} bytes "
        f"({time.perf_counter() - t0:.1f} s, from {meta['commit']})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
