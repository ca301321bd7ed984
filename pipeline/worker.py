"""Running one journaled job exactly once, wherever an executor runs it.

A job is one (input file, owner, output file) row of the registry's journal
(:class:`~meshmark.db.journal.Journal`). The daemon and ``meshmark batch`` plan jobs
(:mod:`meshmark.pipeline.inbox`) and journal them (:func:`enqueue`); an executor
(:mod:`meshmark.pipeline.executors`) runs :func:`run_job` somewhere; the journal says what
happened, so a restart or a redelivered Celery task repeats nothing done and skips nothing pending.

Exactly once: :func:`run_job` claims its job atomically (``Journal.claim``, pending -> running), a
heartbeat keeps a running job's ``updated_at`` fresh, and a running job whose heartbeat is older
than :data:`LEASE_SECONDS` belongs to a dead worker and may be claimed again. Outputs are
deterministic for a given asset key and recorded idempotently, so redoing a half-finished job
writes the same bytes and finds its issue record already there.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.errors import RegistryError
from meshmark.db.journal import Journal
from meshmark.db.models import JOB_DONE, JOB_FAILED, JOB_RUNNING, Job, utcnow
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import JobPlan, sweep_temp_outputs

# A running job's heartbeat interval, and the silence after which its worker counts as dead.
HEARTBEAT_SECONDS = 3.0
LEASE_SECONDS = 20.0

# JobOutcome.state values besides the journal's done/failed.
OUTCOME_BUSY = "busy"  # another live worker holds the job
OUTCOME_ABANDONED = "abandoned"  # stopped on shutdown; back to pending


@dataclass(frozen=True)
class JobOutcome:
    """What running a job did, as the executors hand it back and the logs print it.

    ``noop`` is true when the journal already had the job done (a redelivery or a restart);
    ``permanent`` says a failure is the input's fault (quarantine it), not the system's.
    """

    job_id: int
    state: str
    owner_id: str | None = None
    input_path: str | None = None
    output_path: str | None = None
    asset_id: str | None = None
    n_vertices: int = 0
    error: str | None = None
    permanent: bool = False
    noop: bool = False
    seconds: float = 0.0
    worker: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (a Celery result, a log event)."""
        return asdict(self)


def worker_name() -> str:
    """This process as the journal names a job's holder: ``host:pid``."""
    return f"{socket.gethostname()}:{os.getpid()}"


def enqueue(repo: Repository, plan: JobPlan, input_sha256: str | None = None) -> Job:
    """Journal a plan (the same input bytes, owner and output return the existing job)."""
    return repo.journal.enqueue(
        input_path=str(plan.input_path),
        input_sha256=input_sha256 or sha256_file(plan.input_path),
        owner_id=plan.owner_id,
        output_path=str(plan.output_path),
    )


def reset_dead_local_workers(journal: Journal) -> int:
    """On start-up: jobs held by processes of this host that no longer exist go back to pending.

    Remote holders are left to their heartbeat lease: only this host can tell its pids are dead.
    """
    host = socket.gethostname()
    dead: set[str] = set()
    for job in journal.running():
        name = job.worker or ""
        if name.rpartition(":")[0] != host:
            continue
        pid = name.rpartition(":")[2]
        if pid.isdigit() and not _pid_alive(int(pid)):
            dead.add(name)
    return sum(journal.reset_running(worker=name) for name in sorted(dead))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Heartbeat:
    """Background refresh of a running job's ``updated_at`` while the work goes on."""

    def __init__(self, journal: Journal, job_id: int, worker: str) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, args=(journal, job_id, worker), daemon=True,
            name=f"heartbeat-{job_id}",
        )

    def _beat(self, journal: Journal, job_id: int, worker: str) -> None:
        while not self._stop.wait(HEARTBEAT_SECONDS):
            # A busy registry: the next beat tries again, the lease is generous.
            with contextlib.suppress(RegistryError):
                journal.touch(job_id, worker)

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join(timeout=HEARTBEAT_SECONDS + 1)


