"""Specification of ``meshmark batch`` and of the job journal's exactly-once claims."""

from __future__ import annotations

import json
import socket
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import update

from meshmark.db.models import Job, utcnow
from meshmark.pipeline.batch import run_batch
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.errors import EmbedError
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import JobPlan
from meshmark.pipeline.worker import LEASE_SECONDS, enqueue, run_job
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import icosphere

OWNERS = ["alice", "bob", "carol"]


@pytest.fixture
def env(meshmark_home: Path, tmp_path: Path) -> Any:
    settings = load_settings(home=meshmark_home, environ={}, n_bits=32)
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    mesh = icosphere(3)
    models = tmp_path / "models"
    for i in range(4):
        write_ply_mesh(models / f"kind{i % 2}" / f"m{i}.ply", mesh.vertices * (1 + 0.1 * i),
                       mesh.faces)
    yield settings, repo, models, tmp_path / "outbox"
    repo.close()


def outputs(outbox: Path) -> list[str]:
    return sorted(str(p.relative_to(outbox)) for p in outbox.rglob("*.ply"))


@pytest.mark.slow
def test_batch_delivers_every_copy_once_and_a_second_run_redoes_nothing(env: Any) -> None:
    settings, repo, models, outbox = env
    summary = run_batch(models, outbox, owner_ids=OWNERS, settings=settings, repo=repo)
    assert (summary.files, summary.jobs, summary.delivered, summary.failed) == (4, 12, 12, 0)
    assert summary.files_delivered == 4 and summary.vertices == 12 * 642
    assert outputs(outbox) == sorted(
        f"{o}/kind{i % 2}/m{i}.ply" for o in OWNERS for i in range(4))
    stamps = {p: p.stat().st_mtime_ns for p in outbox.rglob("*.ply")}

    again = run_batch(models, outbox, owner_ids=OWNERS, settings=settings, repo=repo)
    assert (again.delivered, again.skipped, again.failed) == (0, 12, 0)
    assert {p: p.stat().st_mtime_ns for p in outbox.rglob("*.ply")} == stamps
    issues = [i for o in OWNERS for i in repo.issues_for_owner(o)]
    assert len(issues) == 12 and len(repo.list_assets()) == 4
    assert all(sha256_file(i.output_path) == i.output_sha256 for i in issues)


@pytest.mark.slow
def test_batch_without_owners_reads_the_inbox_layout(env: Any, tmp_path: Path) -> None:
    settings, repo, models, outbox = env
    inbox = tmp_path / "inbox"
    for owner in ("alice", "bob"):
        target = inbox / owner / "sub" / "m0.ply"
        target.parent.mkdir(parents=True)
        target.write_bytes((models / "kind0" / "m0.ply").read_bytes())
    summary = run_batch(inbox, outbox, settings=settings, repo=repo)
    assert summary.delivered == 2
    assert outputs(outbox) == ["alice/sub/m0.ply", "bob/sub/m0.ply"]


@pytest.mark.slow
def test_failures_are_reported_and_inputs_left_untouched(env: Any) -> None:
    settings, repo, models, outbox = env
    bad = models / "bad.ply"
    bad.write_bytes(b"ply\nnot really")
    # an unknown owner is refused before anything is read or queued (docs/REVIEW_SESSION12.md)
    with pytest.raises(EmbedError, match="unknown owner 'nobody'"):
        run_batch(models, outbox, owner_ids=["alice", "nobody"], settings=settings, repo=repo)
    assert outputs(outbox) == [] and not any(repo.journal.counts().values())
    summary = run_batch(models, outbox, owner_ids=["alice"], settings=settings, repo=repo)
    assert summary.delivered == 4
    assert summary.failed == 1  # bad.ply
    reasons = {(Path(f["file"]).name, f["owner_id"]): f["error"] for f in summary.failures}
    assert "PLY" in reasons[("bad.ply", "alice")]
    assert bad.read_bytes() == b"ply\nnot really"
    assert repo.journal.counts()["failed"] == 1


