"""``meshmark batch``: the daemon's work done once over a folder, in parallel, then a summary.

    summary = run_batch("models/", "deliveries/", owner_ids=["alice", "bob"],
                        settings=settings, repo=repo)
    summary.to_dict()   # what ``meshmark batch --json`` prints

With owners, every model under the folder goes to ``OUTBOX/<owner>/<relative path>``; without,
the folder has the INBOX layout (``<owner>/<relative path>``). Every (input, owner, output) is a
job in the registry's journal, so a second run over the same folder redoes nothing done and
retries what failed; the jobs of one input run together in one worker, which reads, cleans,
analyses and hashes the file once for all its owners. Unlike the daemon, a batch run never
moves its inputs: failures are reported in the summary (and ``meshmark status``), the folder
stays as the user left it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.models import JOB_DONE, JOB_FAILED
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.embed import check_owners
from meshmark.pipeline.executors import open_executor
from meshmark.pipeline.executors.base import Executor, refusal_text
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import JobPlan, plan_folder
from meshmark.pipeline.worker import (
    MAX_WORKER_DEATHS,
    OUTCOME_ABANDONED,
    OUTCOME_BUSY,
    JobOutcome,
    enqueue_many,
    reset_dead_local_workers,
    worker_deaths_reason,
)

Progress = Callable[[JobOutcome | None], None]
_BUSY_RETRY_SECONDS = 2.0


@dataclass
class BatchSummary:
    """What a batch run did; ``skipped`` were already done in the journal."""

    files: int = 0
    jobs: int = 0
    delivered: int = 0
    skipped: int = 0
    failed: int = 0
    refused: int = 0
    seconds: float = 0.0
    vertices: int = 0
    workers: int = 0
    executor: str = ""
    files_delivered: int = 0
    failures: list[dict[str, Any]] = field(default_factory=list)

    @property
    def models_per_minute(self) -> float:
        """Input files whose every copy was delivered in this run, per minute of wall time."""
        return 60.0 * self.files_delivered / self.seconds if self.seconds > 0 else 0.0

    @property
    def vertices_per_second(self) -> float:
        """Vertices of delivered copies per second of wall time."""
        return self.vertices / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` summary."""
        return {
            "files": self.files,
            "files_delivered": self.files_delivered,
            "jobs": self.jobs,
            "delivered": self.delivered,
            "skipped": self.skipped,
            "failed": self.failed,
            "refused": self.refused,
            "seconds": round(self.seconds, 3),
            "models_per_minute": round(self.models_per_minute, 2),
            "vertices_per_second": round(self.vertices_per_second, 1),
            "workers": self.workers,
            "executor": self.executor,
            "failures": self.failures,
        }


def _check_folders(folder: Path, outbox: Path) -> None:
    """DIR must be an existing folder (a missing one, or a file, marked nothing and exited 0,
    as if it had succeeded) and OUTBOX a folder (or not there yet: it is made); a file OUTBOX
    failed every job, one by one, after reading it."""
    if not folder.exists():
        raise MeshmarkError("no such folder", str(folder))
    if not folder.is_dir():
        raise MeshmarkError("not a folder: batch marks the models under a folder "
                            "(`meshmark embed` marks one file)", str(folder))  # fmt: skip
    if outbox.exists() and not outbox.is_dir():
        raise MeshmarkError("the outbox must be a folder, not a file", str(outbox))


def _check_outbox_outside(folder: Path, outbox: Path) -> None:
    """An OUTBOX inside DIR would be read by the next run: every delivered copy marked again
    and registered as a new asset (the daemon refuses the same layout)."""
    real_folder, real_outbox = folder.resolve(), outbox.resolve()
    if real_outbox == real_folder or real_folder in real_outbox.parents:
        raise MeshmarkError("the outbox must not be inside the folder being marked", str(outbox))


