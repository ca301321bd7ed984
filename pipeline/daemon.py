"""The drop-folder daemon (``meshmark watch INBOX --out OUTBOX``): the story of one file arriving.

1. **Noticed.** A file appears under ``INBOX/<owner-id>/`` (watchdog: created, modified,
   close-write and moved-in events; a periodic rescan catches anything the events missed, and
   the first scan picks up files already there at start-up). Hidden and temporary names
   (``.*``, ``~*``, ``*.tmp``, ``*.part``) are not files yet: they are ignored. A symlinked
   folder is never entered (it may lead anywhere): it is logged once (``skipped``,
   ``linked_folder``) and left, with its files, where it is.
2. **Stable.** It is taken only once its size and mtime have stayed unchanged for
   ``settings.stability_seconds`` (default 5), so a copy in progress is never read half-way.
   Side files (an OBJ's ``.mtl`` and textures, a glTF's ``.bin`` and images) are not jobs: they
   stay in the INBOX and go out with the model naming them, which waits while one is arriving.
3. **Planned and journaled.** ``OUTBOX/<owner-id>/<same relative path>``, both paths checked to
   stay inside their roots (``..`` or a symlink leading out is refused and quarantined). The job
   (input hash, owner, output) goes into the registry's journal; one already done is not redone.
4. **Run.** The executor (a local process pool, or Celery workers) claims the job, writes the
   marked copy atomically (temporary file, then rename) and records the issue. Files that
   turn stable together with the same bytes (one model dropped for several owners) go to one
   worker as one group, which hashes them once per file and registers their asset once.
5. **Settled.** Delivered: the input moves to the archive (or stays, ``archive=False``). Failed
   because of the input (corrupt, unsupported, unknown owner, too small): it moves to the
   quarantine with ``<name>.reason.txt`` beside it; so does one under which the worker
   process died ``MAX_WORKER_DEATHS`` times (each death is logged and retried). Nothing is
   ever deleted.

Every step logs one JSON object per line (``event``, ``file``, ``owner``, ``asset``,
``outcome``, ``duration_s``); keys never appear. SIGTERM/SIGINT set the stop event: the daemon
takes no new file, gives running jobs a few seconds, abandons the rest back to ``pending`` and
exits; the next start resumes them.

    daemon = Daemon(inbox, outbox, settings=settings, repo=repo)
    daemon.run(stop_event)          # until stop_event is set
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

from watchdog.events import FileSystemEvent, FileSystemEventHandler
from watchdog.observers import Observer

from meshmark.core.errors import MeshmarkError
from meshmark.db.models import JOB_DONE, JOB_FAILED
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.executors import Executor, open_executor
from meshmark.pipeline.executors.base import refusal_text
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import (
    IGNORED_PREFIXES,
    LINKED_FOLDER_REASON,
    JobPlan,
    is_ignored,
    is_side_file,
    move_aside,
    plan_inbox_file,
    quarantine,
    walk_models,
)
from meshmark.pipeline.worker import (
    MAX_WORKER_DEATHS,
    OUTCOME_ABANDONED,
    OUTCOME_BUSY,
    JobOutcome,
    enqueue,
    reset_dead_local_workers,
    worker_deaths_reason,
)
from meshmark.plugins.formats.errors import UnsafeFileError

RESCAN_SECONDS = 5.0  # safety net under the events (network shares, lost inotify events)
SHUTDOWN_GRACE_SECONDS = 3.0
_BUSY_RETRY_SECONDS = 2.0
_SUBMIT_RETRY_SECONDS = 1.0  # doubled after each refusal, up to the maximum
_SUBMIT_RETRY_MAX_SECONDS = 60.0


_TAKE_EVENTS = {"created", "modified", "closed", "moved"}


class EventLog:
    """Structured logs: one JSON object per line, flushed at once (a supervisor tails it)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self._lock = threading.Lock()

    def __call__(self, event: str, **fields: Any) -> None:
        record = {"ts": datetime.now(UTC).isoformat(timespec="milliseconds"), "event": event}
        record.update({k: (str(v) if isinstance(v, Path) else v) for k, v in fields.items()
                       if v is not None})
        with self._lock:
            self.stream.write(json.dumps(record, sort_keys=False) + "\n")
            self.stream.flush()


@dataclass
class _Arrival:
    """A file noticed in the INBOX, waiting to be stable."""

    path: Path
    size: int
    mtime_ns: int
    unchanged_since: float
    noticed_at: float


@dataclass
class _InFlight:
    path: Path
    plan: JobPlan
    noticed_at: float
    taken_at: float


class _Inbox(FileSystemEventHandler):
    """watchdog handler: only queues the paths to look at; the daemon's loop does the rest."""

    def __init__(self) -> None:
        self.paths: queue.SimpleQueue[Path] = queue.SimpleQueue()

    def on_any_event(self, event: FileSystemEvent) -> None:
        if event.is_directory or event.event_type not in _TAKE_EVENTS:
            return
        target = getattr(event, "dest_path", "") or event.src_path
        self.paths.put(Path(os.fsdecode(target)))


