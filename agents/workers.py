"""Run a list of independent tasks through one function: in this process, or as Ray tasks.

The one place that knows Ray. A *task* is any picklable value (a dict of plain data, say) and
``fn(task)`` a module-level function (Ray pickles it by reference). :func:`iterate_tasks`
yields ``(task, result)`` pairs as the tasks finish; a task that raised yields a
:class:`TaskError` (an exception naming the task, with the worker's traceback) instead of
its result, and the other tasks still run. :func:`run_tasks` collects them in the order
of the tasks.

- ``workers=0`` (the default): one after the other in this process, no Ray needed;
- ``workers=N``: a local Ray with ``N`` CPUs, one CPU per task;
- ``ray_address="HOST:PORT"`` (or ``"auto"``): the same tasks on an existing Ray cluster,
  whose nodes must have ``flutter-env`` installed.

Every task runs with one thread for torch and the BLAS libraries: the learners here are
small MLPs, and more threads per task only oversubscribe the cores that the other tasks use.
Ray is optional (``pip install 'flutter-env[distributed]'``) and imported only when asked for.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from flutter_env.errors import InvalidParameterError, require

__all__ = ["TaskError", "describe_task", "iterate_tasks", "node_id", "run_tasks"]

T = TypeVar("T")
R = TypeVar("R")

#: Environment variables that cap the thread pools of the numeric libraries in a task.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class TaskError(RuntimeError):
    """A task failed: the message names the task; ``cause`` is the exception's text, ``traceback`` the worker's."""

    def __init__(self, task: Any, cause: str, worker_traceback: str = "") -> None:
        super().__init__(f"{describe_task(task)}: {cause}")
        self.task = task
        self.cause = cause
        self.traceback = worker_traceback


def describe_task(task: Any) -> str:
    """A short name of a task: its ``describe()``, its ``"name"``, or its short repr."""
    if hasattr(task, "describe") and callable(task.describe):
        return str(task.describe())
    if isinstance(task, dict) and "name" in task:
        return str(task["name"])
    text = repr(task)
    return text if len(text) <= 160 else text[:157] + "..."


def node_id() -> str | None:
    """The id of the Ray node this code runs on (a task's worker, or a driver connected to a cluster); ``None``
    outside Ray (Ray is not imported for it)."""
    ray = sys.modules.get("ray")
    if ray is None:
        return None
    try:
        return str(ray.get_runtime_context().get_node_id()) if ray.is_initialized() else None
    except Exception:  # an uninitialized or shutting-down worker has no node to name
        return None


def limit_threads(threads: int = 1) -> None:
    """Cap torch's and the BLAS libraries' threads in this process (torch only if it is imported already).

    The environment variables reach the processes started from here; the BLAS libraries already loaded
    read them only when they load, so their running pools are capped through ``threadpoolctl``. (With
    two BLAS threads on two cores of which the other is busy, every small product, such as a 2 x 2
    ``scipy.linalg.expm``, waited about 8 ms for the second thread: 200 times its 0.04 ms.)"""
    from threadpoolctl import threadpool_limits

    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    threadpool_limits(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def _call(fn: Callable[[Any], Any], task: Any, threads: int) -> tuple[str, Any, str]:
    """Run one task; ``("ok", result, "")`` or ``("error", message, traceback)`` (never raises an Exception)."""
    limit_threads(threads)
    try:
        return "ok", fn(task), ""
    except Exception as exc:  # the task's failure is data for the caller; KeyboardInterrupt still propagates
        return "error", f"{type(exc).__name__}: {exc}", traceback.format_exc()


def _outcome(task: Any, packed: tuple[str, Any, str]) -> Any:
    status, value, tb = packed
    return value if status == "ok" else TaskError(task, value, tb)


def iterate_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    workers: int | None = 0,
    ray_address: str | None = None,
    threads: int = 1,
) -> Iterator[tuple[T, R | TaskError]]:
    """Yield ``(task, fn(task))`` for every task as it finishes (a :class:`TaskError` for a failed one).

    Parameters
    ----------
    fn:
        A module-level function of one task.
    tasks:
        Picklable task specifications.
    workers:
        ``0`` or ``None``: sequential in this process; ``N >= 1``: a local Ray with ``N`` CPUs.
    ray_address:
        Submit to this existing Ray cluster instead (``workers`` is then ignored).
    threads:
        Threads per task for torch and BLAS (>= 1).
    """
    tasks = list(tasks)
    if threads < 1:
        raise InvalidParameterError(f"threads must be >= 1, got {threads}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise InvalidParameterError(f"workers must be an integer >= 0 (0: sequential), got {workers!r}")
    if ray_address is None and not workers:
        for task in tasks:
            yield task, _outcome(task, _call(fn, task, threads))
        return
    yield from _iterate_ray(fn, tasks, workers or 0, ray_address, threads)


def _iterate_ray(
    fn: Callable[[Any], Any], tasks: list[Any], workers: int, ray_address: str | None, threads: int
) -> Iterator[tuple[Any, Any]]:
    require("ray", "distributed")
    import ray

    env_vars = {name: str(threads) for name in THREAD_VARIABLES}
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "runtime_env": {"env_vars": env_vars},
        }
        if ray_address is not None:
            ray.init(address=ray_address, **kwargs)
        else:
            ray.init(num_cpus=workers, **kwargs)
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(_call)
    pending = {remote.remote(fn, task, threads): task for task in tasks}
    try:
        while pending:
            done: list[Any] = []
            while not done:  # a bounded wait, so that SIGINT reaches Python between two waits
                done, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            ref = done[0]
            task = pending.pop(ref)
            try:
                packed = ray.get(ref)
            except Exception as exc:  # the worker itself died (killed, out of memory): name the task
                packed = ("error", f"worker failed: {type(exc).__name__}: {exc}", "")
            yield task, _outcome(task, packed)
    finally:
        for ref in pending:  # interrupted (KeyboardInterrupt, or the consumer stopped): stop the rest
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    workers: int | None = 0,
    ray_address: str | None = None,
    threads: int = 1,
) -> list[R | TaskError]:
    """The results of :func:`iterate_tasks` in the order of ``tasks``."""
    tasks = list(tasks)
    results: dict[int, Any] = {}
    index = {id(t): i for i, t in enumerate(tasks)}
    for task, result in iterate_tasks(fn, tasks, workers=workers, ray_address=ray_address, threads=threads):
        results[index[id(task)]] = result
    return [results[i] for i in range(len(tasks))]