def run_job(
    job_id: int, *, settings: Settings, repo: Repository, worker: str | None = None
) -> JobOutcome:
    """Do one journaled job exactly once: claim it, write and record the copy, mark it.

    A job already done is a no-op; one another live worker holds comes back ``busy``. A failure
    of the input (corrupt, unsupported, unknown owner, too small) marks the job failed with the
    reason and comes back ``permanent``; a registry failure leaves the input's fate to a retry.
    """
    from meshmark.pipeline.embed import embed_file

    journal = repo.journal
    worker = worker or worker_name()
    started = time.monotonic()
    if not journal.claim(job_id, worker, LEASE_SECONDS):
        job = journal.get(job_id)
        state = job.state if job.state in (JOB_DONE, JOB_FAILED) else OUTCOME_BUSY
        return JobOutcome(
            job_id, state, job.owner_id, job.input_path, job.output_path, error=job.error,
            permanent=state == JOB_FAILED, noop=True, worker=worker,
        )
    job = journal.get(job_id)
    base: dict[str, Any] = {"owner_id": job.owner_id, "input_path": job.input_path,
                            "output_path": job.output_path, "worker": worker}
    try:
        with _Heartbeat(journal, job_id, worker):
            if sha256_file(job.input_path) != job.input_sha256:
                raise MeshmarkError("input changed after it was queued", job.input_path)
            sweep_temp_outputs(Path(job.output_path))
            [issue] = embed_file(
                job.input_path, [job.owner_id], job.output_path, settings=settings, repo=repo
            )
            asset = repo.get_asset(issue.asset_id)
        journal.mark_done(job_id)
    except RegistryError as exc:
        _try_mark_failed(journal, job_id, str(exc))
        return JobOutcome(job_id, JOB_FAILED, **base, error=str(exc), permanent=False,
                          seconds=time.monotonic() - started)
    except Exception as exc:  # the input's fault: quarantine it, keep going with the next
        reason = str(exc) if isinstance(exc, MeshmarkError) else (
            f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}")
        _try_mark_failed(journal, job_id, reason)
        return JobOutcome(job_id, JOB_FAILED, **base, error=reason, permanent=True,
                          seconds=time.monotonic() - started)
    return JobOutcome(
        job_id, JOB_DONE, **base, asset_id=issue.asset_id, n_vertices=asset.n_vertices,
        seconds=time.monotonic() - started,
    )


def _try_mark_failed(journal: Journal, job_id: int, reason: str) -> None:
    # Unrecorded, the job stays running; its lease expires and a later claim retries it.
    with contextlib.suppress(RegistryError):
        journal.mark_failed(job_id, reason)


_process_repos: dict[str, Repository] = {}


def run_job_in_process(job_id: int, settings: Settings) -> JobOutcome:
    """:func:`run_job` in a pool process, with that process's registry opened once."""
    from meshmark.pipeline.connect import open_repository

    repo = _process_repos.get(settings.db_url)
    if repo is None:
        repo = _process_repos[settings.db_url] = open_repository(settings)
    return run_job(job_id, settings=settings, repo=repo)


class JournalOutcomes:
    """Outcomes read back from the journal, for an executor without a result channel (Celery).

    Implements :class:`~meshmark.pipeline.executors.base.OutcomeSource`.
    """

    def __init__(self, repo: Repository, lease: float = LEASE_SECONDS) -> None:
        self.repo = repo
        self.lease = lease

    def outcome(self, job_id: int) -> JobOutcome | None:
        """A finished job's outcome; the asset comes from its issue record."""
        job = self.repo.journal.get(job_id)
        if job.state not in (JOB_DONE, JOB_FAILED):
            return None
        asset_id, n_vertices = None, 0
        if job.state == JOB_DONE and Path(job.output_path).is_file():
            issue = self.repo.find_issue_by_output_hash(sha256_file(job.output_path))
            if issue is not None:
                asset_id = issue.asset_id
                n_vertices = self.repo.get_asset(issue.asset_id).n_vertices
        seconds = max((job.updated_at - job.created_at).total_seconds(), 0.0)
        return JobOutcome(
            job_id, job.state, job.owner_id, job.input_path, job.output_path, asset_id=asset_id,
            n_vertices=n_vertices, error=job.error, permanent=job.state == JOB_FAILED,
            seconds=seconds, worker=job.worker,
        )

    def abandoned(self, job_id: int) -> bool:
        """Running, but its holder's heartbeat is older than the lease."""
        job = self.repo.journal.get(job_id)
        silent = (utcnow() - job.updated_at).total_seconds()
        return job.state == JOB_RUNNING and silent > self.lease


def abandoned_outcome(job_id: int, exc: BaseException) -> JobOutcome:
    """The outcome of a job whose pool process died under it (the job is released after)."""
    return JobOutcome(job_id, OUTCOME_ABANDONED, error=f"worker process died: {exc}")
