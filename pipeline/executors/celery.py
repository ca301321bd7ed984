"""The Celery executor: job ids go to a worker fleet, outcomes come back from the journal.

The tasks the workers run, and the app they load, are in :mod:`meshmark.pipeline.tasks`; this
module holds what both sides share (the queue, meshmark's delivery settings) and the driver.
Delivery settings: ``task_acks_late`` (a message is acknowledged after the task ran, so a killed
worker's message comes back), ``worker_prefetch_multiplier = 1`` (a worker holds one message, not
a backlog a crash would strand; on Redis also ``worker_disable_prefetch``, since Redis does not
honour the limit), ``worker_max_tasks_per_child`` (``MESHMARK_CELERY_MAX_TASKS_PER_CHILD``, 50: a
fresh child process now and then bounds leaks of pymeshlab), ``task_reject_on_worker_lost`` (a
child killed mid-task requeues its message).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence

from celery import Celery

from meshmark.pipeline.executors.base import Executor, OutcomeSource
from meshmark.pipeline.worker import JobOutcome

QUEUE = "meshmark"
DEFAULT_BROKER = "redis://127.0.0.1:6379/0"
ENV_MAX_TASKS_PER_CHILD = "MESHMARK_CELERY_MAX_TASKS_PER_CHILD"
INGEST_JOB_TASK = "meshmark.ingest_job"
INGEST_JOBS_TASK = "meshmark.ingest_jobs"

log = logging.getLogger(__name__)


def configure(app: Celery, broker_url: str | None) -> Celery:
    """Apply meshmark's delivery settings to ``app`` (ours, or an asset store's own)."""
    app.conf.update(
        broker_url=broker_url or DEFAULT_BROKER,
        broker_connection_retry_on_startup=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        # Redis ignores the prefetch limit and drains the queue into one worker (celery#4537);
        # a SIGKILL would strand that backlog until the visibility timeout. Take one at a time.
        worker_disable_prefetch=(broker_url or DEFAULT_BROKER).startswith(("redis", "rediss")),
        worker_max_tasks_per_child=int(os.environ.get(ENV_MAX_TASKS_PER_CHILD, "50")),
        task_default_queue=QUEUE,
        task_routes={"meshmark.*": {"queue": QUEUE}},
        task_serializer="json",
        accept_content=["json"],
        result_serializer="json",
        worker_hijack_root_logger=False,
        # Redis redelivers an unacknowledged message only after this; the journal's lease is
        # what recovers a dead worker's job quickly, this is the backstop.
        broker_transport_options={"visibility_timeout": 3600},
    )
    return app


class CeleryExecutor(Executor):
    """Sends job ids to Celery workers; reads outcomes back from the journal.

    No result backend is needed: the journal is the result. A job whose holder went silent
    (``journal.abandoned``) is sent again; the claim makes the duplicate harmless, so a
    SIGKILLed worker's job is redone in seconds, without waiting for Redis's visibility timeout.
    """

    name = "celery"

    def __init__(self, journal: OutcomeSource, broker_url: str | None = None,
                 poll_interval: float = 0.25, resend_after: float = 20.0) -> None:
        self._journal = journal
        if broker_url:
            self._app = configure(Celery("meshmark-driver"), broker_url)
        else:  # the workers' own app, with the broker of the settings file and environment
            from meshmark.pipeline.tasks import app

            self._app = app
        self._poll_interval = poll_interval
        self._resend_after = resend_after
        self._outstanding: dict[int, float] = {}  # job id -> when last sent
        self._group: dict[int, tuple[int, ...]] = {}  # job id -> the jobs sent with it
        self._last_progress = time.monotonic()

    def submit(self, job_id: int) -> None:
        self.submit_many([job_id])

    def submit_many(self, job_ids: Sequence[int]) -> None:
        """One ``meshmark.ingest_jobs`` message: one worker reads the input once for them all."""
        group = tuple(dict.fromkeys(int(i) for i in job_ids))
        if not group:
            return
        if len(group) == 1:
            self._app.send_task(INGEST_JOB_TASK, args=[group[0]], queue=QUEUE)
        else:
            self._app.send_task(INGEST_JOBS_TASK, args=[list(group)], queue=QUEUE)
        now = time.monotonic()
        for job_id in group:
            self._outstanding[job_id] = now
            self._group[job_id] = group

    def poll(self, timeout: float) -> list[JobOutcome]:
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            outcomes: list[JobOutcome] = []
            now = time.monotonic()
            stalled = now - self._last_progress > self._resend_after
            for job_id in list(self._outstanding):
                outcome = self._journal.outcome(job_id)
                if outcome is not None:
                    self._outstanding.pop(job_id)
                    self._group.pop(job_id, None)
                    outcomes.append(outcome)
                elif job_id in self._outstanding and (
                    now - self._outstanding[job_id] > self._resend_after
                ) and (stalled or self._journal.abandoned(job_id)):
                    # A silent holder, or no progress at all: messages may sit unacknowledged
                    # with a dead worker until the broker's visibility timeout. Send again,
                    # with the unfinished jobs of its input.
                    group = self._group.get(job_id, (job_id,))
                    self._resend([i for i in group if i in self._outstanding
                                  and self._journal.outcome(i) is None])
            if outcomes:
                self._last_progress = time.monotonic()
            if outcomes or not self._outstanding or time.monotonic() >= deadline:
                return outcomes
            time.sleep(min(self._poll_interval, max(deadline - time.monotonic(), 0.0)))

    def _resend(self, job_ids: list[int]) -> None:
        """Send silent jobs again; a broker that refuses (down) is tried again after
        ``resend_after``: the jobs stay journaled and outstanding, and the caller (the daemon)
        must not stop over a resend it never asked for."""
        try:
            self.submit_many(job_ids)
        except Exception as exc:  # kombu/redis/amqp errors have no common base class
            now = time.monotonic()
            for job_id in job_ids:
                self._outstanding[job_id] = now
            # the type only: a broker error's text may carry its address
            log.warning("resending jobs %s: the broker refused (%s); trying again in %.0f s",
                        job_ids, type(exc).__name__, self._resend_after)

    def outstanding(self) -> set[int]:
        return set(self._outstanding)

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        # Queued messages stay with the workers: the journal lets the next run find them.
        self._outstanding.clear()
        self._group.clear()
        return []