@pytest.mark.slow
def test_a_job_held_by_a_dead_process_is_resumed_not_skipped(env: Any) -> None:
    settings, repo, models, outbox = env
    source = models / "kind0" / "m0.ply"
    job = enqueue(repo, JobPlan(source, "alice", outbox / "alice" / "kind0" / "m0.ply",
                                Path("kind0/m0.ply")))
    gone = f"{socket.gethostname()}:999999999"  # a pid that no longer exists
    assert repo.journal.claim(job.id, gone, LEASE_SECONDS)
    summary = run_batch(models, outbox, owner_ids=["alice"], settings=settings, repo=repo)
    assert summary.delivered == 4 and summary.failed == 0
    assert repo.journal.get(job.id).attempts == 2


def test_claims_are_exclusive_done_jobs_are_noops_and_silent_holders_lose_their_job(
    env: Any,
) -> None:
    settings, repo, models, outbox = env
    source = models / "kind1" / "m1.ply"
    job = enqueue(repo, JobPlan(source, "bob", outbox / "bob" / "m1.ply", Path("m1.ply")))
    assert repo.journal.claim(job.id, "remote:1", LEASE_SECONDS)
    # a redelivered message: no second owner
    assert not repo.journal.claim(job.id, "remote:2", LEASE_SECONDS)
    with repo.database.write() as session:  # remote:1 went silent a minute ago
        session.execute(update(Job).where(Job.id == job.id)
                        .values(updated_at=utcnow() - timedelta(seconds=60)))
    outcome = run_job(job.id, settings=settings, repo=repo, worker="remote:2")
    assert outcome.state == "done" and not outcome.noop and outcome.asset_id
    again = run_job(job.id, settings=settings, repo=repo, worker="remote:3")
    assert again.state == "done" and again.noop
    assert len(repo.issues_for_owner("bob")) == 1


