"""Celery: meshmark's tasks for a worker fleet, and the app that runs them.

Run workers (the registry on PostgreSQL, the broker Redis or RabbitMQ, both from the settings:
``MESHMARK_DB`` and ``[daemon] broker_url`` in ``meshmark.toml``)::

    celery -A meshmark.plugins.executors.celery_app worker --concurrency 1 -Q meshmark

and set ``[daemon] executor = "celery"`` for ``meshmark watch`` / ``meshmark batch`` to send their
jobs there. Delivery settings: ``task_acks_late`` (a message is acknowledged after the task ran,
so a killed worker's message comes back), ``worker_prefetch_multiplier = 1`` (a worker holds one
message, not a backlog a crash would strand; on Redis also ``worker_disable_prefetch``, since
Redis does not honour the limit), ``worker_max_tasks_per_child``
(``MESHMARK_CELERY_MAX_TASKS_PER_CHILD``, 50: a fresh child process now and then bounds leaks of
pymeshlab), ``task_reject_on_worker_lost`` (a child killed mid-task requeues its message).

Exactly once is the journal's job, not the broker's: :func:`ingest_job` claims its job with one
conditional UPDATE, so a redelivered message whose job is done is a no-op, and one whose job is
running under a live heartbeat retries later (the holder may still die). The driver
(:class:`CeleryExecutor`) resubmits jobs whose heartbeat went silent, so a SIGKILLed worker's job
is redone in seconds, without waiting for Redis's visibility timeout.

Task signatures for an asset store's own Celery app (import this module, route ``meshmark.*``)::

    from meshmark.plugins.executors import celery_app as meshmark_tasks
    app.conf.task_routes = {"meshmark.*": {"queue": "meshmark"}}
    meshmark_tasks.ingest_file.s("/data/chair.glb", ["alice", "bob"], "/deliveries/chair").delay()
    meshmark_tasks.scan_file.s("/uploads/leak.ply").delay()   # result: the scan's JSON

``meshmark.ingest_job(job_id) -> JobOutcome dict``, ``meshmark.ingest_file(path, owner_ids, out,
asset_id=None) -> [IssueResult dict]``, ``meshmark.scan_file(path) -> ScanResult dict``. The tasks
are ``shared_task``: they bind to whichever app is current, this module's or yours.
"""

from __future__ import annotations

import os
import time
from typing import Any

from celery import Celery, shared_task

from meshmark.plugins.executors.base import Executor, JournalView

QUEUE = "meshmark"
DEFAULT_BROKER = "redis://127.0.0.1:6379/0"
ENV_MAX_TASKS_PER_CHILD = "MESHMARK_CELERY_MAX_TASKS_PER_CHILD"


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


def _settings_broker() -> str | None:
    """The broker URL from meshmark's settings (flags do not reach a worker: env and file do)."""
    from meshmark.core.errors import MeshmarkError
    from meshmark.pipeline.config import load_settings

    try:
        return load_settings().broker_url
    except MeshmarkError:  # importing the tasks must not fail; the worker reports it on use
        return None


app = configure(Celery("meshmark"), _settings_broker())

_worker_state: dict[str, Any] = {}


def _worker_context() -> tuple[Any, Any]:
    """This worker process's settings and open registry (opened once, after the pool forked)."""
    pid = os.getpid()
    if _worker_state.get("pid") != pid:
        from meshmark.pipeline.config import load_settings
        from meshmark.pipeline.registry import open_repository

        settings = load_settings()
        _worker_state.update(pid=pid, settings=settings, repo=open_repository(settings))
    return _worker_state["settings"], _worker_state["repo"]


@shared_task(
    bind=True, name="meshmark.ingest_job", acks_late=True, reject_on_worker_lost=True,
    max_retries=None, ignore_result=True,
)
def ingest_job(self: Any, job_id: int) -> dict[str, Any]:
    """Run one journaled job (see :func:`meshmark.pipeline.jobs.run_job`); idempotent."""
    from meshmark.pipeline.jobs import LEASE_SECONDS, OUTCOME_BUSY, run_job, worker_name

    settings, repo = _worker_context()
    outcome = run_job(int(job_id), settings=settings, repo=repo, worker=worker_name())
    if outcome.state == OUTCOME_BUSY:  # a live worker holds it; look again when its lease ends
        raise self.retry(countdown=LEASE_SECONDS)
    return outcome.to_dict()


@shared_task(name="meshmark.ingest_file", acks_late=True, reject_on_worker_lost=True)
def ingest_file(
    path: str, owner_ids: list[str], out: str, asset_id: str | None = None
) -> list[dict[str, Any]]:
    """Mark ``path`` for each owner (see :func:`meshmark.pipeline.ingest.ingest_file`)."""
    from meshmark.pipeline.ingest import ingest_file as ingest

    settings, repo = _worker_context()
    results = ingest(path, owner_ids, out, asset_id=asset_id, settings=settings, repo=repo)
    return [r.to_dict() for r in results]


@shared_task(name="meshmark.scan_file", acks_late=True, reject_on_worker_lost=True)
def scan_file(path: str) -> dict[str, Any]:
    """Scan ``path`` against the whole registry (see :func:`meshmark.pipeline.scan.scan_file`)."""
    from meshmark.pipeline.scan import scan_file as scan

    settings, repo = _worker_context()
    return scan(path, settings=settings, repo=repo).to_dict()


class CeleryExecutor(Executor):
    """Sends job ids to Celery workers; reads outcomes back from the journal.

    No result backend is needed: the journal is the result. A job whose holder went silent
    (``journal.abandoned``) is sent again; the claim makes the duplicate harmless.
    """

    name = "celery"

    def __init__(self, journal: JournalView, broker_url: str | None = None,
                 poll_interval: float = 0.25, resend_after: float = 20.0) -> None:
        self._journal = journal
        self._app = configure(Celery("meshmark-driver"), broker_url) if broker_url else app
        self._poll_interval = poll_interval
        self._resend_after = resend_after
        self._outstanding: dict[int, float] = {}  # job id -> when last sent
        self._last_progress = time.monotonic()

    def submit(self, job_id: int) -> None:
        self._app.send_task("meshmark.ingest_job", args=[int(job_id)], queue=QUEUE)
        self._outstanding[int(job_id)] = time.monotonic()

    def poll(self, timeout: float) -> list[Any]:
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            outcomes = []
            now = time.monotonic()
            stalled = now - self._last_progress > self._resend_after
            for job_id in list(self._outstanding):
                outcome = self._journal.outcome(job_id)
                if outcome is not None:
                    self._outstanding.pop(job_id)
                    outcomes.append(outcome)
                elif now - self._outstanding[job_id] > self._resend_after and (
                    stalled or self._journal.abandoned(job_id)
                ):
                    # A silent holder, or no progress at all: messages may sit unacknowledged
                    # with a dead worker until the broker's visibility timeout. Send again.
                    self.submit(job_id)
            if outcomes:
                self._last_progress = time.monotonic()
            if outcomes or not self._outstanding or time.monotonic() >= deadline:
                return outcomes
            time.sleep(min(self._poll_interval, max(deadline - time.monotonic(), 0.0)))

    def outstanding(self) -> set[int]:
        return set(self._outstanding)

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        # Queued messages stay with the workers: the journal lets the next run find them.
        self._outstanding.clear()
        return []
