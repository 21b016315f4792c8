"""The executor interface: how a stage runs its independent per-item work.

A stage builds a stream of picklable tasks and a top-level function, and asks an executor for the
results, in any order::

    for result in executor.imap_unordered(fn, tasks):
        ...  # the driver (this process) records results and writes manifests

The driver alone writes manifests, so an executor only has to run ``fn(task)`` somewhere and hand the
return value back. ``LocalExecutor`` runs in-process (``workers=1``) or on a process pool with a bounded
number of tasks in flight (back-pressure: the task stream is consumed lazily). A distributed engine
(Ray, issue 7) plugs in by implementing the same method.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Runs ``fn`` over ``tasks``; yields each result as soon as it is ready (order not guaranteed)."""

    workers: int

    def imap_unordered(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]: ...


def _init_worker() -> None:
    # One process per core: keep BLAS/OpenMP pools from oversubscribing the machine.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


class LocalExecutor:
    """In-process (``workers <= 1``) or a spawn-started process pool with at most ``in_flight`` tasks queued."""

    def __init__(self, workers: int = 1, in_flight: int | None = None):
        self.workers = max(1, int(workers))
        self.in_flight = in_flight or 4 * self.workers

    def imap_unordered(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]:
        if self.workers == 1:
            for task in tasks:
                yield fn(task)
            return
        ctx = mp.get_context("spawn")  # fork after threads (tqdm, pyarrow) is unsafe
        with cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker) as pool:
            pending: set[cf.Future[Any]] = set()
            it = iter(tasks)
            exhausted = False
            while True:
                while not exhausted and len(pending) < self.in_flight:
                    try:
                        pending.add(pool.submit(fn, next(it)))
                    except StopIteration:
                        exhausted = True
                if not pending:
                    return
                done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()


def make_executor(kind: str = "local", workers: int = 1, **kwargs: Any) -> Executor:
    """Executor by name (``local``; ``ray`` arrives with issue 7)."""
    if kind == "local":
        return LocalExecutor(workers, **kwargs)
    from mov3d.errors import Mov3dError

    raise Mov3dError(f"unknown executor {kind!r}; available: local")
