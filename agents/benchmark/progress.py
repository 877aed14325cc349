"""Progress lines of the benchmark's long phases: how far, for how long, and about how much longer.

:class:`Progress` prints ``what done/total unit (share) | extra | elapsed | remaining ~`` at most
once every ``every`` seconds (and always at the end), so that a CI log gets a line every few
seconds, not one per step. The estimate of the remaining time is the elapsed time scaled by
what is left (``elapsed * (total - done) / done``).

:class:`TrainingWatch` follows the trainings in flight: each training task writes its step
count to a small JSON file (:func:`step_reporter`, an SB3 callback made in the worker) and a
thread of the benchmark process reads them, so that the steps show while a training runs,
whether it runs in this process or in a local Ray worker.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["Progress", "TrainingWatch", "duration", "step_reporter"]


def duration(seconds: float) -> str:
    """``"42 s"``, ``"3 min 05 s"``, ``"2 h 07 min"``."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


def _count(n: float) -> str:
    n = int(n)
    return f"{n / 1e6:.2f}M" if n >= 10**6 else (f"{n / 1e3:.1f}k" if n >= 10**4 else str(n))


class Progress:
    """Throttled progress lines of one phase (see the module docstring).

    Parameters
    ----------
    what:
        The phase's name at the start of each line (``"cells"``, ``"training"``).
    total:
        How many units the phase has (it may shrink: :meth:`drop`).
    unit:
        Printed after the counts (``"steps"``); empty for plain counts.
    log:
        Where the lines go.
    every:
        Seconds between two lines at least (0: a line at every update).
    clock:
        The time source (a test's fake clock).
    """

    def __init__(
        self,
        what: str,
        total: float,
        *,
        unit: str = "",
        log: Callable[[str], None] = print,
        every: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.what, self.total, self.unit, self.log, self.every, self.clock = what, float(total), unit, log, every, clock
        self.start = clock()
        self.done = 0.0
        self._last: float | None = None
        self._lock = threading.Lock()

    def drop(self, units: float) -> None:
        """Take ``units`` out of the total (work that turned out not to be needed: a reused training)."""
        with self._lock:
            self.total = max(0.0, self.total - units)

    def line(self, extra: str = "") -> str:
        """The current line."""
        elapsed = self.clock() - self.start
        share = self.done / self.total if self.total else 1.0
        unit = f" {self.unit}" if self.unit else ""
        fmt = _count if self.unit else (lambda n: str(int(n)))
        parts = [f"{self.what} {fmt(self.done)}/{fmt(self.total)}{unit} ({share:.0%})"]
        if extra:
            parts.append(extra)
        parts.append(f"elapsed {duration(elapsed)}")
        if self.done >= self.total:
            parts.append("done")
        elif self.done > 0:
            parts.append(f"remaining ~{duration(elapsed * (self.total - self.done) / self.done)}")
        else:
            parts.append("remaining: unknown yet")
        return " | ".join(parts)

    def update(self, done: float, extra: str = "", *, force: bool = False) -> bool:
        """Record ``done`` units; print a line if ``every`` seconds have passed (or ``force``); True if printed."""
        with self._lock:
            self.done = min(float(done), self.total) if self.total else float(done)
            now = self.clock()
            if not force and self._last is not None and now - self._last < self.every:
                return False
            self._last = now
            text = self.line(extra)
        self.log(text)
        return True


def step_reporter(path: str | Path, total: int, every: float = 2.0) -> Any:
    """An SB3 callback that writes ``{"timesteps": n, "total": total}`` to ``path`` every ``every`` seconds."""
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.storage import write_json

    class StepReporter(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last = 0.0

        def _write(self) -> None:
            with contextlib.suppress(OSError):
                write_json(Path(path), {"timesteps": int(self.model.num_timesteps), "total": int(total)}, indent=None)

        def _on_step(self) -> bool:
            now = time.monotonic()
            if now - self.last >= every:
                self.last = now
                self._write()
            return True

        def _on_training_end(self) -> None:
            self._write()

    return StepReporter()


class TrainingWatch:
    """A thread that, every ``every`` seconds, adds the steps of the trainings in flight to a :class:`Progress`.

    ``files`` maps a task's key to its progress file; :meth:`finished` moves a task to the done
    ones with its full budget (or drops the budget of a reused one).
    """

    def __init__(self, progress: Progress, files: dict[Any, Path], budgets: dict[Any, int], every: float) -> None:
        self.progress, self.files, self.budgets, self.every = progress, files, budgets, every
        self.completed: dict[Any, int] = {}
        self.count = len(files)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="benchmark-progress", daemon=True)

    def _steps(self) -> float:
        total = float(sum(self.completed.values()))
        for key, path in list(self.files.items()):
            if key in self.completed:
                continue
            with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
                total += min(int(json.loads(path.read_text())["timesteps"]), self.budgets[key])
        return total

    def extra(self) -> str:
        return f"{len(self.completed)} of {self.count} runs finished"

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self.progress.update(self._steps(), self.extra())

    def __enter__(self) -> TrainingWatch:
        for path in self.files.values():
            path.parent.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        self._thread.start()
        return self

    def finished(self, key: Any, reused: bool) -> None:
        if reused:
            self.progress.drop(self.budgets[key])
            self.completed[key] = 0
        else:
            self.completed[key] = self.budgets[key]
        self.progress.update(self._steps(), self.extra(), force=len(self.completed) == self.count)

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for path in self.files.values():
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        for folder in {path.parent for path in self.files.values()}:
            with contextlib.suppress(OSError):  # not empty (another run's files) or gone: leave it
                folder.rmdir()
