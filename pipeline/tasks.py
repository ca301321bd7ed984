"""Celery: meshmark's tasks for a worker fleet, and the app the workers load.

Run workers (the registry on PostgreSQL, the broker Redis or RabbitMQ, both from the settings:
``MESHMARK_DB`` and ``[daemon] broker_url`` in ``meshmark.toml``)::

    celery -A meshmark.pipeline.tasks worker --concurrency 1 -Q meshmark

and set ``[daemon] executor = "celery"`` for ``meshmark watch`` / ``meshmark batch`` to send their
jobs there (:class:`~meshmark.pipeline.executors.celery.CeleryExecutor`, which also describes the
delivery settings).

Exactly once is the journal's job, not the broker's: :func:`ingest_job` claims its job with one
conditional UPDATE, so a redelivered message whose job is done is a no-op, and one whose job is
running under a live heartbeat retries later (the holder may still die).

Task signatures for an asset store's own Celery app (import this module, route ``meshmark.*``)::

    from meshmark.pipeline import tasks as meshmark_tasks
    app.conf.task_routes = {"meshmark.*": {"queue": "meshmark"}}
    meshmark_tasks.ingest_file.s("/data/chair.glb", ["alice", "bob"], "/deliveries/chair").delay()
    meshmark_tasks.scan_file.s("/uploads/leak.ply").delay()   # result: the scan's JSON

``meshmark.ingest_job(job_id) -> JobOutcome dict``, ``meshmark.ingest_jobs(job_ids) -> [JobOutcome
dict]`` (the jobs of one input, read once), ``meshmark.ingest_file(path, owner_ids, out,
asset_id=None) -> [IssueResult dict]`` (the embed use case), ``meshmark.scan_file(path) ->
ScanResult dict``. The tasks are ``shared_task``: they bind to whichever app is current, this
module's or yours.
"""

from __future__ import annotations

import os
from typing import Any

from celery import Celery, Task, shared_task

from meshmark.core.errors import MeshmarkError
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.executors.celery import INGEST_JOB_TASK, INGEST_JOBS_TASK, configure


def _settings_broker() -> str | None:
    """The broker URL from meshmark's settings (flags do not reach a worker: env and file do)."""
    try:
        return load_settings().broker_url
    except MeshmarkError:  # importing the tasks must not fail; the worker reports it on use
        return None


app = configure(Celery("meshmark"), _settings_broker())

_worker_state: dict[str, Any] = {}


def _worker_context() -> tuple[Settings, Repository]:
    """This worker process's settings and open registry (opened once, after the pool forked)."""
    pid = os.getpid()
    if _worker_state.get("pid") != pid:
        from meshmark.pipeline.connect import open_repository

        settings = load_settings()
        _worker_state.update(pid=pid, settings=settings, repo=open_repository(settings))
    return _worker_state["settings"], _worker_state["repo"]


@shared_task(
    bind=True, name=INGEST_JOB_TASK, acks_late=True, reject_on_worker_lost=True,
    max_retries=None, ignore_result=True,
)
def ingest_job(self: Task, job_id: int) -> dict[str, Any]:
    """Run one journaled job (see :func:`meshmark.pipeline.worker.run_job`); idempotent."""
    from meshmark.pipeline.worker import LEASE_SECONDS, OUTCOME_BUSY, run_job, worker_name

    settings, repo = _worker_context()
    outcome = run_job(int(job_id), settings=settings, repo=repo, worker=worker_name())
    if outcome.state == OUTCOME_BUSY:  # a live worker holds it; look again when its lease ends
        raise self.retry(countdown=LEASE_SECONDS)
    return outcome.to_dict()


@shared_task(
    bind=True, name=INGEST_JOBS_TASK, acks_late=True, reject_on_worker_lost=True,
    max_retries=None, ignore_result=True,
)
def ingest_jobs(self: Task, job_ids: list[int]) -> list[dict[str, Any]]:
    """Run the journaled jobs of one input together (see :func:`meshmark.pipeline.worker.run_jobs`):
    one read and analysis for all its owners; idempotent like :func:`ingest_job`."""
    from meshmark.pipeline.worker import LEASE_SECONDS, OUTCOME_BUSY, run_jobs, worker_name

    settings, repo = _worker_context()
    outcomes = run_jobs([int(i) for i in job_ids], settings=settings, repo=repo,
                        worker=worker_name())
    busy = [o.job_id for o in outcomes if o.state == OUTCOME_BUSY]
    if busy:  # live workers hold these; look again when their lease ends
        raise self.retry(args=[busy], countdown=LEASE_SECONDS)
    return [o.to_dict() for o in outcomes]


@shared_task(name="meshmark.ingest_file", acks_late=True, reject_on_worker_lost=True)
def ingest_file(
    path: str, owner_ids: list[str], out: str, asset_id: str | None = None
) -> list[dict[str, Any]]:
    """Mark ``path`` for each owner (see :func:`meshmark.pipeline.embed.embed_file`)."""
    from meshmark.pipeline.embed import embed_file

    settings, repo = _worker_context()
    results = embed_file(path, owner_ids, out, asset_id=asset_id, settings=settings, repo=repo)
    return [r.to_dict() for r in results]


@shared_task(name="meshmark.scan_file", acks_late=True, reject_on_worker_lost=True)
def scan_file(path: str) -> dict[str, Any]:
    """Scan ``path`` against the whole registry (see :func:`meshmark.pipeline.scan.scan_file`)."""
    from meshmark.pipeline.scan import scan_file as scan

    settings, repo = _worker_context()
    return scan(path, settings=settings, repo=repo).to_dict()
