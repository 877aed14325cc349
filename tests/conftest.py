"""Shared test settings: headless rendering, Agg backend, warnings as errors from our code."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame "human" rendering without a display
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import flutter_env  # noqa: F401  (registers TwoPlateWing-v0)
