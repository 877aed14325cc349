"""Benchmark of the eigen-analysis (issue #2): both sides measured in this run.

1. ``eigen_sweep`` over 10,001 flow speeds (state matrices, one batched
   eigenvalue call, branch tracking, frequency and damping) against a bare
   ``numpy.linalg.eigvals`` call on the same stack of state matrices.
   Target: ratio <= 1.5. The mode character (energy shares, computed on first
   access of ``.dof_energy``) is timed on top and its ratio printed too.
2. ``flutter_speed`` to a 1e-12 bracket. Target: <= 5 ms.

Each figure is the median of ``--repeat`` runs. Run: ``python scripts/bench_analysis.py``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from flutter_env.analysis import eigen_sweep, flutter_speed
from flutter_env.model import state_matrix
from flutter_env.params import get_preset


def median_seconds(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Median wall time of each function, the runs interleaved so that drifts hit all alike."""
    for fn in fns.values():
        fn()  # warm-up
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="fig2")
    parser.add_argument("--n-speeds", type=int, default=10_001)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()

    params = get_preset(args.preset)
    u = np.linspace(0.0, 2.5, args.n_speeds)
    stack = state_matrix(params, u)

    t = median_seconds(
        {
            "eigvals": lambda: np.linalg.eigvals(stack),
            "sweep": lambda: eigen_sweep(params, u),
            "modes": lambda: eigen_sweep(params, u).dof_energy,
        },
        args.repeat,
    )
    t_eigvals, t_sweep, t_modes = t["eigvals"], t["sweep"], t["modes"]
    print(f"preset {args.preset}, {args.n_speeds} flow speeds, median of {args.repeat} runs")
    print(f"  numpy.linalg.eigvals on the stack           {t_eigvals * 1e3:8.2f} ms")
    print(
        f"  eigen_sweep: matrices, eigenvalues, tracking,"
        f"\n    frequency, damping                        {t_sweep * 1e3:8.2f} ms"
        f"   ratio {t_sweep / t_eigvals:.2f}   (target <= 1.5)"
    )
    print(f"  eigen_sweep + mode character (.dof_energy)  {t_modes * 1e3:8.2f} ms   ratio {t_modes / t_eigvals:.2f}")

    t_flutter = median_seconds({"f": lambda: flutter_speed(params)}, max(args.repeat, 50))["f"]
    print(
        f"  flutter_speed to 1e-12 (u_f = {flutter_speed(params):.12f})"
        f" {t_flutter * 1e3:8.2f} ms   ratio to 5 ms {t_flutter / 5e-3:.2f}   (target <= 1)"
    )


if __name__ == "__main__":
    main()
