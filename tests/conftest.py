"""Shared test settings: headless rendering, Agg backend, warnings as errors from our code."""

from __future__ import annotations

import os

# one BLAS thread: the matrices here are small, and OpenBLAS threads on two busy cores only wait for each other
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame "human" rendering without a display
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import flutter_env  # noqa: F401  (registers TwoPlateWing-v0)
