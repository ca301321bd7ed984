"""Specification of the drop-folder daemon on temporary folders.

Most tests run :class:`~meshmark.pipeline.daemon.Daemon` in a thread of the test process with an
executor that runs each job at once in that thread (the real ``run_job``, no process pool), and
read its JSON events from memory; one end-to-end test (``slow``) runs a real ``meshmark watch``
subprocess and stops it with SIGTERM. Stability 0.5 s and 32-bit payloads, so a job takes a
fraction of a second; the journal is read through the registry.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.daemon import Daemon, EventLog
from meshmark.pipeline.errors import UnsafePathError
from meshmark.pipeline.executors.base import Executor
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import is_ignored, plan_inbox_file, relative_inside
from meshmark.pipeline.worker import (
    MAX_WORKER_DEATHS,
    JobOutcome,
    abandoned_outcome,
    run_job,
    run_jobs,
)
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import icosphere

STABILITY = 0.5
OWNERS = ("alice", "bob")


# ------------------------------------------------------------------------------ helpers


class InlineExecutor(Executor):
    """Runs the daemon's jobs in the test's main thread (the real ``run_job``, no pool).

    The daemon's thread submits and polls; the test thread does the work whenever it waits for
    events (:meth:`serve`), as a pool process's main thread would: pymeshlab and the numerical
    libraries are not run off the main thread in production either.
    """

    name = "inline"

    def __init__(self, settings: Settings, repo: Repository) -> None:
        self.settings, self.repo = settings, repo
        self._queued: queue.SimpleQueue[int] = queue.SimpleQueue()
        self._finished: queue.SimpleQueue[JobOutcome] = queue.SimpleQueue()
        self._outstanding: set[int] = set()

    def run(self, job_id: int) -> JobOutcome:
        return run_job(job_id, settings=self.settings, repo=self.repo, worker="inline:1")

    def serve(self) -> None:
        """Do every job submitted so far (called from the test's main thread)."""
        while True:
            try:
                job_id = self._queued.get_nowait()
            except queue.Empty:
                return
            self._finished.put(self.run(job_id))

    def submit(self, job_id: int) -> None:
        self._outstanding.add(job_id)
        self._queued.put(job_id)

    def poll(self, timeout: float) -> list[JobOutcome]:
        finished = []
        with contextlib.suppress(queue.Empty):
            finished.append(self._finished.get(timeout=timeout) if timeout > 0
                            else self._finished.get_nowait())
            while True:
                finished.append(self._finished.get_nowait())
        for outcome in finished:
            self._outstanding.discard(outcome.job_id)
        return finished

    def outstanding(self) -> set[int]:
        return set(self._outstanding)

    def close(self, *, cancel: bool = False, grace: float = 5.0) -> list[int]:
        return sorted(self._outstanding)  # never started: the daemon releases them


class RegistryDownExecutor(InlineExecutor):
    """Every job fails for the system's sake (a registry that went away), not the input's."""

    def run(self, job_id: int) -> JobOutcome:
        job = self.repo.journal.get(job_id)
        return JobOutcome(job_id, "failed", job.owner_id, job.input_path, job.output_path,
                          error="registry at sqlite:///x: database is locked", permanent=False)


class _Lines:
    """A stream that keeps each JSON line the daemon's EventLog writes."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def write(self, text: str) -> int:
        self.events.extend(json.loads(line) for line in text.splitlines() if line)
        return len(text)

    def flush(self) -> None:
        pass


class Events:
    """What both daemon runners offer a test: the events, waiting for some, stopping."""

    events: list[dict[str, Any]]

    def alive(self) -> bool:
        raise NotImplementedError

    def stop(self, timeout: float = 15) -> float:
        raise NotImplementedError

    def serve(self) -> None:
        """Work the test thread does while it waits (the in-process executor's jobs)."""

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], timeout: float = 60,
                 count: int = 1) -> list[dict[str, Any]]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.serve()
            found = [e for e in list(self.events) if predicate(e)]
            if len(found) >= count:
                return found
            if not self.alive():
                break
            time.sleep(0.05)
        self.stop()
        raise AssertionError(f"timed out waiting for {count} event(s); {self.describe()}")

    def describe(self) -> str:
        return f"events={self.events}"

    def of(self, event: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == event]


