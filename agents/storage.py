"""Nothing half-written is ever read: atomic files and run folders with a completion marker.

- :func:`write_text`, :func:`write_json`, :func:`write_bytes` write a temporary sibling and
  ``os.replace`` it into place, so a reader sees the old file or the new one, never a part;
  :func:`replacing` does the same for code that writes a path itself (``model.save(path)``,
  ``figure.savefig(path)``).
  The temporary's name carries the writing process's id: :func:`remove_stale_partials` removes
  those of processes that are gone (a SIGKILL leaves them), and a body that writes nothing
  (an early return) raises instead of landing an empty file.
- :func:`exclusive_lock` keeps a second process out of a folder that one is writing
  (an ``flock``, which the system releases when its holder dies, however it dies).
- :func:`provenance` names what produced a result: the version, the git commit, the machine and
  the libraries.
- A *run folder* is complete when its marker :data:`COMPLETE` exists, written last
  (:func:`mark_complete`); :func:`require_complete` names an incomplete folder and how to go
  on with it, and every command that reads a run calls it.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from flutter_env.errors import InvalidParameterError

__all__ = [
    "COMPLETE",
    "FolderLockedError",
    "IncompleteRunError",
    "exclusive_lock",
    "is_complete",
    "mark_complete",
    "provenance",
    "remove_stale_partials",
    "replacing",
    "require_complete",
    "write_bytes",
    "write_json",
    "write_text",
]

#: The file a run folder gets last, when everything else in it is written.
COMPLETE = "COMPLETE.json"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class IncompleteRunError(InvalidParameterError):
    """A run folder without its completion marker (interrupted, or still being written)."""


#: The end of every temporary name of :func:`replacing`.
PARTIAL = ".partial"


@contextlib.contextmanager
def replacing(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary does not exist until the body writes it: a body that writes nothing raises
    :class:`RuntimeError` (``path`` untouched), so that an early return never lands an empty file.
    On an exception (``KeyboardInterrupt`` included) the temporary file is removed and ``path``
    is untouched. ``suffix`` keeps an extension a writer insists on (``".zip"``, ``".png"``).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    ext = suffix if suffix is not None else target.suffix
    tmp_path = target.parent / f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}{ext}{PARTIAL}"
    try:
        yield tmp_path
        if not tmp_path.exists():
            raise RuntimeError(
                f"nothing was written for {target} (the writer returned without writing its "
                "temporary file); the old file, if any, is kept"
            )
        os.chmod(tmp_path, 0o666 & ~_umask())  # what a plain open() would give
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_partials(folder: str | Path) -> list[Path]:
    """Remove the temporaries of :func:`replacing` in ``folder`` whose writing process is gone; returns them."""
    removed = []
    for tmp in Path(folder).glob(f".*{PARTIAL}"):
        parts = tmp.name.rsplit(PARTIAL, 1)[0].split(".")
        pid_text = next((p.split("-")[0] for p in reversed(parts) if "-" in p and p.split("-")[0].isdigit()), None)
        if pid_text is None or not _alive(int(pid_text)):  # no pid: written by an older version, long gone
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
                removed.append(tmp)
    return removed


class FolderLockedError(InvalidParameterError):
    """Another live process holds the folder's lock (the message names it and what to do)."""


@contextlib.contextmanager
def exclusive_lock(folder: str | Path, what: str = "process") -> Iterator[Path]:
    """Hold ``folder/.lock`` for the block, or raise :class:`FolderLockedError` if a live process holds it.

    An ``flock``: the system releases it when the holder exits or is killed, so a lock is never stale;
    the file keeps the holder's pid and start time for the message. Without ``fcntl`` (Windows) no lock is taken.
    """
    path = Path(folder) / ".lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield path
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip() or "another process"
            raise FolderLockedError(
                f"{folder} is in use by {holder}: wait for that {what} to end, or choose another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} (started {time.strftime('%Y-%m-%dT%H:%M:%S%z')})\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the flock


def provenance() -> dict[str, Any]:
    """What produced a result: flutter-env's version, its git commit (if a checkout), the machine, the libraries."""
    import importlib.metadata as md
    import platform
    import subprocess

    import flutter_env

    out: dict[str, Any] = {"flutter_env": flutter_env.__version__, "git_commit": None, "git_dirty": None}
    source = Path(flutter_env.__file__).resolve().parent.parent
    checkout = (source / ".git").exists() and (source / "pyproject.toml").is_file()  # not a site-packages in a repo
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        run: dict[str, Any] = {"cwd": source, "capture_output": True, "text": True, "timeout": 10}
        head = subprocess.run(["git", "rev-parse", "HEAD"], **run) if checkout else None
        if head is not None and head.returncode == 0:
            out["git_commit"] = head.stdout.strip()
            status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], **run)
            out["git_dirty"] = bool(status.stdout.strip()) if status.returncode == 0 else None
    out["machine"] = {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
    libs = {}
    for name in ("numpy", "scipy", "gymnasium", "control", "torch", "stable-baselines3", "sb3-contrib"):
        try:
            libs[name] = md.version(name)
        except md.PackageNotFoundError:
            libs[name] = None
    out["libraries"] = libs
    out["recorded"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return out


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
        raise IncompleteRunError(f"{path} is an incomplete {what} (interrupted or still running: no {COMPLETE}){hint}")
    return path
