"""Forensic crawls: ``scan_file`` over many suspects, in worker processes, results in input order.

Each worker process opens the registry once and keeps it for every file it is given: the
database's shortlist matrix (reloaded only when the assets table changes) and the sealed key rows
(:class:`CrawlRepository`). A worker holds one file at a time, so when it dies (the OOM killer, a
``kill -9``) the crawl knows which file it was scanning: that file gets an error line, a new
worker takes the rest. A file that fails (corrupt, missing) is an error line too; the other files
still run. Workers write their own audit records (SQLite queues the writers, see
:mod:`meshmark.db.database`); their log records are sent back with each file and logged by the
calling process in input order, so stderr reads as it does in one process.

Workers are forked from a fork server (spawn where there is none) that has imported the scan
stack once and loaded its compiled kernels (:mod:`meshmark.pipeline.crawl_preload`): a fresh
interpreter, never the caller's process, so no registry engine, pymeshlab filter or thread of the
caller's is inherited (the reasons :mod:`meshmark.pipeline.executors.inprocess` spawns), and the
imports are paid once per crawl, not once per worker. One BLAS/OpenMP thread per worker.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.repository import Repository, SealedKey

if TYPE_CHECKING:
    from multiprocessing.context import ForkServerContext, SpawnContext
    from multiprocessing.process import BaseProcess

    from meshmark.pipeline.config import Settings
    from meshmark.pipeline.scan import ScanResult

log = logging.getLogger(__name__)

_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_PRELOAD = "meshmark.pipeline.crawl_preload"
_STOP_GRACE_S = 5.0


def default_workers() -> int:
    """The CPUs this process may run on (``os.sched_getaffinity`` where there is one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Outcome:
    """One file of a crawl: its result, or its error (``FILE: reason``, one line)."""

    index: int
    path: Path
    result: ScanResult | None = None
    error: str | None = None
    log_records: tuple[dict[str, Any], ...] = ()  # a worker's, logged here in input order


def error_text(err: BaseException, path: str | Path) -> str:
    """What a file that could not be scanned reports: ``FILE: reason``."""
    if isinstance(err, MeshmarkError):
        return str(err)
    reason = " ".join(str(err).split())
    return f"{path}: internal error: {type(err).__name__}{': ' + reason if reason else ''}"


class CrawlRepository(Repository):
    """A Repository for many scans in one process: each asset's sealed key row is fetched once.

    Keys stay sealed in the cache (opened one by one by ``scan_file`` when tested, as ever); a
    key replaced during the crawl (``assets reindex``) is seen by the next crawl, not this one.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._sealed: dict[str, SealedKey] = {}

    def sealed_keys(self, asset_ids: Iterable[str]) -> dict[str, SealedKey]:
        ids = list(dict.fromkeys(asset_ids))
        missing = [a for a in ids if a not in self._sealed]
        if missing:
            self._sealed.update(super().sealed_keys(missing))
        return {a: self._sealed[a] for a in ids if a in self._sealed}


def open_crawl_repository(settings: Settings) -> CrawlRepository:
    """The registry of ``settings`` as a :class:`CrawlRepository` (a RegistryError if absent)."""
    from meshmark.db.database import open_database

    return CrawlRepository(open_database(settings.db_url, settings.home))


def scan_in_process(
    paths: Iterable[str | Path], *, settings: Settings, repo: Repository,
    on_done: Callable[[Outcome], None] | None = None,
) -> Iterator[Outcome]:
    """``scan_file`` of each path in turn in this process; a MeshmarkError is that file's line."""
    from meshmark.pipeline.scan import scan_file

    for index, path in enumerate(paths):
        try:
            outcome = Outcome(index, Path(path), result=scan_file(path, settings=settings,
                                                                  repo=repo))
        except MeshmarkError as err:
            outcome = Outcome(index, Path(path), error=error_text(err, path))
        if on_done is not None:
            on_done(outcome)
        yield outcome


# --------------------------------------------------------------------------- worker processes


class _Capture(logging.Handler):
    """Keeps a worker's log records (as plain fields) until they are sent with the file."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[dict[str, Any]] = []

    def emit(self, record: logging.LogRecord) -> None:
        exc_text = None
        if record.exc_info:
            exc_text = logging.Formatter().formatException(record.exc_info)
        self.records.append({
            "name": record.name, "levelno": record.levelno, "levelname": record.levelname,
            "msg": record.getMessage(), "exc_text": exc_text,
        })

    def take(self) -> list[dict[str, Any]]:
        records, self.records = self.records, []
        return records


def _worker_main(conn: Connection, settings: Settings, limits: dict[str, str], debug: bool) -> None:
    """A worker process: open the registry once, then scan each file the driver sends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    os.environ.update(limits)  # before numpy, scipy and pymeshlab are imported
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(next(iter(limits.values()), "0")) or None)
    except ImportError:
        pass
    capture = _Capture()
    logging.basicConfig(level=logging.DEBUG if debug else logging.WARNING, handlers=[capture],
                        force=True)  # fmt: skip
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.DEBUG if debug else logging.ERROR)
    try:
        from meshmark.pipeline.scan import scan_file

        repo = open_crawl_repository(settings)
    except BaseException as exc:  # noqa: BLE001 - reported to the driver, which raises it
        conn.send(("fatal", str(exc), capture.take()))
        return
    try:
        while True:
            try:
                task = conn.recv()
            except EOFError:  # the driver is gone
                return
            if task is None:
                return
            index, path = task
            try:
                result = scan_file(path, settings=settings, repo=repo)
                message: tuple[Any, ...] = (index, result, None)
            except Exception as exc:  # noqa: BLE001 - one file's failure, not the crawl's
                if debug or not isinstance(exc, MeshmarkError):
                    log.debug("scan of %s failed", path, exc_info=True)
                message = (index, None, error_text(exc, path))
            conn.send((*message, capture.take()))
    finally:
        repo.close()
        conn.close()
        # Every result was sent after its audit record was committed: nothing is left to
        # finish, and the interpreter's teardown of numba and pymeshlab takes seconds.
        os._exit(0)


