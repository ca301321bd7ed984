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
import logging
import os
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.errors import RegistryError
from meshmark.db.journal import Journal
from meshmark.db.models import JOB_DONE, JOB_FAILED, JOB_RUNNING, Job, utcnow
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.errors import OutputError
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import JobPlan, sweep_temp_outputs

if TYPE_CHECKING:
    from meshmark.pipeline.embed import SharedSource

log = logging.getLogger(__name__)

# A running job's heartbeat interval, and the silence after which its worker counts as dead.
HEARTBEAT_SECONDS = 3.0
LEASE_SECONDS = 20.0

# JobOutcome.state values besides the journal's done/failed.
OUTCOME_BUSY = "busy"  # another live worker holds the job
OUTCOME_ABANDONED = "abandoned"  # stopped on shutdown; back to pending
MAX_WORKER_DEATHS = 3  # a file its worker process died under this often fails for good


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


def enqueue_many(repo: Repository, plans: list[JobPlan], input_sha256: str) -> list[Job]:
    """Journal the plans of one input (its owners) in one transaction; see :func:`enqueue`."""
    return repo.journal.enqueue_many(
        (str(plan.input_path), input_sha256, plan.owner_id, str(plan.output_path))
        for plan in plans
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
    """Background refresh of running jobs' ``updated_at`` while the work goes on."""

    def __init__(self, journal: Journal, job_ids: list[int], worker: str) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, args=(journal, list(job_ids), worker), daemon=True,
            name=f"heartbeat-{job_ids[0]}",
        )

    def _beat(self, journal: Journal, job_ids: list[int], worker: str) -> None:
        while not self._stop.wait(HEARTBEAT_SECONDS):
            # A busy registry: the next beat tries again, the lease is generous.
            with contextlib.suppress(RegistryError):
                journal.touch_many(job_ids, worker)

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
    [outcome] = run_jobs([job_id], settings=settings, repo=repo, worker=worker)
    return outcome


def run_jobs(
    job_ids: Sequence[int], *, settings: Settings, repo: Repository, worker: str | None = None
) -> list[JobOutcome]:
    """Do several journaled jobs exactly once; the jobs of one input share one read.

    Each job is claimed by its own conditional UPDATE (all in one transaction) and ends done or
    failed on its own, as :func:`run_job` says. The claimed jobs of one input file (its owners in
    ``meshmark batch --owner a --owner b``) share one hash check, one read, one cleaning and one
    analysis (:func:`~meshmark.pipeline.embed.embed_copies`) and one heartbeat; files of the same
    bytes (one model dropped into several owners' INBOX folders) are each read but analysed once
    (:class:`~meshmark.pipeline.embed.SharedSource`). Outcomes come back in the order of
    ``job_ids``.
    """
    journal = repo.journal
    worker = worker or worker_name()
    ids = list(dict.fromkeys(int(i) for i in job_ids))
    taken_over: set[int] = set()
    claimed = set(journal.claim_many(ids, worker, LEASE_SECONDS, taken_over))
    jobs = {job.id: job for job in journal.get_many(ids)}
    missing = [i for i in ids if i not in jobs]
    if missing:
        journal.release(claimed)
        raise RegistryError(f"no job {missing[0]}")
    outcomes: dict[int, JobOutcome] = {}
    for job_id in sorted(taken_over):
        outcome = _after_silent_holders(journal, jobs[job_id], worker)
        if outcome is not None:  # its holders died too often: not again
            claimed.discard(job_id)
            outcomes[job_id] = outcome
    by_input: dict[str, list[Job]] = {}
    for job_id in ids:
        job = jobs[job_id]
        if job_id in outcomes:
            continue
        if job_id in claimed:
            by_input.setdefault(job.input_path, []).append(job)
            continue
        state = job.state if job.state in (JOB_DONE, JOB_FAILED) else OUTCOME_BUSY
        outcomes[job_id] = JobOutcome(
            job_id, state, job.owner_id, job.input_path, job.output_path, error=job.error,
            permanent=state == JOB_FAILED, noop=True, worker=worker,
        )
    from meshmark.pipeline.embed import SharedSource

    shared = SharedSource()  # files of the same bytes (one drop for several owners): one analysis
    for path, group in by_input.items():
        outcomes.update(_run_input(path, group, shared, settings=settings, repo=repo,
                                   worker=worker))
    return [outcomes[i] for i in ids]


def _after_silent_holders(journal: Journal, job: Job, worker: str) -> JobOutcome | None:
    """A job taken over from a silent holder (a Celery worker killed under it: its message
    comes back): None to run it again, or, once ``MAX_WORKER_DEATHS`` holders have died
    (each earlier claim that did not finish it), its failure, so that a file which kills its
    worker is quarantined instead of going round the fleet forever."""
    deaths = job.attempts - 1
    if deaths < MAX_WORKER_DEATHS:
        log.warning("job %d: its holder went silent; running it again (attempt %d of %d)",
                    job.id, job.attempts, MAX_WORKER_DEATHS)
        return None
    reason = worker_deaths_reason(deaths, "its heartbeat stopped")
    _try_mark_failed(journal, job.id, reason)
    return JobOutcome(job.id, JOB_FAILED, job.owner_id, job.input_path, job.output_path,
                      error=reason, permanent=True, worker=worker)


