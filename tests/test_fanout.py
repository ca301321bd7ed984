"""Issue 13, fan-out: the jobs of one input run together, the file read and analysed once.

A job stays one (input, owner, output) row of the journal (``meshmark status`` counts them), but
a worker handed the jobs of one input reads, cleans, analyses and hashes the file once for all
its owners. These tests count calls, not time (speed lives in ``bench/pipeline``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest

from meshmark.db.models import JOB_DONE, JOB_FAILED, JOB_RUNNING
from meshmark.pipeline import batch as batch_module
from meshmark.pipeline import embed as embed_module
from meshmark.pipeline import worker as worker_module
from meshmark.pipeline.batch import run_batch
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.executors.base import Executor
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import JobPlan
from meshmark.pipeline.worker import JobOutcome, enqueue, enqueue_many, run_jobs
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
    for i in range(2):
        write_ply_mesh(models / f"m{i}.ply", mesh.vertices * (1 + 0.1 * i), mesh.faces)
    yield settings, repo, models, tmp_path / "outbox"
    repo.close()


def count_calls(monkeypatch: pytest.MonkeyPatch, module: Any, name: str) -> Counter[str]:
    """Replace ``module.name`` by a wrapper counting calls by their first argument's path."""
    calls: Counter[str] = Counter()
    original: Callable[..., Any] = getattr(module, name)

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls[str(args[0]) if args and isinstance(args[0], (str, Path)) else "<mesh>"] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


def plans(models: Path, outbox: Path, name: str, owners: Sequence[str]) -> list[JobPlan]:
    source = models / name
    return [JobPlan(source, o, outbox / o / name, Path(name)) for o in owners]


def test_three_owners_of_one_input_read_clean_analyse_and_hash_it_once(
    env: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings, repo, models, outbox = env
    source = models / "m0.ply"
    digest = sha256_file(source)
    jobs = [enqueue(repo, plan, digest) for plan in plans(models, outbox, "m0.ply", OWNERS)]
    reads = count_calls(monkeypatch, embed_module, "read_mesh")
    cleans = count_calls(monkeypatch, embed_module, "weld_and_clean")
    analyses = count_calls(monkeypatch, embed_module.api, "analyze")
    worker_hashes = count_calls(monkeypatch, worker_module, "sha256_file")
    embed_hashes = count_calls(monkeypatch, embed_module, "sha256_file")

    outcomes = run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="w:1")

    assert [o.state for o in outcomes] == [JOB_DONE] * 3
    assert [o.owner_id for o in outcomes] == OWNERS  # in the order asked
    assert reads == {str(source): 1}
    assert sum(cleans.values()) == 1 and sum(analyses.values()) == 1
    assert worker_hashes[str(source)] + embed_hashes[str(source)] == 1
    assert repo.journal.counts()["done"] == 3  # still one journal row per (input, owner)
    issued = [i for o in OWNERS for i in repo.issues_for_owner(o)]
    assert len(issued) == 3 and len({i.asset_id for i in issued}) == 1
    for issue in issued:
        assert sha256_file(issue.output_path) == issue.output_sha256


class GroupRecorder(Executor):
    """Runs the batch's submissions at once in this process, keeping the groups it was handed."""

    name = "recorder"
    workers = 1

    def __init__(self, settings: Any, repo: Any) -> None:
        self.settings, self.repo = settings, repo
        self.groups: list[list[int]] = []
        self._done: list[JobOutcome] = []

    def submit(self, job_id: int) -> None:
        self.submit_many([job_id])

    def submit_many(self, job_ids: Sequence[int]) -> None:
        self.groups.append(list(job_ids))
        self._done += run_jobs(job_ids, settings=self.settings, repo=self.repo, worker="rec:1")

    def poll(self, timeout: float) -> list[JobOutcome]:
        done, self._done = self._done, []
        return done

    def outstanding(self) -> set[int]:
        return {o.job_id for o in self._done}

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        return []


