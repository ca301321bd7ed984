"""The executor interface: where journaled jobs run (a local process pool, Celery workers).

An executor only carries job ids; the work itself is :func:`meshmark.pipeline.worker.run_job` and
the truth about a job is the registry's journal. So swapping executors is configuration
(``[daemon] executor = "inprocess" | "celery"``), and a lost worker costs a retry, never a
duplicate or a gap.

    executor.submit(job_id)              # queue it
    executor.submit_many(job_ids)        # jobs of one input, run together (one read)
    for outcome in executor.poll(0.5):   # outcomes finished since the last poll
        ...
    executor.close(cancel=True)          # shutdown: ids of jobs abandoned mid-way
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Protocol

from meshmark.pipeline.worker import JobOutcome

_URL_PASSWORD = re.compile(r"(://[^:/@\s]*:)\S*@")


def refusal_text(exc: BaseException) -> str:
    """``exc``'s type and text on one line, the password of any URL in it (a broker's) replaced
    by ``***``: what a job queue's refusal may say in a log line or an error."""
    return " ".join(_URL_PASSWORD.sub(r"\1***@", f"{type(exc).__name__}: {exc}").split())


class OutcomeSource(Protocol):
    """What an executor without a result channel (Celery) reads back from the journal."""

    def outcome(self, job_id: int) -> JobOutcome | None:
        """The job's outcome if it is done or failed, else None."""
        ...

    def abandoned(self, job_id: int) -> bool:
        """True if the job is running under a heartbeat older than its lease (a dead worker)."""
        ...


class Executor(ABC):
    """Runs job ids somewhere and reports their :class:`~meshmark.pipeline.worker.JobOutcome`."""

    name: str = "executor"
    workers: int = 0  # local worker processes (0: they run elsewhere)

    @abstractmethod
    def submit(self, job_id: int) -> None:
        """Queue a job; submitting one already queued or done is harmless (the journal decides)."""

    def submit_many(self, job_ids: Sequence[int]) -> None:
        """Queue jobs to run together: the owners of one input, read and analysed once.

        An executor that cannot group them runs them one by one (this default).
        """
        for job_id in job_ids:
            self.submit(job_id)

    @abstractmethod
    def poll(self, timeout: float) -> list[JobOutcome]:
        """Wait up to ``timeout`` seconds; return the outcomes that finished since the last poll."""

    @abstractmethod
    def outstanding(self) -> set[int]:
        """Job ids submitted and not reported yet."""

    @abstractmethod
    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        """Stop; with ``cancel`` drop queued work and stop running work after ``grace`` seconds.

        Returns the ids of jobs that may have been interrupted (for the caller to release).
        """

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close(cancel=exc_info[0] is not None)