def _run_input(
    path: str, jobs: list[Job], shared: SharedSource, *, settings: Settings, repo: Repository,
    worker: str,
) -> dict[int, JobOutcome]:
    """The claimed jobs of one input file: one hash check, then its owners' copies together."""
    from meshmark.pipeline.embed import IssueResult, embed_copies

    journal = repo.journal
    started = time.monotonic()
    failed: dict[int, tuple[str, bool]] = {}  # job id -> (reason, permanent)
    issued: dict[int, IssueResult] = {}
    n_vertices: dict[str, int] = {}
    try:
        with _Heartbeat(journal, [job.id for job in jobs], worker):
            digest = sha256_file(path)
            current = [job for job in jobs if job.input_sha256 == digest]
            for job in jobs:
                if job.input_sha256 != digest:
                    failed[job.id] = ("input changed after it was queued", True)
            for job in current:
                sweep_temp_outputs(Path(job.output_path))  # what a killed run left beside it
            for round_ in _rounds(current):  # an owner once per call
                results = embed_copies(
                    path, {job.owner_id: job.output_path for job in round_},
                    source_sha256=digest, shared=shared, settings=settings, repo=repo,
                )
                for job in round_:
                    result = results[job.owner_id]
                    if isinstance(result, IssueResult):
                        issued[job.id] = result
                    else:
                        failed[job.id] = _reason(result)
            for asset_id in {issue.asset_id for issue in issued.values()}:
                n_vertices[asset_id] = repo.get_asset(asset_id).n_vertices
        journal.mark_done_many(list(issued))
    except Exception as exc:  # the input's fault, or the registry's: every job of the input
        reason, permanent = _reason(exc)
        issued.clear()
        failed.update((job.id, (reason, permanent)) for job in jobs if job.id not in failed)
    seconds = time.monotonic() - started
    outcomes: dict[int, JobOutcome] = {}
    for job in jobs:
        base: dict[str, Any] = {"owner_id": job.owner_id, "input_path": job.input_path,
                                "output_path": job.output_path, "worker": worker,
                                "seconds": seconds}
        if job.id in issued:
            asset_id = issued[job.id].asset_id
            outcomes[job.id] = JobOutcome(job.id, JOB_DONE, **base, asset_id=asset_id,
                                          n_vertices=n_vertices[asset_id])
        else:
            reason, permanent = failed[job.id]
            _try_mark_failed(journal, job.id, reason)
            outcomes[job.id] = JobOutcome(job.id, JOB_FAILED, **base, error=reason,
                                          permanent=permanent)
    return outcomes


def _rounds(jobs: list[Job]) -> list[list[Job]]:
    """Split jobs so that no owner appears twice in one round (the same owner, two outputs)."""
    rounds: list[list[Job]] = []
    for job in jobs:
        for round_ in rounds:
            if all(other.owner_id != job.owner_id for other in round_):
                round_.append(job)
                break
        else:
            rounds.append([job])
    return rounds


def _reason(exc: BaseException) -> tuple[str, bool]:
    """A failure's one-line reason, and whether it is the input's fault (permanent)."""
    if isinstance(exc, (RegistryError, OutputError)):  # the system's fault: retryable
        return str(exc), False
    if isinstance(exc, MeshmarkError):
        return str(exc), True
    return f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}", True


def _try_mark_failed(journal: Journal, job_id: int, reason: str) -> None:
    # Unrecorded, the job stays running; its lease expires and a later claim retries it.
    with contextlib.suppress(RegistryError):
        journal.mark_failed(job_id, reason)


_process_repos: dict[str, Repository] = {}


def run_jobs_in_process(job_ids: Sequence[int], settings: Settings) -> list[JobOutcome]:
    """:func:`run_jobs` in a pool process, with that process's registry opened once."""
    from meshmark.pipeline.connect import open_repository

    repo = _process_repos.get(settings.db_url)
    if repo is None:
        repo = _process_repos[settings.db_url] = open_repository(settings)
    return run_jobs(job_ids, settings=settings, repo=repo)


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


def worker_deaths_reason(deaths: int, error: str | None) -> str:
    """Why a job failed after its worker process died under it ``deaths`` times."""
    return f"the worker process died {deaths} times while marking this file (last: {error})"


def abandoned_outcome(job_id: int, exc: BaseException) -> JobOutcome:
    """The outcome of a job whose pool process died under it (the job is released after)."""
    return JobOutcome(job_id, OUTCOME_ABANDONED, error=f"worker process died: {exc}")
