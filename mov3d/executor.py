"""The executor interface: how a stage runs its independent per-item work.

A stage builds a stream of picklable tasks and a top-level function, and asks an executor for the
results, in any order::

    for result in executor.imap_unordered(fn, tasks, on_progress=bar.update):
        ...  # the driver (this process) records results and writes manifests

A task that covers many items (a render shard holds many clouds) calls ``report_progress(n)`` as it goes;
the executor forwards those counts to ``on_progress`` in the driver, so progress bars move per item. What a
stage reports to is the ``Progress`` protocol of ``mov3d.progress``, beside this module.

The driver alone writes manifests, so an executor only has to run ``fn(task)`` somewhere and hand the
return value back. ``LocalExecutor`` runs in-process (``workers=1``) or on a process pool with a bounded
number of tasks in flight (back-pressure: the task stream is consumed lazily). A distributed engine
(Ray, issue 7) plugs in by implementing the same method.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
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
_reported = 0  # in a pool worker: what the current task has reported so far


def report_progress(n: int = 1) -> None:
    """Called by task code: ``n`` more items done (forwarded to the driver's ``on_progress``)."""
    if _reporter is not None:
        _reporter(n)


class _QueueReporter:
    """A pool worker's reporter: counts what the running task reports and sends it to the driver at once."""

    def __init__(self, queue):
        self.queue = queue

    def __call__(self, n: int) -> None:
        global _reported
        _reported += n
        self.queue.put_nowait(n)


def _init_worker(queue=None) -> None:
    global _reporter
    # One process per core: keep BLAS/OpenMP pools from oversubscribing the machine.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if queue is not None:
        _reporter = _QueueReporter(queue)


def _counted(fn, task):
    """Run ``fn(task)`` in a pool worker -> (result, the items it reported): the driver tops its count up from
    this when the queue's messages lag behind the result (they travel on another pipe)."""
    global _reported
    _reported = 0
    return fn(task), _reported


class LocalExecutor:
    """In-process (``workers <= 1``) or a spawn-started process pool with at most ``in_flight`` tasks queued."""

    live_progress = True  # report_progress() calls reach on_progress while tasks run

    def __init__(self, workers: int = 1, in_flight: int | None = None, recycle_after: int | None = None):
        self.workers = max(1, int(workers))
        self.in_flight = in_flight or 4 * self.workers
        # a fresh pool every `recycle_after` tasks per worker keeps long runs' memory flat (the stdlib's
        # max_tasks_per_child can deadlock on Python 3.11 when a worker is replaced)
        self.recycle_after = recycle_after

    def imap_unordered(self, fn: Callable[[T], R], tasks: Iterable[T],
                       on_progress: Callable[[int], None] | None = None) -> Iterator[R]:
        global _reporter
        if self.recycle_after and self.workers > 1:
            it = iter(tasks)
            while True:
                chunk = list(itertools.islice(it, self.recycle_after * self.workers))
                if not chunk:
                    return
                yield from LocalExecutor(self.workers, self.in_flight).imap_unordered(fn, chunk, on_progress)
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

        received = reported = 0  # items reported live (through the queue), and by finished tasks' results

        def drain() -> None:
            nonlocal received
            while queue is not None:
                try:
                    n = queue.get_nowait()
                except Exception:  # queue.Empty
                    return
                received += n
                on_progress(n)

        with cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker, initargs=(queue,)) as pool:
            pending: set[cf.Future[Any]] = set()
            it = iter(tasks)
            exhausted = False
            while True:
                while not exhausted and len(pending) < self.in_flight:
                    try:
                        pending.add(pool.submit(_counted, fn, next(it)))
                    except StopIteration:
                        exhausted = True
                if not pending:
                    drain()
                    if on_progress and reported > received:  # messages still in flight: every item counts once
                        on_progress(reported - received)
                    return
                done, pending = cf.wait(pending, timeout=0.2 if queue else None,
                                        return_when=cf.FIRST_COMPLETED)
                drain()
                for fut in done:
                    result, n = fut.result()
                    reported += n
                    yield result


def _ray_call(fn, task):  # runs on a Ray worker
    return fn(task)


class RayExecutor:
    """Tasks as Ray remote calls on an existing cluster (``address``) or a local Ray (``ray.init(num_cpus=workers)``).

    At most ``in_flight`` tasks are submitted at once (back-pressure: the task stream is consumed lazily); a task
    whose worker dies is retried by Ray (``max_retries``); exceptions raised by the task itself are results of
    the stage's own error handling (failures rows), not retried. Workers read and write the shared file system
    the paths point at; the driver alone writes manifests, so outputs are byte-identical to ``LocalExecutor``'s.
    Progress is reported per finished task (``live_progress`` is False).
    """

    live_progress = False

    def __init__(self, workers: int | None = None, address: str | None = None, in_flight: int | None = None,
                 max_retries: int = 3):
        try:
            import ray
        except ImportError:
            from mov3d.errors import Mov3dError

            raise Mov3dError("--executor ray needs Ray: pip install 'mov3d[ray]' (or pip install ray)") from None
        self.ray = ray
        if not ray.is_initialized():
            if address:
                ray.init(address=address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False)
        self.workers = int(ray.cluster_resources().get("CPU", workers or 1))
        self.in_flight = in_flight or 2 * self.workers
        self._remote = ray.remote(num_cpus=1, max_retries=max_retries)(_ray_call)

    def imap_unordered(self, fn, tasks, on_progress=None):
        ray = self.ray
        fn_ref = ray.put(fn)
        pending = []
        it = iter(tasks)
        exhausted = False
        while True:
            while not exhausted and len(pending) < self.in_flight:
                try:
                    pending.append(self._remote.remote(fn_ref, next(it)))
                except StopIteration:
                    exhausted = True
            if not pending:
                return
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None, **kwargs: Any) -> Executor:
    """Executor by name: ``local`` (process pool) or ``ray`` (``address``: ``auto``, ``HOST:PORT`` or None = local Ray)."""
    if kind == "local":
        return LocalExecutor(workers, **kwargs)
    if kind == "ray":
        return RayExecutor(workers, address, **kwargs)
    from mov3d.errors import Mov3dError

    raise Mov3dError(f"unknown executor {kind!r}; available: local, ray")