def test_batch_hands_each_input_with_all_its_owners_to_one_worker(
    env: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings, repo, models, outbox = env
    recorder = GroupRecorder(settings, repo)
    monkeypatch.setattr(batch_module, "open_executor", lambda *a, **k: recorder)
    reads = count_calls(monkeypatch, embed_module, "read_mesh")

    summary = run_batch(models, outbox, owner_ids=OWNERS, settings=settings, repo=repo)

    assert (summary.delivered, summary.failed, summary.files_delivered) == (6, 0, 2)
    assert sorted(len(group) for group in recorder.groups) == [3, 3]
    for group in recorder.groups:
        assert len({repo.journal.get(job_id).input_path for job_id in group}) == 1
    assert reads == {str(models / "m0.ply"): 1, str(models / "m1.ply"): 1}


def test_one_owners_output_fault_fails_only_its_job_and_a_retry_delivers_it(env: Any) -> None:
    settings, repo, models, outbox = env
    (outbox / "bob").mkdir(parents=True)
    (outbox / "bob" / "m0.ply").mkdir()  # a folder where bob's copy should go
    jobs = [enqueue(repo, plan) for plan in plans(models, outbox, "m0.ply", OWNERS)]

    outcomes = run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="w:1")

    states = {o.owner_id: (o.state, o.permanent) for o in outcomes}
    assert states == {"alice": (JOB_DONE, False), "bob": (JOB_FAILED, False),
                      "carol": (JOB_DONE, False)}
    assert "cannot write the output" in (outcomes[1].error or "")
    assert (outbox / "alice" / "m0.ply").is_file() and (outbox / "carol" / "m0.ply").is_file()

    (outbox / "bob" / "m0.ply").rmdir()
    repo.journal.retry(jobs[1].id)
    [again] = run_jobs([jobs[1].id], settings=settings, repo=repo, worker="w:2")
    assert again.state == JOB_DONE
    # recorded before publishing: the failed attempt's record is the retry's, not a second one
    assert [len(repo.issues_for_owner(o)) for o in OWNERS] == [1, 1, 1]


def test_an_unknown_owner_fails_its_own_job_not_its_siblings(env: Any) -> None:
    settings, repo, models, outbox = env
    jobs = [enqueue(repo, plan) for plan in plans(models, outbox, "m1.ply", ["alice", "zoe"])]
    alice, zoe = run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="w:1")
    assert alice.state == JOB_DONE
    assert zoe.state == JOB_FAILED and zoe.permanent and "unknown owner 'zoe'" in zoe.error


class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs, no handler sees it."""


def test_a_worker_killed_between_two_owners_copies_leaves_each_delivered_once(
    env: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings, repo, models, outbox = env
    jobs = [enqueue(repo, plan) for plan in plans(models, outbox, "m0.ply", OWNERS)]
    deliver = embed_module._deliver
    delivered: list[str] = []

    def dies_after_the_first(source: Any, marked: Any, target: Path, repo: Any) -> Any:
        if delivered:
            raise Killed
        delivered.append(marked.owner_id)
        return deliver(source, marked, target, repo)

    monkeypatch.setattr(embed_module, "_deliver", dies_after_the_first)
    with pytest.raises(Killed):
        run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="dead:1")
    assert [repo.journal.get(job.id).state for job in jobs] == [JOB_RUNNING] * 3
    assert (outbox / "alice" / "m0.ply").is_file() and not (outbox / "bob").exists()

    monkeypatch.setattr(embed_module, "_deliver", deliver)
    assert repo.journal.reset_running(worker="dead:1") == 3  # the restart finds its holder gone
    outcomes = run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="new:1")
    assert [o.state for o in outcomes] == [JOB_DONE] * 3
    for owner in OWNERS:
        [issue] = repo.issues_for_owner(owner)  # exactly one record each, alice's not doubled
        assert sha256_file(issue.output_path) == issue.output_sha256
    assert not list(outbox.rglob(".*.tmp"))


def test_jobs_done_or_held_elsewhere_are_not_redone_in_a_group(env: Any) -> None:
    settings, repo, models, outbox = env
    jobs = [enqueue(repo, plan) for plan in plans(models, outbox, "m0.ply", OWNERS)]
    [first] = run_jobs([jobs[0].id], settings=settings, repo=repo, worker="w:1")
    assert first.state == JOB_DONE
    assert repo.journal.claim(jobs[1].id, "live:1", 60.0)  # bob's job: another live worker
    outcomes = run_jobs([job.id for job in jobs], settings=settings, repo=repo, worker="w:2")
    assert [(o.state, o.noop) for o in outcomes] == [
        (JOB_DONE, True), ("busy", True), (JOB_DONE, False)]
    assert [len(repo.issues_for_owner(o)) for o in OWNERS] == [1, 0, 1]


def test_enqueueing_an_inputs_owners_together_returns_the_jobs_already_journaled(env: Any) -> None:
    settings, repo, models, outbox = env
    [first] = [enqueue(repo, plan) for plan in plans(models, outbox, "m0.ply", OWNERS[:1])]
    digest = sha256_file(models / "m0.ply")
    jobs = enqueue_many(repo, plans(models, outbox, "m0.ply", OWNERS), digest)
    assert [job.owner_id for job in jobs] == OWNERS and jobs[0].id == first.id
    again = enqueue_many(repo, plans(models, outbox, "m0.ply", OWNERS), digest)
    assert [job.id for job in again] == [job.id for job in jobs]
    assert repo.journal.counts()["pending"] == 3
