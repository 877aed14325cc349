"""``flutter-env benchmark``: every controller on matched seeded episodes.

- :mod:`~agents.benchmark.config`: benchmark sets of ``configs/benchmark.yml`` and their scenarios;
- :mod:`~agents.benchmark.controllers`: adapters (a learned policy's torque law, loading or training it);
- :mod:`~agents.benchmark.run`: the orchestration;
- :mod:`~agents.benchmark.report`, :mod:`~agents.benchmark.plots`: what a person reads.
"""

from agents.benchmark.config import BenchmarkSet, Scenario, load_benchmark
from agents.benchmark.run import run_benchmark

__all__ = ["BenchmarkSet", "Scenario", "load_benchmark", "run_benchmark"]
