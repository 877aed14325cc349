"""Nothing half-written is ever read: atomic files and run folders with a completion marker.

- :func:`write_text`, :func:`write_json`, :func:`write_bytes` write a temporary sibling and
  ``os.replace`` it into place, so a reader sees the old file or the new one, never a part;
  :func:`replacing` does the same for code that writes a path itself (``model.save(path)``,
  ``figure.savefig(path)``).
- A *run folder* is complete when its marker :data:`COMPLETE` exists, written last
  (:func:`mark_complete`); :func:`require_complete` names an incomplete folder and how to go
  on with it, and every command that reads a run calls it.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from flutter_env.errors import InvalidParameterError

__all__ = ["COMPLETE", "IncompleteRunError", "is_complete", "mark_complete", "replacing", "require_complete",
           "write_bytes", "write_json", "write_text"]

#: The file a run folder gets last, when everything else in it is written.
COMPLETE = "COMPLETE.json"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class IncompleteRunError(InvalidParameterError):
    """A run folder without its completion marker (interrupted, or still being written)."""


@contextlib.contextmanager
def replacing(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On an exception (``KeyboardInterrupt`` included) the temporary file is removed and ``path``
    is untouched. ``suffix`` keeps an extension a writer insists on (``".zip"``, ``".png"``).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=(suffix if suffix is not None else target.suffix) +
                               ".partial", dir=target.parent)  # fmt: skip
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with contextlib.suppress(FileNotFoundError):  # mkstemp's 0600 -> what a plain open() would give
            os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a temporary sibling, flushed and synced, then renamed)."""
    with replacing(path) as tmp:
        with tmp.open("wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, data: Any, indent: int | None = 2) -> None:
    """Write ``data`` as JSON with a final newline to ``path`` atomically."""
    write_text(path, json.dumps(data, indent=indent) + "\n")


def is_complete(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds its completion marker (written last)."""
    return (Path(run_dir) / COMPLETE).is_file()


def mark_complete(run_dir: str | Path, **facts: Any) -> None:
    """Write the completion marker (last, atomically) with a timestamp and ``facts``."""
    write_json(Path(run_dir) / COMPLETE, {"completed": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **facts})


def require_complete(run_dir: str | Path, what: str = "run folder", resume_hint: str | None = None) -> Path:
    """``run_dir`` if it is a complete run folder; otherwise an error that names its state."""
    path = Path(run_dir)
    if not path.exists():
        raise InvalidParameterError(f"{path} does not exist")
    if not path.is_dir():
        raise InvalidParameterError(f"{path} is a file, not a {what}")
    if not is_complete(path):
        hint = f"; {resume_hint}" if resume_hint else ""
        raise IncompleteRunError(f"{path} is an incomplete {what} (interrupted or still running: no {COMPLETE})"
                                 f"{hint}")  # fmt: skip
    return path