class ThreadDaemon(Events):
    """:class:`Daemon` in a thread of this process, with an executor of the test's choice."""

    def __init__(self, setup: dict[str, Any], executor: Executor | None = None,
                 archive: bool = True) -> None:
        self._lines = _Lines()
        self.events = self._lines.events
        self._stop = threading.Event()
        self.executor = executor or InlineExecutor(setup["settings"], setup["repo"])
        self.daemon = Daemon(
            setup["inbox"], setup["outbox"], settings=setup["settings"], repo=setup["repo"],
            archive=archive, log=EventLog(self._lines),  # type: ignore[arg-type]
            executor=self.executor,
        )
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self.wait_for(lambda e: e["event"] == "started", timeout=30)

    def _run(self) -> None:
        try:
            self.daemon.run(self._stop)
        except BaseException as exc:  # reported by stop()
            self.error = exc

    def alive(self) -> bool:
        return self._thread.is_alive()

    def serve(self) -> None:
        if isinstance(self.executor, InlineExecutor):
            self.executor.serve()

    def stop(self, timeout: float = 15) -> float:
        started = time.monotonic()
        self._stop.set()
        self._thread.join(timeout=timeout)
        assert not self._thread.is_alive(), "the daemon did not stop"
        if self.error is not None:
            raise self.error
        return time.monotonic() - started


class WatchDaemon(Events):
    """``meshmark watch`` in a subprocess, its JSON events collected by a reader thread."""

    def __init__(self, env: dict[str, str], inbox: Path, outbox: Path, *extra: str) -> None:
        self.events: list[dict[str, Any]] = []
        self.stderr = ""
        self.process = subprocess.Popen(
            [sys.executable, "-m", "meshmark.pipeline.cli", "watch", str(inbox), "--out",
             str(outbox), "--stability", str(STABILITY), "--bits", "32", "--workers", "2",
             *extra],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.wait_for(lambda e: e["event"] == "started", timeout=60)

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.events.append(json.loads(line))

    def alive(self) -> bool:
        return self.process.poll() is None

    def describe(self) -> str:
        return f"events={self.events} stderr={self.stderr}"

    def stop(self, timeout: float = 15) -> float:
        """SIGTERM; returns the seconds until it exited."""
        started = time.monotonic()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout)
        finally:
            if self.process.poll() is None:
                self.process.kill()
            assert self.process.stderr is not None
            self.stderr = self.process.stderr.read()
            self._reader.join(timeout=5)
        return time.monotonic() - started


@pytest.fixture
def setup(tmp_path: Path, meshmark_home: Path, cli_env: dict[str, str]) -> dict[str, Any]:
    settings = load_settings(home=meshmark_home, environ={}, n_bits=32,
                             stability_seconds=STABILITY)
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    folders = {"inbox": tmp_path / "inbox", "outbox": tmp_path / "outbox"}
    for folder in folders.values():
        folder.mkdir()
    yield {"repo": repo, "settings": settings, "env": cli_env, **folders}
    repo.close()


@pytest.fixture
def daemons(setup: dict[str, Any]) -> Iterator[Callable[..., ThreadDaemon]]:
    """``daemons(executor=None, archive=True)``: a daemon started in a thread of this process."""
    started: list[ThreadDaemon] = []

    def start(executor: Executor | None = None, archive: bool = True) -> ThreadDaemon:
        daemon = ThreadDaemon(setup, executor, archive)
        started.append(daemon)
        return daemon

    yield start
    for daemon in started:
        if daemon.alive():
            daemon.stop()


@pytest.fixture
def watch_processes(setup: dict[str, Any]) -> Iterator[Callable[..., WatchDaemon]]:
    """``watch_processes(*flags)``: a real ``meshmark watch`` subprocess."""
    started: list[WatchDaemon] = []

    def start(*extra: str) -> WatchDaemon:
        daemon = WatchDaemon(setup["env"], setup["inbox"], setup["outbox"], *extra)
        started.append(daemon)
        return daemon

    yield start
    for daemon in started:
        if daemon.process.poll() is None:
            daemon.stop()


def model_bytes(tmp_path: Path, scale: float = 1.0) -> bytes:
    """A 642-vertex icosphere as binary PLY bytes (different ``scale``: a different asset)."""
    mesh = icosphere(3)
    path = tmp_path / f"source-{scale}.ply"
    write_ply_mesh(path, mesh.vertices * scale, mesh.faces)
    return path.read_bytes()


def drop(inbox: Path, relative: str, data: bytes) -> Path:
    """A copier that writes beside the INBOX and renames in: the arrival is one event."""
    target = inbox / relative
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.with_name(target.name + ".part")
    staging.write_bytes(data)
    os.replace(staging, target)
    return target


