"""The default executor: a pool of local worker processes (``concurrent.futures``, spawn).

Spawn, not fork: the registry's engine and pymeshlab do not survive a fork, and a fresh
interpreter is the same on Linux and macOS. Each pool process ignores SIGINT and SIGTERM so a
Ctrl-C or systemd stop reaches only the driver, which decides to finish or abandon the work.

Processes, not threads, give the parallelism: each pool process gets its share of the CPUs for
OpenMP/BLAS (``OMP_NUM_THREADS`` etc., unless already set), because N processes each spinning up
one thread per CPU oversubscribe the machine (figures: ``bench/pipeline/RESULTS.md``).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

from meshmark.pipeline.config import Settings
from meshmark.pipeline.executors.base import Executor
from meshmark.pipeline.worker import JobOutcome

Runner = Callable[[Sequence[int], Settings], list[JobOutcome]]  # module-level: pickled to the pool
OnError = Callable[[int, BaseException], JobOutcome]
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _start_worker(thread_limits: dict[str, str]) -> None:
    """Pool process start-up: stop signals are the driver's; native thread pools sized."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.environ.update(thread_limits)  # before the first job imports pymeshlab (OpenMP)
    try:  # numpy's BLAS may already be loaded by the re-imported main module
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(next(iter(thread_limits.values()), "0")) or None)
    except ImportError:
        pass


class InProcessExecutor(Executor):
    """``workers`` local processes running ``runner(job_ids, settings)`` (both picklable)."""

    name = "inprocess"

    def __init__(
        self, runner: Runner, settings: Settings, workers: int = 2,
        on_error: OnError | None = None,
    ) -> None:
        self._runner = runner
        self._settings = settings
        self._on_error = on_error
        self.workers = max(1, int(workers))
        self._pool = self._new_pool()
        self._futures: dict[Future[list[JobOutcome]], tuple[int, ...]] = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        # The CPUs shared among the processes; a limit the user set explicitly is kept.
        share = str(max(1, (os.cpu_count() or 1) // self.workers))
        limits = {name: share for name in _THREAD_VARIABLES if name not in os.environ}
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(limits,),
        )

    def submit(self, job_id: int) -> None:
        self.submit_many([job_id])

    def submit_many(self, job_ids: Sequence[int]) -> None:
        queued = self.outstanding()
        group = tuple(dict.fromkeys(int(i) for i in job_ids if int(i) not in queued))
        if not group:
            return
        if getattr(self._pool, "_broken", False):  # a worker died (OOM killer): start afresh
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
        self._futures[self._pool.submit(self._runner, group, self._settings)] = group

    def poll(self, timeout: float) -> list[JobOutcome]:
        if not self._futures:
            return []
        done, _ = wait(list(self._futures), timeout=timeout, return_when=FIRST_COMPLETED)
        outcomes: list[JobOutcome] = []
        for future in done:
            group = self._futures.pop(future)
            try:
                outcomes.extend(future.result())  # the runner reports job failures itself
            except Exception as exc:  # the process died under the jobs (BrokenProcessPool)
                if self._on_error is None:
                    raise
                outcomes.extend(self._on_error(job_id, exc) for job_id in group)
        return outcomes

    def outstanding(self) -> set[int]:
        return {job_id for group in self._futures.values() for job_id in group}

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        if not cancel:
            self._pool.shutdown(wait=True)
            self._futures.clear()
            return []
        for future in list(self._futures):
            if future.cancel():  # never started: still pending in the journal
                self._futures.pop(future)
        wait(list(self._futures), timeout=grace)
        interrupted = [job_id for f, group in self._futures.items() if not f.done()
                       for job_id in group]
        if interrupted:
            # concurrent.futures has no terminate(); its process table is the only handle.
            for process in list(getattr(self._pool, "_processes", {}).values()):
                process.kill()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._futures.clear()
        return interrupted