@pytest.mark.slow
def test_cli_batch_prints_a_json_summary(env: Any, run_cli: Any) -> None:
    _settings, _repo, models, outbox = env
    result = run_cli("batch", models, "--owner", "alice", "--owner", "bob", "--out", outbox,
                     "--bits", "32", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["delivered"] == 8 and summary["failed"] == 0
    assert summary["models_per_minute"] > 0 and summary["executor"] == "inprocess"
    status = json.loads(run_cli("status", "--json").stdout)
    assert status["counts"]["done"] == 8


class _DyingExecutor:
    """A pool whose worker process dies under every job (a native crash, the OOM killer)."""

    name, workers = "dying", 1

    def __init__(self, repo: Any) -> None:
        self.repo, self.queued = repo, []

    def submit(self, job_id: int) -> None:
        self.submit_many([job_id])

    def submit_many(self, job_ids: Any) -> None:
        self.queued += list(job_ids)

    def poll(self, timeout: float) -> list[Any]:
        from meshmark.pipeline.worker import abandoned_outcome

        died, self.queued = self.queued, []
        for job_id in died:
            assert self.repo.journal.claim(job_id, "dying:1", lease=60.0)
        return [abandoned_outcome(i, RuntimeError("A process in the pool was terminated"))
                for i in died]

    def outstanding(self) -> set[int]:
        return set(self.queued)

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        return []


def test_a_file_that_keeps_killing_its_worker_fails_instead_of_looping_forever(
    env: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    import meshmark.pipeline.batch as batch
    from meshmark.pipeline.worker import MAX_WORKER_DEATHS

    settings, repo, models, outbox = env
    monkeypatch.setattr(batch, "open_executor", lambda *_a, **_k: _DyingExecutor(repo))
    monkeypatch.setattr(batch, "_BUSY_RETRY_SECONDS", 0.0)
    summary = run_batch(models / "kind0", outbox, owner_ids=["alice"], settings=settings,
                        repo=repo)
    assert summary.failed == summary.jobs == 2 and summary.delivered == 0
    assert all(f"died {MAX_WORKER_DEATHS} times" in f["error"] for f in summary.failures)
    assert repo.journal.counts()["failed"] == 2
    assert sorted(p.name for p in (models / "kind0").iterdir()) == ["m0.ply", "m2.ply"]


def test_a_job_whose_holders_keep_dying_fails_instead_of_running_forever(env: Any) -> None:
    """Celery redelivers a killed worker's message (``task_reject_on_worker_lost``) and the next
    worker takes the job over from its silent holder. Found on the real stack (review session
    14): five SIGKILLs in a row, attempts 6, not one log line; a file that kills its worker would
    go round forever. After MAX_WORKER_DEATHS silent holders the job fails, with the reason, as
    the in-process executor's does (the daemon then quarantines it)."""
    from meshmark.pipeline.worker import MAX_WORKER_DEATHS

    settings, repo, models, outbox = env
    source = models / "kind1" / "m1.ply"
    target = outbox / "bob" / "m1.ply"
    job = enqueue(repo, JobPlan(source, "bob", target, Path("m1.ply")))

    def dies(worker: str) -> None:  # takes the job, then goes silent past its lease
        assert repo.journal.claim(job.id, worker, LEASE_SECONDS)
        with repo.database.write() as session:
            session.execute(update(Job).where(Job.id == job.id)
                            .values(updated_at=utcnow() - timedelta(seconds=60)))

    for n in range(MAX_WORKER_DEATHS):
        dies(f"remote:{n}")
    outcome = run_job(job.id, settings=settings, repo=repo, worker="remote:last")
    assert outcome.state == "failed" and outcome.permanent, outcome
    assert f"died {MAX_WORKER_DEATHS} times" in (outcome.error or "")
    assert repo.journal.get(job.id).state == "failed" and not target.exists()
    assert source.exists() and repo.issues_for_owner("bob") == []


def test_a_job_whose_holder_died_fewer_times_is_taken_over_and_done(env: Any) -> None:
    from meshmark.pipeline.worker import MAX_WORKER_DEATHS

    settings, repo, models, outbox = env
    source = models / "kind1" / "m1.ply"
    job = enqueue(repo, JobPlan(source, "bob", outbox / "bob" / "m1.ply", Path("m1.ply")))
    for n in range(MAX_WORKER_DEATHS - 1):
        assert repo.journal.claim(job.id, f"remote:{n}", LEASE_SECONDS)
        with repo.database.write() as session:
            session.execute(update(Job).where(Job.id == job.id)
                            .values(updated_at=utcnow() - timedelta(seconds=60)))
    outcome = run_job(job.id, settings=settings, repo=repo, worker="remote:last")
    assert outcome.state == "done" and not outcome.noop, outcome


def test_a_failed_job_dropped_again_counts_its_attempts_afresh(env: Any) -> None:
    settings, repo, models, outbox = env
    source = models / "kind1" / "m1.ply"
    job = enqueue(repo, JobPlan(source, "bob", outbox / "bob" / "m1.ply", Path("m1.ply")))
    assert repo.journal.claim(job.id, "remote:1", LEASE_SECONDS)
    repo.journal.mark_failed(job.id, "no such owner")
    assert repo.journal.retry(job.id).attempts == 0  # earlier claims are not deaths to come


def test_a_job_queue_that_refuses_the_jobs_is_a_named_error_and_they_stay_pending(
    env: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Found in review session 14: ``batch`` with ``executor = "celery"`` and the broker down
    said ``meshmark: internal error: OperationalError: Error 111 connecting to ...``, naming
    neither the broker nor what to do. The jobs stay journaled; the error says so."""
    from meshmark.core.errors import MeshmarkError
    from meshmark.pipeline import batch as batch_module
    from meshmark.pipeline.executors.celery import CeleryExecutor
    from meshmark.pipeline.worker import JournalOutcomes

    settings, repo, models, outbox = env

    class DownBroker:
        def send_task(self, *args: Any, **kwargs: Any) -> None:
            raise OSError("Error 111 connecting to 127.0.0.1:6499. Connection refused.")

    def refusing(*args: Any) -> CeleryExecutor:
        executor = CeleryExecutor(JournalOutcomes(repo), broker_url="redis://:pw@127.0.0.1:6499/0")
        executor._app = DownBroker()  # type: ignore[assignment]
        return executor

    monkeypatch.setattr(batch_module, "open_executor", refusing)
    with pytest.raises(MeshmarkError) as info:
        run_batch(models, outbox, owner_ids=["alice"], settings=settings, repo=repo)
    message = str(info.value)
    assert "queue" in message and "Connection refused" in message and "again" in message
    assert "internal error" not in message and "\n" not in message
    counts = repo.journal.counts()  # the first input's job was journaled, then refused
    assert counts["pending"] == 1 and counts["running"] == 0 and not outbox.exists()