# ------------------------------------------------------------------------------ unit: paths


def test_paths_with_dotdot_or_leading_out_through_a_symlink_are_refused(tmp_path: Path) -> None:
    inbox, outside = tmp_path / "inbox", tmp_path / "outside"
    (inbox / "alice").mkdir(parents=True)
    outside.mkdir()
    (inbox / "alice" / "evil").symlink_to(outside)
    with pytest.raises(UnsafePathError):
        relative_inside(inbox, inbox / "alice" / ".." / ".." / "outside" / "x.ply")
    with pytest.raises(UnsafePathError):
        relative_inside(inbox, inbox / "alice" / "evil" / "x.ply")
    with pytest.raises(UnsafePathError):
        plan_inbox_file(inbox, tmp_path / "outbox", inbox / "loose.ply")  # no owner folder
    plan = plan_inbox_file(inbox, tmp_path / "outbox", inbox / "alice" / "chairs" / "a.ply")
    assert (plan.owner_id, plan.output_path) == (
        "alice", tmp_path / "outbox" / "alice" / "chairs" / "a.ply")


def test_hidden_temporary_and_partial_names_are_not_files_yet() -> None:
    for name in (".chair.ply", "chair.ply.tmp", "chair.ply.part", "~chair.ply", "x.PART"):
        assert is_ignored(Path(name)), name
    assert not is_ignored(Path("chair.ply"))


# ------------------------------------------------------------------------------ in-process


