"""The Celery executor's resend of a silent job, when the broker refuses it.

Found for real (review session 14): ``meshmark watch`` with ``executor = "celery"``, a worker
SIGKILLed mid-job, then the broker down. Twenty seconds later ``poll`` resent the job, the send
raised ``OperationalError`` and the daemon ended with ``meshmark: internal error:
OperationalError: Error 111 connecting to ...``. A broker outage must not stop the daemon (the
first submission's refusal is already logged and retried); the resend is tried again later.
"""

from __future__ import annotations

import logging

import pytest

from meshmark.pipeline.executors.celery import CeleryExecutor
from meshmark.pipeline.worker import JobOutcome


class _Journal:
    """Job 1 is running under a dead holder until ``done`` is set."""

    def __init__(self) -> None:
        self.done = False

    def outcome(self, job_id: int) -> JobOutcome | None:
        return JobOutcome(job_id, "done") if self.done else None

    def abandoned(self, job_id: int) -> bool:
        return not self.done


class _Broker:
    """``send_task`` that refuses while ``down`` (as kombu does with Redis stopped)."""

    def __init__(self) -> None:
        self.down = False
        self.sent: list[tuple[str, list]] = []

    def send_task(self, name: str, args: list, queue: str) -> None:
        if self.down:
            raise OSError("Error 111 connecting to 127.0.0.1:6414. Connection refused.")
        self.sent.append((name, args))


@pytest.fixture
def executor() -> tuple[CeleryExecutor, _Journal, _Broker]:
    journal, broker = _Journal(), _Broker()
    ex = CeleryExecutor(journal, broker_url="redis://127.0.0.1:6414/0", poll_interval=0.01,
                        resend_after=0.05)  # fmt: skip
    ex._app = broker  # type: ignore[assignment]
    return ex, journal, broker


def test_a_resend_the_broker_refuses_is_tried_again_later_not_raised(executor, caplog):
    ex, journal, broker = executor
    ex.submit(1)
    broker.down = True
    with caplog.at_level(logging.WARNING):
        assert ex.poll(0.2) == []  # raised OSError before
    assert ex.outstanding() == {1}
    assert any("refused" in r.getMessage() for r in caplog.records)
    assert all("6414" not in r.getMessage() for r in caplog.records)  # no broker address
    broker.down = False
    ex.poll(0.2)
    assert len(broker.sent) >= 2  # sent again once the broker is back
    journal.done = True
    [outcome] = ex.poll(0.2)
    assert outcome.job_id == 1 and ex.outstanding() == set()