def _context() -> ForkServerContext | SpawnContext:
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([_PRELOAD])  # read when the server starts (once a process)
    return context


@dataclass
class _Worker:
    process: BaseProcess
    conn: Connection
    task: tuple[int, Path] | None = None


def _death(process: BaseProcess) -> str:
    process.join(1.0)
    code = process.exitcode
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class ScanPool:
    """``workers`` processes scanning files for one crawl (use as a context manager)."""

    def __init__(self, settings: Settings, workers: int, *, debug: bool = False) -> None:
        self.settings = settings
        self.size = max(1, int(workers))
        self.debug = debug
        share = str(max(1, default_workers() // self.size))
        self._limits = {name: share for name in _THREAD_VARIABLES if name not in os.environ}
        self._context = _context()
        self._workers: list[_Worker] = []

    def __enter__(self) -> ScanPool:
        # The fork server (or each spawned worker) reads the limits when it imports numpy.
        saved = {name: os.environ.get(name) for name in self._limits}
        os.environ.update(self._limits)
        try:
            self._workers = [self._start() for _ in range(self.size)]
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _start(self) -> _Worker:
        ours, theirs = self._context.Pipe()
        process = self._context.Process(
            target=_worker_main, args=(theirs, self.settings, self._limits, self.debug),
            name="meshmark-scan", daemon=True,
        )
        process.start()
        theirs.close()
        return _Worker(process, ours)

    def close(self) -> None:
        """Ask every worker to stop; kill any still running after a grace period."""
        for worker in self._workers:
            with contextlib.suppress(OSError):
                worker.conn.send(None)
        for worker in self._workers:
            worker.process.join(_STOP_GRACE_S if worker.task is None else 0.1)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()
            worker.conn.close()
        self._workers = []

    def _give(self, worker: _Worker, task: tuple[int, Path]) -> _Worker:
        """Send a task; a worker that died idle is replaced (the file never reached it)."""
        for _ in range(2):
            try:
                worker.conn.send((task[0], str(task[1])))
                worker.task = task
                return worker
            except OSError:
                worker = self._replace(worker)
        raise MeshmarkError("cannot start a scan worker process", str(task[1]))

    def _replace(self, worker: _Worker) -> _Worker:
        worker.conn.close()
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join()
        fresh = self._start()
        self._workers[self._workers.index(worker)] = fresh
        return fresh

    def scan(
        self, paths: Iterable[str | Path], on_done: Callable[[Outcome], None] | None = None
    ) -> Iterator[Outcome]:
        """Scan every path; outcomes come in input order (``on_done`` as each one finishes)."""
        pending = deque((i, Path(p)) for i, p in enumerate(paths))
        finished: dict[int, Outcome] = {}
        next_out = 0
        total = len(pending)
        while next_out < total:
            for worker in list(self._workers):
                if worker.task is None and pending:
                    self._give(worker, pending.popleft())
            busy = [w for w in self._workers if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                outcome = self._collect(worker, ready)
                if outcome is None:
                    continue
                finished[outcome.index] = outcome
                if on_done is not None:
                    on_done(outcome)
            while next_out in finished:
                outcome = finished.pop(next_out)
                _log_records(outcome.log_records)
                yield outcome
                next_out += 1

    def _collect(self, worker: _Worker, ready: set[Any]) -> Outcome | None:
        """The worker's finished file, or None; a dead worker's file gets an error line."""
        assert worker.task is not None
        index, path = worker.task
        if worker.conn in ready or worker.conn.poll():
            try:
                message = worker.conn.recv()
            except (EOFError, OSError):
                message = None
            if message is not None:
                if message[0] == "fatal":
                    _log_records(message[2])
                    raise MeshmarkError(message[1])
                _index, result, error, records = message
                worker.task = None
                return Outcome(index, path, result=result, error=error,
                               log_records=tuple(records))  # fmt: skip
        elif worker.process.sentinel not in ready:
            return None
        why = _death(worker.process)
        log.debug("scan worker %s died (%s) while scanning %s", worker.process.pid, why, path)
        worker.task = None
        self._replace(worker)
        return Outcome(index, path, error=f"{path}: the worker process scanning it died ({why})")


def _log_records(records: Iterable[dict[str, Any]]) -> None:
    """Log a worker's records here, through this process's handlers."""
    for fields in records:
        record = logging.makeLogRecord(fields)
        logging.getLogger(record.name).handle(record)