@pytest.mark.slow
def test_slow_copy_is_processed_once_after_it_completes(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    daemon = daemons()
    data = model_bytes(tmp_path)
    target = setup["inbox"] / "alice" / "slow.ply"
    target.parent.mkdir()
    chunks = 10
    step = -(-len(data) // chunks)
    with open(target, "wb") as handle:  # 10 chunks 0.22 s apart: 2 s, each gap < stability
        for i in range(chunks):
            handle.write(data[i * step:(i + 1) * step])
            handle.flush()
            time.sleep(0.22)
    copy_done = time.time()
    [delivered] = daemon.wait_for(lambda e: e["event"] == "delivered")
    time.sleep(2 * STABILITY)
    daemon.stop()
    assert delivered["owner"] == "alice" and delivered["asset"]
    assert delivered["file"] == str(target)
    taken = [e for e in daemon.events if e["event"] == "queued"]
    assert len(taken) == 1 and _ts(taken[0]) >= copy_done
    assert not daemon.of("quarantined") and not daemon.of("failed")
    output = setup["outbox"] / "alice" / "slow.ply"
    assert output.is_file()
    assert setup["repo"].journal.counts() == {"pending": 0, "running": 0, "done": 1, "failed": 0}
    [issue] = setup["repo"].issues_for_owner("alice")
    assert issue.output_sha256 == sha256_file(output)
    archived = setup["settings"].archive_dir / "alice" / "slow.ply"
    assert archived.read_bytes() == data and not target.exists()  # archived, never deleted


@pytest.mark.slow
def test_corrupt_file_is_quarantined_with_its_reason_and_bytes_kept(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    daemon = daemons()
    garbage = b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01garbage"
    drop(setup["inbox"], "alice/broken.ply", garbage)
    drop(setup["inbox"], "nobody/chair.ply", model_bytes(tmp_path))  # unknown owner
    events = daemon.wait_for(lambda e: e["event"] == "quarantined", count=2)
    daemon.stop()
    quarantine = setup["settings"].quarantine_dir
    broken = quarantine / "alice" / "broken.ply"
    assert broken.read_bytes() == garbage
    assert "broken.ply" in (quarantine / "alice" / "broken.ply.reason.txt").read_text()
    reason = (quarantine / "nobody" / "chair.ply.reason.txt").read_text()
    assert "unknown owner 'nobody'" in reason
    assert {e["owner"] for e in events} == {"alice", "nobody"}
    assert not (setup["inbox"] / "alice" / "broken.ply").exists()
    assert not list(setup["outbox"].rglob("*.ply"))
    failures = {j.owner_id: j.error for j in setup["repo"].journal.recent_failures()}
    assert set(failures) == {"alice", "nobody"}


@pytest.mark.slow
def test_files_present_at_startup_are_picked_up_and_temporary_files_ignored(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    data = model_bytes(tmp_path)
    drop(setup["inbox"], "alice/a.ply", data)
    drop(setup["inbox"], "bob/deep/er/b.ply", data)
    (setup["inbox"] / "alice" / ".hidden.ply").write_bytes(data)
    (setup["inbox"] / "alice" / "c.ply.part").write_bytes(data)
    daemon = daemons()
    daemon.wait_for(lambda e: e["event"] == "delivered", count=2)
    time.sleep(2 * STABILITY)
    daemon.stop()
    assert (setup["outbox"] / "alice" / "a.ply").is_file()
    assert (setup["outbox"] / "bob" / "deep" / "er" / "b.ply").is_file()
    assert len(daemon.of("delivered")) == 2  # the same bytes for two owners: one asset
    assert len({e["asset"] for e in daemon.of("delivered")}) == 1
    assert (setup["inbox"] / "alice" / ".hidden.ply").exists()
    assert (setup["inbox"] / "alice" / "c.ply.part").exists()


@pytest.mark.slow
def test_sigterm_stops_the_daemon_and_a_restart_finishes_the_rest_redoing_nothing(
    setup: dict[str, Any], watch_processes: Callable[..., WatchDaemon], tmp_path: Path
) -> None:
    """End to end: the real CLI, its process pool, its signal handling."""
    daemon = watch_processes("--keep-inputs")
    for i in range(8):
        drop(setup["inbox"], f"{OWNERS[i % 2]}/m{i}.ply", model_bytes(tmp_path, 1.0 + 0.1 * i))
    daemon.wait_for(lambda e: e["event"] == "delivered")
    daemon.stop(timeout=60)  # a daemon that ignores SIGTERM times out here (and is killed)
    assert daemon.process.returncode == 0, daemon.stderr
    assert daemon.of("stopped")
    counts = setup["repo"].journal.counts()
    assert counts["running"] == 0 and counts["failed"] == 0  # abandoned jobs went back

    first_outputs = {p: p.stat().st_mtime_ns for p in setup["outbox"].rglob("*.ply")}
    again = watch_processes("--keep-inputs")
    again.wait_for(lambda e: e["event"] in ("delivered", "skipped"), count=8)
    time.sleep(2 * STABILITY)
    again.stop()
    assert len(again.of("skipped")) == len(first_outputs)  # done before: not redone
    for path, mtime in first_outputs.items():
        assert path.stat().st_mtime_ns == mtime
    assert setup["repo"].journal.counts() == {"pending": 0, "running": 0, "done": 8, "failed": 0}
    issued = [i for owner in OWNERS for i in setup["repo"].issues_for_owner(owner)]
    assert len(issued) == 8 and len({i.output_path for i in issued}) == 8

    third = watch_processes("--keep-inputs")  # a third start with every input still in place
    time.sleep(4 * STABILITY + 1.0)
    third.wait_for(lambda e: e["event"] == "skipped", count=8)
    third.stop()
    assert not third.of("delivered") and not third.of("queued")


@pytest.mark.slow
def test_symlink_escaping_the_inbox_is_refused(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    secret = tmp_path / "elsewhere" / "secret.ply"
    secret.parent.mkdir()
    secret.write_bytes(model_bytes(tmp_path))
    (setup["inbox"] / "alice").mkdir()
    (setup["inbox"] / "alice" / "leak.ply").symlink_to(secret)
    daemon = daemons()
    [event] = daemon.wait_for(lambda e: e["event"] == "quarantined")
    daemon.stop()
    assert event["outcome"] == "refused" and "symlink" in event["reason"]
    assert secret.is_file()  # the target is untouched
    assert not list(setup["outbox"].rglob("*.ply"))
    assert setup["repo"].journal.counts()["done"] == 0


def test_a_failure_of_the_system_leaves_the_input_in_place_and_does_not_retake_it(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    daemon = daemons(RegistryDownExecutor(setup["settings"], setup["repo"]))
    target = drop(setup["inbox"], "alice/a.ply", model_bytes(tmp_path))
    [failed] = daemon.wait_for(lambda e: e["event"] == "failed")
    time.sleep(3 * STABILITY)
    daemon.stop()
    assert failed["outcome"] == "failed" and "database is locked" in failed["error"]
    assert target.is_file() and not daemon.of("quarantined") and not daemon.of("archived")
    assert len(daemon.of("queued")) == 1  # unchanged since: not taken again


class DyingExecutor(InlineExecutor):
    """Every job's worker process dies under it (a crash in a native library, the OOM killer)."""

    def run(self, job_id: int) -> JobOutcome:
        assert self.repo.journal.claim(job_id, "dying:1", lease=60.0)
        return abandoned_outcome(job_id, RuntimeError("A process in the pool was terminated"))


def test_a_file_that_keeps_killing_its_worker_is_quarantined_after_a_few_tries(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path
) -> None:
    daemon = daemons(DyingExecutor(setup["settings"], setup["repo"]))
    data = model_bytes(tmp_path)
    drop(setup["inbox"], "alice/poison.ply", data)
    [quarantined] = daemon.wait_for(lambda e: e["event"] == "quarantined", timeout=60)
    daemon.stop()
    retries = daemon.of("retrying")
    assert [e["attempt"] for e in retries] == list(range(2, MAX_WORKER_DEATHS + 1))
    assert all("terminated" in e["error"] for e in retries)
    assert f"died {MAX_WORKER_DEATHS} times" in quarantined["reason"]
    kept = setup["settings"].quarantine_dir / "alice" / "poison.ply"
    assert kept.read_bytes() == data
    assert "died" in kept.with_name("poison.ply.reason.txt").read_text()
    [failure] = setup["repo"].journal.recent_failures()
    assert failure.state == "failed" and "died" in (failure.error or "")


class GroupingExecutor(InlineExecutor):
    """Keeps the groups the daemon submits together and runs each as one ``run_jobs`` call."""

    def __init__(self, settings: Settings, repo: Repository) -> None:
        super().__init__(settings, repo)
        self.groups: list[list[int]] = []
        self._groups: queue.SimpleQueue[list[int]] = queue.SimpleQueue()

    def submit_many(self, job_ids: Sequence[int]) -> None:
        self.groups.append(list(job_ids))
        self._outstanding.update(job_ids)
        self._groups.put(list(job_ids))

    def serve(self) -> None:
        super().serve()
        while True:
            try:
                group = self._groups.get_nowait()
            except queue.Empty:
                return
            for outcome in run_jobs(group, settings=self.settings, repo=self.repo,
                                    worker="inline:1"):
                self._finished.put(outcome)


def test_one_model_dropped_for_two_owners_is_analysed_once(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from meshmark.pipeline import embed as embed_module

    calls: dict[str, int] = {"read": 0, "clean": 0}
    read, clean = embed_module.read_mesh, embed_module.weld_and_clean

    def counted_read(*args: Any, **kwargs: Any) -> Any:
        calls["read"] += 1
        return read(*args, **kwargs)

    def counted_clean(*args: Any, **kwargs: Any) -> Any:
        calls["clean"] += 1
        return clean(*args, **kwargs)

    monkeypatch.setattr(embed_module, "read_mesh", counted_read)
    monkeypatch.setattr(embed_module, "weld_and_clean", counted_clean)
    data = model_bytes(tmp_path)
    for owner in OWNERS:  # there at start-up: the first scan sees both, stable together
        drop(setup["inbox"], f"{owner}/chair.ply", data)
    executor = GroupingExecutor(setup["settings"], setup["repo"])
    daemon = daemons(executor)
    daemon.wait_for(lambda e: e["event"] == "delivered", count=len(OWNERS))
    daemon.stop()
    assert [len(group) for group in executor.groups] == [len(OWNERS)]
    assert calls == {"read": len(OWNERS), "clean": 1}  # each file read, one analysis
    assert len(setup["repo"].list_assets()) == 1
    for owner in OWNERS:
        [issue] = setup["repo"].issues_for_owner(owner)
        assert sha256_file(setup["outbox"] / owner / "chair.ply") == issue.output_sha256


@pytest.mark.slow
def test_status_shows_queue_counts_and_recent_failures(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], run_cli: Callable[..., Any],
    tmp_path: Path,
) -> None:
    daemon = daemons()
    drop(setup["inbox"], "alice/ok.ply", model_bytes(tmp_path))
    drop(setup["inbox"], "alice/bad.ply", b"not a mesh")
    daemon.wait_for(lambda e: e["event"] in ("delivered", "quarantined"), count=2)
    daemon.stop()
    result = run_cli("status", "--json")
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["counts"]["done"] == 1 and document["counts"]["failed"] == 1
    [failure] = document["recent_failures"]
    assert failure["input_path"].endswith("bad.ply") and failure["error"]
    log_text = json.dumps(daemon.events)
    assert "secret" not in log_text and "key_blob" not in log_text


def _ts(event: dict[str, Any]) -> float:
    from datetime import datetime

    return datetime.fromisoformat(event["ts"]).timestamp()
