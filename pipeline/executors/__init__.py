"""Executors: where journaled jobs run. :func:`open_executor` picks the one the settings name.

``inprocess`` (:mod:`.inprocess`, the default) is a pool of local processes; ``celery``
(:mod:`.celery`) sends job ids to Celery workers running :mod:`meshmark.pipeline.tasks`. Both run
:func:`meshmark.pipeline.worker.run_jobs` and implement :class:`.base.Executor`.
"""

from __future__ import annotations

from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.executors.base import Executor


def open_executor(settings: Settings, repo: Repository, workers: int | None = None) -> Executor:
    """The executor the settings choose: ``inprocess`` (default) or ``celery``."""
    from meshmark.pipeline.worker import JournalOutcomes, abandoned_outcome, run_jobs_in_process

    if settings.executor == "celery":
        from meshmark.pipeline.executors.celery import CeleryExecutor

        return CeleryExecutor(JournalOutcomes(repo), broker_url=settings.broker_url)
    from meshmark.pipeline.executors.inprocess import InProcessExecutor

    return InProcessExecutor(
        run_jobs_in_process, settings, workers=workers or settings.workers,
        on_error=abandoned_outcome,
    )
