"""One thread per process for the numeric libraries where the project runs its own work."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_limit_threads_caps_the_running_blas_pool() -> None:
    """The BLAS library that numpy loaded reads ``OPENBLAS_NUM_THREADS`` only at its load: ``limit_threads`` caps
    its running pool as well (in a fresh process whose pool has more threads than one, if this host has them)."""
    code = textwrap.dedent(
        """
        import os
        for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.pop(name, None)
        import numpy, scipy.linalg  # noqa: F401  (loads the BLAS library with its default pool)
        from threadpoolctl import threadpool_info
        from agents.workers import limit_threads

        before = max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
        limit_threads(1)
        after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
        print(before, max(after), os.environ["OPENBLAS_NUM_THREADS"])
        """
    )
    env = {k: v for k, v in __import__("os").environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, check=True)
    before, after, variable = out.stdout.split()
    assert int(before) >= 1 and int(after) == 1 and variable == "1", out.stdout
