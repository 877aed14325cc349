"""Subcommands of ``flutter-env`` implemented by the agents layer."""

from __future__ import annotations

from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add the agents' subcommands to the ``flutter-env`` subparsers ``sub``."""