def run_batch(
    folder: str | Path,
    outbox: str | Path,
    *,
    owner_ids: list[str] | None = None,
    settings: Settings,
    repo: Repository,
    workers: int | None = None,
    on_planned: Callable[[int], None] | None = None,
    progress: Progress | None = None,
) -> BatchSummary:
    """Plan, journal and run every job of ``folder``; see the module docstring.

    ``on_planned(total)`` is called once the number of jobs is known, ``progress(outcome)`` after
    each job (``None`` for a job already done), so the CLI can draw a progress bar.
    """
    started = time.monotonic()
    folder, outbox = Path(folder), Path(outbox)
    _check_folders(folder, outbox)
    _check_outbox_outside(folder, outbox)
    if owner_ids:  # a mistyped or disabled --owner: one error now, not one failure per file
        check_owners(repo, owner_ids)
    plans, refused = plan_folder(folder, outbox, owner_ids)
    summary = BatchSummary(refused=len(refused), executor=settings.executor)
    summary.failures += [{"file": str(p), "owner_id": None, "error": r} for p, r in refused]
    summary.files = len({p.input_path for p in plans})
    summary.jobs = len(plans)
    if on_planned:
        on_planned(len(plans))
    reset_dead_local_workers(repo.journal)

    # The pool starts (its processes import and load kernels) while this process hashes and
    # journals: each input's jobs go out as soon as they are journaled.
    executor = open_executor(settings, repo, workers)
    summary.workers = executor.workers
    finished: dict[int, JobOutcome] = {}
    retry_at: dict[int, float] = {}
    deaths: dict[int, int] = {}  # worker processes that died under a job
    jobs_of_file: dict[str, set[int]] = {}
    try:
        for digest, files in _by_content(plans).items():
            # One group per input's bytes: one worker reads and analyses it once for every
            # owner (and registers its asset once: two workers would race to create it).
            group: list[int] = []
            for input_path, owners_plans in files.items():
                for job in enqueue_many(repo, owners_plans, digest):
                    jobs_of_file.setdefault(str(input_path), set()).add(job.id)
                    if job.state == JOB_DONE:
                        summary.skipped += 1
                        if progress:
                            progress(None)
                        continue
                    if job.state == JOB_FAILED:
                        repo.journal.retry(job.id)
                    group.append(job.id)
            if group:
                _submit(executor, group)
        while executor.outstanding() or retry_at:
            for outcome in executor.poll(0.5):
                if outcome.state == OUTCOME_ABANDONED:  # its process died: free the claim
                    repo.journal.release([outcome.job_id])
                    deaths[outcome.job_id] = deaths.get(outcome.job_id, 0) + 1
                    if deaths[outcome.job_id] >= MAX_WORKER_DEATHS:  # not forever: fail it
                        outcome = _failed_for_good(repo, outcome, deaths[outcome.job_id])
                if outcome.state in (OUTCOME_BUSY, OUTCOME_ABANDONED):
                    retry_at[outcome.job_id] = time.monotonic() + _BUSY_RETRY_SECONDS
                    continue
                finished[outcome.job_id] = outcome
                _count(summary, outcome)
                if progress:
                    progress(outcome)
            now = time.monotonic()
            for job_id, when in list(retry_at.items()):
                if when <= now:
                    retry_at.pop(job_id)
                    _submit(executor, [job_id])
            if not executor.outstanding() and retry_at:
                time.sleep(0.1)
    except BaseException:
        repo.journal.release(executor.close(cancel=True))
        raise
    executor.close()
    from meshmark.pipeline.shortlist import refresh  # numba: only once a batch has run

    refresh(repo)  # the new assets' descriptors join the stored shortlist index, once per batch
    summary.seconds = time.monotonic() - started
    summary.files_delivered = sum(
        1 for ids in jobs_of_file.values()
        if any(i in finished for i in ids)
        and all(finished[i].state == JOB_DONE for i in ids if i in finished)
    )
    return summary


def _by_content(plans: list[JobPlan]) -> dict[str, dict[Path, list[JobPlan]]]:
    """The plans grouped by their input's hash, then by input file (each file hashed once; the
    worker checks the hash again before it reads)."""
    groups: dict[str, dict[Path, list[JobPlan]]] = {}
    digests: dict[Path, str] = {}
    for plan in plans:
        if plan.input_path not in digests:
            digests[plan.input_path] = sha256_file(plan.input_path)
        files = groups.setdefault(digests[plan.input_path], {})
        files.setdefault(plan.input_path, []).append(plan)
    return groups


def _failed_for_good(repo: Repository, outcome: JobOutcome, deaths: int) -> JobOutcome:
    """The job's worker process died under it ``deaths`` times: record it failed, with why."""
    job = repo.journal.mark_failed(outcome.job_id, worker_deaths_reason(deaths, outcome.error))
    return JobOutcome(outcome.job_id, JOB_FAILED, job.owner_id, job.input_path,
                      job.output_path, error=job.error, permanent=True)


def _count(summary: BatchSummary, outcome: JobOutcome) -> None:
    if outcome.state == JOB_DONE:
        if outcome.noop:
            summary.skipped += 1
        else:
            summary.delivered += 1
            summary.vertices += outcome.n_vertices
    else:
        summary.failed += 1
        summary.failures.append(
            {"file": outcome.input_path, "owner_id": outcome.owner_id, "error": outcome.error}
        )


def _submit(executor: Executor, job_ids: list[int]) -> None:
    """Hand jobs to the executor; a queue that refuses them (the Celery broker down) is an error
    naming it, not an internal one: the jobs stay journaled as pending for the next run."""
    try:
        executor.submit_many(job_ids)
    except Exception as exc:  # kombu/redis/amqp errors have no common base class
        reason = refusal_text(exc)
        raise MeshmarkError(f"the {executor.name} job queue refused the jobs ({reason}); they "
                            "stay journaled: run the batch again once it is back") from None