class Daemon:
    """Watches ``inbox`` and delivers ``outbox``; see the module docstring for the story."""

    def __init__(
        self,
        inbox: str | Path,
        outbox: str | Path,
        *,
        settings: Settings,
        repo: Repository,
        archive: bool = True,
        log: EventLog | None = None,
        executor: Executor | None = None,
    ) -> None:
        self.inbox = Path(os.path.abspath(inbox))
        self.outbox = Path(os.path.abspath(outbox))
        self.settings = settings
        self.repo = repo
        self.archive = archive
        self.log = log or EventLog()
        self._executor = executor
        self._arrivals: dict[Path, _Arrival] = {}
        self._in_flight: dict[int, _InFlight] = {}
        self._retry_at: dict[int, float] = {}
        self._deaths: dict[int, int] = {}  # worker processes that died under a job
        self._submit_failures: dict[int, int] = {}  # the executor refused the job this often
        self._settled: dict[Path, tuple[int, int]] = {}  # left in place: (size, mtime) seen done
        self._linked_folders: set[Path] = set()  # symlinked folders not followed, logged once
        self._check_folders()

    def _check_folders(self) -> None:
        """INBOX and OUTBOX are folders (made if missing; a file there ended the daemon with
        "internal error: FileExistsError"). Archive and quarantine inside the INBOX would feed
        the daemon its own leftovers."""
        for name, folder in (("inbox", self.inbox), ("outbox", self.outbox)):
            if folder.exists() and not folder.is_dir():
                raise MeshmarkError(f"the {name} must be a folder, not a file", str(folder))
        for name, folder in (("archive", self.settings.archive_dir),
                             ("quarantine", self.settings.quarantine_dir),
                             ("outbox", self.outbox)):
            real = Path(os.path.abspath(folder))
            if real == self.inbox or self.inbox in real.parents:
                raise MeshmarkError(f"the {name} folder must not be inside the inbox", str(folder))

    # ------------------------------------------------------------------ the life cycle

    def run(self, stop: threading.Event) -> None:
        """Watch until ``stop`` is set, then abandon cleanly (see the module docstring)."""
        self.inbox.mkdir(parents=True, exist_ok=True)
        self.outbox.mkdir(parents=True, exist_ok=True)
        resumed = reset_dead_local_workers(self.repo.journal)
        executor = self._executor or open_executor(self.settings, self.repo)
        handler = _Inbox()
        observer = Observer()
        observer.schedule(handler, str(self.inbox), recursive=True)
        observer.start()
        self.log("started", inbox=self.inbox, outbox=self.outbox, executor=executor.name,
                 stability_s=self.settings.stability_seconds, resumed=resumed or None)
        last_scan = -RESCAN_SECONDS
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now - last_scan >= RESCAN_SECONDS:
                    linked: list[Path] = []
                    for path in walk_models(self.inbox, linked):
                        self.notice(path)
                    for path in linked:
                        self.notice(path)
                    last_scan = now
                while True:
                    try:
                        self.notice(handler.paths.get_nowait())
                    except queue.Empty:
                        break
                taken: dict[str, list[int]] = {}
                for path in self._stable_arrivals():
                    self.take(path, executor, taken)
                for group in taken.values():  # the same bytes for several owners: read once
                    self._submit(executor, group)
                self._resubmit_due(executor)
                for outcome in executor.poll(0.1 if self._in_flight else 0.0):
                    self.settle(outcome, executor)
                if not self._in_flight:
                    stop.wait(0.1)
        finally:
            observer.stop()
            abandoned = executor.close(cancel=True, grace=SHUTDOWN_GRACE_SECONDS)
            released = self.repo.journal.release(abandoned)
            observer.join(timeout=2.0)
            self.log("stopped", abandoned=released or None,
                     queued=len(self._in_flight) or None)

    def notice(self, path: Path) -> None:
        """Step 1: remember a file that may be arriving (or restart its clock if it changed)."""
        if is_ignored(path) or any(part.startswith(IGNORED_PREFIXES)
                                   for part in path.relative_to(self.inbox).parts[:-1]):
            return
        try:
            stat = path.lstat()
        except (FileNotFoundError, ValueError):
            self._arrivals.pop(path, None)
            return
        if path.is_dir():
            if path.is_symlink() and path not in self._linked_folders:  # said once per start
                self._linked_folders.add(path)
                self.log("skipped", file=path, outcome="linked_folder", reason=LINKED_FOLDER_REASON)
            return
        if self._is_in_flight(path):
            return
        signature = (stat.st_size, stat.st_mtime_ns)
        if self._settled.get(path) == signature:
            return
        now = time.monotonic()
        known = self._arrivals.get(path)
        if known is None:
            self._arrivals[path] = _Arrival(path, *signature, now, now)
        elif (known.size, known.mtime_ns) != signature:
            known.size, known.mtime_ns, known.unchanged_since = *signature, now

    def _stable_arrivals(self) -> list[Path]:
        """Step 2: files unchanged for the stability delay (checked again on disk now).

        Side files (materials, textures, buffers: :func:`is_side_file`) are never taken: their
        model's writer copies them. While one is still arriving, every model in its folder or
        above waits, so a model is not delivered with half a texture or without its buffer.
        """
        now = time.monotonic()
        stable = []
        arriving_sides: set[Path] = set()
        for path, arrival in list(self._arrivals.items()):
            try:
                stat = path.lstat()
            except FileNotFoundError:
                del self._arrivals[path]
                continue
            if (stat.st_size, stat.st_mtime_ns) != (arrival.size, arrival.mtime_ns):
                arrival.size, arrival.mtime_ns = stat.st_size, stat.st_mtime_ns
                arrival.unchanged_since = now
                if is_side_file(path):
                    arriving_sides.add(path.parent)
            elif now - arrival.unchanged_since < self.settings.stability_seconds:
                if is_side_file(path):
                    arriving_sides.add(path.parent)
            elif is_side_file(path):
                del self._arrivals[path]
                self.log("skipped", file=path, outcome="side_file",
                         reason="a material, texture or buffer: it goes with the model naming it")
                self._remember(path)
            else:
                stable.append(path)
        return [path for path in stable
                if not any(folder == path.parent or path.parent in folder.parents
                           for folder in arriving_sides)]

    def take(
        self, path: Path, executor: Executor, batch: dict[str, list[int]] | None = None
    ) -> None:
        """Step 3: plan, journal and hand the job to the executor (or settle it at once).

        With ``batch`` (input hash -> job ids), the job is added there instead, for the caller to
        submit the jobs of the same bytes together (one drop for several owners: one read).
        """
        arrival = self._arrivals.pop(path)
        try:
            plan = plan_inbox_file(self.inbox, self.outbox, path)
            digest = sha256_file(path)  # refuses a FIFO or device without blocking
        except UnsafeFileError as exc:  # (UnsafePathError is one)
            self._quarantine(path, None, exc.reason, arrival.noticed_at, outcome="refused")
            return
        except MeshmarkError as exc:  # vanished or unreadable: look again when it changes
            self.log("error", file=path, owner=None, outcome="failed", error=str(exc))
            self._remember(path)
            return
        try:
            job = enqueue(self.repo, plan, digest)
        except MeshmarkError as exc:
            self.log("error", file=path, owner=plan.owner_id, outcome="failed", error=str(exc))
            self._arrivals[path] = arrival  # the registry may come back: try again later
            arrival.unchanged_since = time.monotonic()
            return
        flight = _InFlight(path, plan, arrival.noticed_at, time.monotonic())
        if job.state == JOB_DONE:  # done before a restart: archive it, redo nothing
            self.log("skipped", file=path, owner=plan.owner_id, job=job.id,
                     outcome="already_done", output=plan.output_path)
            self._put_away(flight)
            return
        if job.state == JOB_FAILED:  # dropped again (the owner may exist now): one more try
            self.repo.journal.retry(job.id)
        self._in_flight[job.id] = flight
        self.log("queued", file=path, owner=plan.owner_id, job=job.id)
        if batch is None:
            self._submit(executor, [job.id])
        else:
            batch.setdefault(digest, []).append(job.id)

    def settle(self, outcome: JobOutcome, executor: Executor) -> None:
        """Step 5: log the outcome; archive a delivered input, quarantine a refused one."""
        flight = self._in_flight.get(outcome.job_id)
        if flight is None:
            return
        if outcome.state == OUTCOME_ABANDONED and self._died_too_often(outcome, flight):
            return
        if outcome.state in (OUTCOME_BUSY, OUTCOME_ABANDONED):
            if outcome.state == OUTCOME_ABANDONED:
                self.repo.journal.release([outcome.job_id])
            self._retry_at[outcome.job_id] = time.monotonic() + _BUSY_RETRY_SECONDS
            return
        del self._in_flight[outcome.job_id]
        duration = round(time.monotonic() - flight.noticed_at, 3)
        if outcome.state == JOB_DONE:
            self.log("delivered", file=flight.path, owner=flight.plan.owner_id,
                     asset=outcome.asset_id, job=outcome.job_id, outcome="delivered",
                     output=flight.plan.output_path, duration_s=duration,
                     work_s=round(outcome.seconds, 3))
            self._put_away(flight)
        elif outcome.permanent:
            self._quarantine(flight.path, outcome.job_id, outcome.error or "failed",
                             flight.noticed_at, owner=flight.plan.owner_id)
        else:  # the system's fault (registry): leave the input where it is
            self.log("failed", file=flight.path, owner=flight.plan.owner_id,
                     job=outcome.job_id, outcome="failed", error=outcome.error,
                     duration_s=duration)
            self._remember(flight.path)

    # ------------------------------------------------------------------ helpers

    def _died_too_often(self, outcome: JobOutcome, flight: _InFlight) -> bool:
        """A worker process died under this job (OOM killer, a crash in a native library): log
        it and let it be retried, up to MAX_WORKER_DEATHS times; then fail the job and
        quarantine its input, instead of feeding the same file to a fresh worker forever."""
        deaths = self._deaths[outcome.job_id] = self._deaths.get(outcome.job_id, 0) + 1
        if deaths < MAX_WORKER_DEATHS:
            self.log("retrying", file=flight.path, owner=flight.plan.owner_id,
                     job=outcome.job_id, error=outcome.error, attempt=deaths + 1)
            return False
        reason = worker_deaths_reason(deaths, outcome.error)
        self.repo.journal.release([outcome.job_id])
        self.repo.journal.mark_failed(outcome.job_id, reason)
        del self._in_flight[outcome.job_id]
        self._deaths.pop(outcome.job_id, None)
        if flight.path.exists() or flight.path.is_symlink():  # not moved by a sibling job
            self._quarantine(flight.path, outcome.job_id, reason, flight.noticed_at,
                             owner=flight.plan.owner_id)
        else:
            self.log("failed", file=flight.path, owner=flight.plan.owner_id,
                     job=outcome.job_id, outcome="failed", error=reason)
        return True

    def _resubmit_due(self, executor: Executor) -> None:
        now = time.monotonic()
        for job_id, when in list(self._retry_at.items()):
            if when <= now:
                del self._retry_at[job_id]
                self._submit(executor, [job_id])

    def _submit(self, executor: Executor, job_ids: list[int]) -> None:
        """Hand jobs to the executor; if it refuses (the Celery broker is down), log it and try
        again later, backing off up to a minute: the jobs stay journaled as pending, and a broker
        outage must not stop the daemon."""
        try:
            if len(job_ids) == 1:
                executor.submit(job_ids[0])
            else:
                executor.submit_many(job_ids)
        except Exception as exc:  # kombu/redis/amqp errors have no common base class
            failures = max(self._submit_failures.get(j, 0) for j in job_ids) + 1
            delay = min(_SUBMIT_RETRY_MAX_SECONDS, _SUBMIT_RETRY_SECONDS * 2 ** (failures - 1))
            self.log("error", jobs=job_ids, outcome="submit_failed", retry_in_s=delay,
                     error=refusal_text(exc))
            for job_id in job_ids:
                self._submit_failures[job_id] = failures
                self._retry_at[job_id] = time.monotonic() + delay
            return
        for job_id in job_ids:
            self._submit_failures.pop(job_id, None)

    def _is_in_flight(self, path: Path) -> bool:
        return any(f.path == path for f in self._in_flight.values())

    def _put_away(self, flight: _InFlight) -> None:
        if not self.archive:
            self._remember(flight.path)
            return
        try:
            target = move_aside(flight.path, self.inbox, self.settings.archive_dir)
        except OSError as exc:
            self.log("error", file=flight.path, outcome="archive_failed", error=str(exc))
            self._remember(flight.path)
            return
        self.log("archived", file=flight.path, owner=flight.plan.owner_id, archived=target)

    def _quarantine(self, path: Path, job_id: int | None, reason: str, noticed_at: float,
                    *, owner: str | None = None, outcome: str = "quarantined") -> None:
        try:
            target = quarantine(path, self.inbox, self.settings.quarantine_dir, reason)
        except OSError as exc:
            self.log("error", file=path, outcome="quarantine_failed", error=str(exc))
            self._remember(path)
            return
        self.log("quarantined", file=path, owner=owner, job=job_id, outcome=outcome,
                 reason=reason, quarantined=target,
                 duration_s=round(time.monotonic() - noticed_at, 3))

    def _remember(self, path: Path) -> None:
        """A file left in the INBOX: do not take it again until it changes."""
        try:
            stat = path.lstat()
        except FileNotFoundError:
            return
        self._settled[path] = (stat.st_size, stat.st_mtime_ns)


def watch(
    inbox: str | Path,
    outbox: str | Path,
    *,
    settings: Settings,
    repo: Repository,
    stop: threading.Event,
    archive: bool = True,
    log: EventLog | None = None,
) -> None:
    """Run the daemon until ``stop`` is set (the CLI sets it on SIGTERM/SIGINT)."""
    Daemon(inbox, outbox, settings=settings, repo=repo, archive=archive, log=log).run(stop)
