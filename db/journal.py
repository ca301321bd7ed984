"""The job journal: one row per (input file, owner, output file), and every query on it.

The drop-folder daemon and ``meshmark batch`` journal their work here; workers claim, heartbeat
and finish jobs here; ``meshmark status`` reads it. States: ``pending -> running -> done |
failed`` (``failed -> pending`` on a retry, ``running -> pending`` when a holder is gone).

Exactly once: :meth:`Journal.claim` takes a job with one conditional UPDATE (pending, or running
under a heartbeat older than the lease), so two workers handed the same job (a redelivered
Celery message) cannot both win; :meth:`Journal.touch` is the heartbeat. Every method runs in its
own short transaction of the :class:`~meshmark.db.database.Database`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from datetime import datetime, timedelta

from sqlalchemy import Update, and_, func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import (
    JOB_DONE,
    JOB_FAILED,
    JOB_PENDING,
    JOB_RUNNING,
    JOB_STATES,
    Job,
    utcnow,
)

log = logging.getLogger(__name__)


class Journal:
    """The jobs table of one open :class:`~meshmark.db.database.Database`."""

    def __init__(self, database: Database) -> None:
        self.database = database

    def __repr__(self) -> str:
        return f"Journal({self.database!r})"

    # ---------------------------------------------------------------- writing jobs

    def enqueue(
        self, *, input_path: str, input_sha256: str, owner_id: str, output_path: str
    ) -> Job:
        """Journal a unit of work; the same (input hash, owner, output) returns the existing job."""
        key = (input_sha256, owner_id, output_path)
        try:
            with self.database.write() as session:
                existing = self.find(session, *key)
                if existing is not None:
                    return existing
                now = utcnow()
                job = Job(
                    input_path=input_path,
                    input_sha256=input_sha256,
                    owner_id=owner_id,
                    output_path=output_path,
                    state=JOB_PENDING,
                    attempts=0,
                    created_at=now,
                    updated_at=now,
                )
                session.add(job)
                session.flush()
        except RegistryError as exc:
            if not isinstance(exc.__cause__, IntegrityError):
                raise
            with self.database.read() as session:  # lost a PostgreSQL race: theirs is ours
                existing = self.find(session, *key)
            if existing is None:
                raise
            return existing
        return job

    def enqueue_many(self, items: Iterable[tuple[str, str, str, str]]) -> list[Job]:
        """:meth:`enqueue` of several ``(input_path, input_sha256, owner_id, output_path)`` in one
        transaction (the owners of one input: one commit, not one each); in the order given."""
        items = list(items)
        try:
            with self.database.write() as session:
                jobs = []
                for input_path, input_sha256, owner_id, output_path in items:
                    job = self.find(session, input_sha256, owner_id, output_path)
                    if job is None:
                        now = utcnow()
                        job = Job(input_path=input_path, input_sha256=input_sha256,
                                  owner_id=owner_id, output_path=output_path, state=JOB_PENDING,
                                  attempts=0, created_at=now, updated_at=now)
                        session.add(job)
                        session.flush()
                    jobs.append(job)
        except RegistryError as exc:
            if not isinstance(exc.__cause__, IntegrityError):
                raise
            # Lost a PostgreSQL race on one of them: one at a time, theirs is ours.
            return [self.enqueue(input_path=i, input_sha256=h, owner_id=o, output_path=p)
                    for i, h, o, p in items]
        return jobs

    @staticmethod
    def find(session: Session, input_sha256: str, owner_id: str, output_path: str) -> Job | None:
        """The job of this (input hash, owner, output), inside an open session."""
        return session.scalars(
            select(Job).where(
                Job.input_sha256 == input_sha256,
                Job.owner_id == owner_id,
                Job.output_path == output_path,
            )
        ).first()

    def claim(self, job_id: int, worker: str, lease: float) -> bool:
        """Take this job if it is pending, or running under a heartbeat older than ``lease``.

        One conditional UPDATE: of two workers handed the same job, the second finds the row
        already changed and gets False.
        """
        return self._changed(_claim_statement(job_id, worker, lease, utcnow())) == 1

    def claim_many(self, job_ids: Iterable[int], worker: str, lease: float,
                   taken_over: set[int] | None = None) -> list[int]:
        """The jobs of ``job_ids`` this call took (see :meth:`claim`), in one transaction;
        ``taken_over`` (if given) gets those that were running under a silent holder (it died).

        Each job is still its own conditional UPDATE, so what a concurrent claim took is not
        taken twice; one commit for all of them is what a fan-out of several owners saves. The
        rows are locked in ascending id order whatever the caller's order, so two claims of
        overlapping groups wait for each other instead of deadlocking (PostgreSQL aborts one of
        two transactions that lock the same rows in opposite orders).
        """
        now = utcnow()
        wanted = list(dict.fromkeys(job_ids))
        taken: set[int] = set()
        with self.database.write() as session:
            for job_id in sorted(wanted):
                for silent in (False, True):  # pending, else running under a silent holder
                    statement = _claim_statement(job_id, worker, lease, now, only_silent=silent)
                    if int(getattr(session.execute(statement), "rowcount", 0) or 0) == 1:
                        taken.add(job_id)
                        if silent and taken_over is not None:
                            taken_over.add(job_id)
                        break
        return [job_id for job_id in wanted if job_id in taken]

    def touch_many(self, job_ids: Iterable[int], worker: str) -> int:
        """Heartbeat of several running jobs ``worker`` holds; returns how many it still holds."""
        ids = list(job_ids)
        if not ids:
            return 0
        statement = (
            update(Job)
            .where(Job.id.in_(ids), Job.state == JOB_RUNNING, Job.worker == worker)
            .values(updated_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        return self._changed(statement)

    def touch(self, job_id: int, worker: str) -> bool:
        """Heartbeat: refresh a running job ``worker`` holds; False if someone else took it."""
        statement = (
            update(Job)
            .where(Job.id == job_id, Job.state == JOB_RUNNING, Job.worker == worker)
            .values(updated_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        return self._changed(statement) == 1

    def release(self, job_ids: Iterable[int]) -> int:
        """Give abandoned running jobs back to the queue (shutdown, a killed pool process)."""
        ids = list(job_ids)
        if not ids:
            return 0
        statement = (
            update(Job)
            .where(Job.id.in_(ids), Job.state == JOB_RUNNING)
            .values(state=JOB_PENDING, worker=None, updated_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        return self._changed(statement)

    def reset_running(self, worker: str | None = None) -> int:
        """Give back the jobs a dead worker (or every worker) held; returns how many."""
        statement = update(Job).where(Job.state == JOB_RUNNING)
        if worker is not None:
            statement = statement.where(Job.worker == worker)
        statement = statement.values(state=JOB_PENDING, worker=None, updated_at=utcnow())
        count = self._changed(statement.execution_options(synchronize_session=False))
        if count:
            log.info("reset %d running job(s) of %s", count, worker or "every worker")
        return count

    def mark_done(self, job_id: int) -> Job:
        """The job's outputs are written and recorded."""
        return self._finish(job_id, JOB_DONE, None)

    def mark_done_many(self, job_ids: Iterable[int]) -> int:
        """Several jobs' outputs are written and recorded (one transaction); returns how many."""
        ids = list(job_ids)
        if not ids:
            return 0
        statement = (
            update(Job)
            .where(Job.id.in_(ids))
            .values(state=JOB_DONE, error=None, updated_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        return self._changed(statement)

    def mark_failed(self, job_id: int, error: str) -> Job:
        """The job failed with a readable reason (kept for :meth:`recent_failures`)."""
        return self._finish(job_id, JOB_FAILED, error)

    def retry(self, job_id: int) -> Job:
        """Put a failed job back in the queue, its attempts counted afresh (a worker that
        dies under it counts from there: ``attempts`` bounds the retries of silent holders)."""
        return self._finish(job_id, JOB_PENDING, None, attempts=0)

    def _finish(self, job_id: int, state: str, error: str | None,
                attempts: int | None = None) -> Job:
        with self.database.write() as session:
            job = session.get(Job, job_id)
            if job is None:
                raise RegistryError(f"no job {job_id}")
            job.state = state
            job.error = error
            if attempts is not None:
                job.attempts = attempts
            job.updated_at = utcnow()
        return job

    def _changed(self, statement: Update) -> int:
        with self.database.write() as session:
            return int(getattr(session.execute(statement), "rowcount", 0) or 0)

    # ---------------------------------------------------------------- reading jobs

    def get(self, job_id: int) -> Job:
        """The job, or a RegistryError naming the missing id."""
        with self.database.read() as session:
            job = session.get(Job, job_id)
        if job is None:
            raise RegistryError(f"no job {job_id}")
        return job

    def get_many(self, job_ids: Iterable[int]) -> list[Job]:
        """The jobs of ``job_ids`` that exist, in the order given (one read)."""
        ids = list(dict.fromkeys(job_ids))
        if not ids:
            return []
        with self.database.read() as session:
            found = {job.id: job for job in session.scalars(select(Job).where(Job.id.in_(ids)))}
        return [found[i] for i in ids if i in found]

    def running(self) -> list[Job]:
        """Every job the journal says is running (restart: whose holder is gone?)."""
        with self.database.read() as session:
            return list(session.scalars(select(Job).where(Job.state == JOB_RUNNING)))

    def pending_ids(self) -> list[int]:
        """Ids of the pending jobs, oldest first."""
        query = select(Job.id).where(Job.state == JOB_PENDING).order_by(Job.id)
        with self.database.read() as session:
            return list(session.scalars(query))

    def counts(self) -> dict[str, int]:
        """Number of jobs in each state (every state present, zero included)."""
        counts = dict.fromkeys(JOB_STATES, 0)
        with self.database.read() as session:
            for state, count in session.execute(
                select(Job.state, func.count()).group_by(Job.state)
            ):
                counts[state] = int(count)
        return counts

    def recent_failures(self, limit: int = 20) -> list[Job]:
        """The most recently failed jobs, newest first."""
        query = (
            select(Job)
            .where(Job.state == JOB_FAILED)
            .order_by(Job.updated_at.desc(), Job.id.desc())
            .limit(limit)
        )
        with self.database.read() as session:
            return list(session.scalars(query))


def _claim_statement(job_id: int, worker: str, lease: float, now: datetime, *,
                     only_silent: bool | None = None) -> Update:
    """Pending, or running under a heartbeat older than ``lease``, becomes running by ``worker``
    (``only_silent``: False, only a pending job; True, only a silent holder's)."""
    pending = Job.state == JOB_PENDING
    silent = and_(Job.state == JOB_RUNNING, Job.updated_at < now - timedelta(seconds=lease))
    takes = {None: or_(pending, silent), False: pending, True: silent}[only_silent]
    return (
        update(Job)
        .where(Job.id == job_id, takes)
        .values(state=JOB_RUNNING, worker=worker, attempts=Job.attempts + 1, updated_at=now)
        .execution_options(synchronize_session=False)
    )
