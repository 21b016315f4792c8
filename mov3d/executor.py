"""The executor interface: how a stage runs its independent per-item work.

A stage builds a stream of picklable tasks and a top-level function, and asks an executor for the
results, in any order::

    for result in executor.imap_unordered(fn, tasks, on_progress=bar.update):
        ...  # the driver (this process) records results and writes manifests

A task that covers many items (a render shard holds many clouds) calls ``report_progress(n)`` as it goes;
the executor forwards those counts to ``on_progress`` in the driver, so progress bars move per item.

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

    def imap_unordered(self, fn: Callable[[T], R], tasks: Iterable[T],
                       on_progress: Callable[[int], None] | None = None) -> Iterator[R]: ...


_reporter: Callable[[int], None] | None = None


def report_progress(n: int = 1) -> None:
    """Called by task code: ``n`` more items done (forwarded to the driver's ``on_progress``)."""
    if _reporter is not None:
        _reporter(n)


def _init_worker(queue=None) -> None:
    global _reporter
    # One process per core: keep BLAS/OpenMP pools from oversubscribing the machine.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if queue is not None:
        _reporter = queue.put_nowait


class LocalExecutor:
    """In-process (``workers <= 1``) or a spawn-started process pool with at most ``in_flight`` tasks queued."""

    def __init__(self, workers: int = 1, in_flight: int | None = None):
        self.workers = max(1, int(workers))
        self.in_flight = in_flight or 4 * self.workers

    def imap_unordered(self, fn: Callable[[T], R], tasks: Iterable[T],
                       on_progress: Callable[[int], None] | None = None) -> Iterator[R]:
        global _reporter
        if self.workers == 1:
            previous, _reporter = _reporter, on_progress
            try:
                for task in tasks:
                    yield fn(task)
            finally:
                _reporter = previous
            return
        ctx = mp.get_context("spawn")  # fork after threads (tqdm, pyarrow) is unsafe
        queue = ctx.Queue() if on_progress else None

        def drain() -> None:
            while queue is not None:
                try:
                    on_progress(queue.get_nowait())
                except Exception:  # queue.Empty
                    return

        with cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                    initargs=(queue,)) as pool:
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
                    drain()
                    return
                done, pending = cf.wait(pending, timeout=0.2 if queue else None,
                                        return_when=cf.FIRST_COMPLETED)
                drain()
                for fut in done:
                    yield fut.result()


def make_executor(kind: str = "local", workers: int = 1, **kwargs: Any) -> Executor:
    """Executor by name (``local``; ``ray`` arrives with issue 7)."""
    if kind == "local":
        return LocalExecutor(workers, **kwargs)
    from mov3d.errors import Mov3dError

    raise Mov3dError(f"unknown executor {kind!r}; available: local")
