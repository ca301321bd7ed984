"""Specification of the drop-folder daemon: a real ``meshmark watch`` on temporary folders.

Each test runs the daemon as a subprocess (stability 0.5 s, 32-bit payloads so a job takes a
fraction of a second) and reads its JSON log lines; the journal is read through the registry.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from meshmark.core.errors import UnsafePathError
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.jobs import inside, is_ignored, plan_inbox_file
from meshmark.pipeline.registry import open_repository
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import icosphere

STABILITY = 0.5
OWNERS = ("alice", "bob")


# ------------------------------------------------------------------------------ helpers


class WatchDaemon:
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

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], timeout: float = 60,
                 count: int = 1) -> list[dict[str, Any]]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [e for e in list(self.events) if predicate(e)]
            if len(found) >= count:
                return found
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        self.stop()
        raise AssertionError(
            f"timed out waiting for {count} event(s); events={self.events} stderr={self.stderr}"
        )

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

    def of(self, event: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == event]


@pytest.fixture
def setup(tmp_path: Path, meshmark_home: Path, cli_env: dict[str, str]) -> dict[str, Any]:
    settings = load_settings(home=meshmark_home, environ={})
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    folders = {"inbox": tmp_path / "inbox", "outbox": tmp_path / "outbox"}
    for folder in folders.values():
        folder.mkdir()
    yield {"repo": repo, "settings": settings, "env": cli_env, **folders}
    repo.registry.close()


@pytest.fixture
def daemons(setup: dict[str, Any]) -> Iterator[Callable[..., WatchDaemon]]:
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
        inside(inbox, inbox / "alice" / ".." / ".." / "outside" / "x.ply")
    with pytest.raises(UnsafePathError):
        inside(inbox, inbox / "alice" / "evil" / "x.ply")
    with pytest.raises(UnsafePathError):
        plan_inbox_file(inbox, tmp_path / "outbox", inbox / "loose.ply")  # no owner folder
    plan = plan_inbox_file(inbox, tmp_path / "outbox", inbox / "alice" / "chairs" / "a.ply")
    assert (plan.owner_id, plan.output_path) == (
        "alice", tmp_path / "outbox" / "alice" / "chairs" / "a.ply")


def test_hidden_temporary_and_partial_names_are_not_files_yet() -> None:
    for name in (".chair.ply", "chair.ply.tmp", "chair.ply.part", "~chair.ply", "x.PART"):
        assert is_ignored(Path(name)), name
    assert not is_ignored(Path("chair.ply"))


# ------------------------------------------------------------------------------ end to end


@pytest.mark.slow
def test_slow_copy_is_processed_once_after_it_completes(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], tmp_path: Path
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
    assert setup["repo"].job_counts() == {"pending": 0, "running": 0, "done": 1, "failed": 0}
    [issue] = setup["repo"].issues_for_owner("alice")
    assert issue.output_sha256 == sha256_file(output)
    archived = setup["settings"].archive_dir / "alice" / "slow.ply"
    assert archived.read_bytes() == data and not target.exists()  # archived, never deleted


@pytest.mark.slow
def test_corrupt_file_is_quarantined_with_its_reason_and_bytes_kept(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], tmp_path: Path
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
    failures = {j.owner_id: j.error for j in setup["repo"].recent_failures()}
    assert set(failures) == {"alice", "nobody"}


@pytest.mark.slow
def test_files_present_at_startup_are_picked_up_and_temporary_files_ignored(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], tmp_path: Path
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
def test_sigterm_exits_within_seconds_and_a_restart_finishes_the_rest_redoing_nothing(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], tmp_path: Path
) -> None:
    daemon = daemons("--keep-inputs")
    for i in range(8):
        drop(setup["inbox"], f"{OWNERS[i % 2]}/m{i}.ply", model_bytes(tmp_path, 1.0 + 0.1 * i))
    daemon.wait_for(lambda e: e["event"] == "delivered")
    seconds = daemon.stop()
    assert daemon.process.returncode == 0, daemon.stderr
    assert seconds < 8.0
    assert daemon.of("stopped")
    counts = setup["repo"].job_counts()
    assert counts["running"] == 0 and counts["failed"] == 0  # abandoned jobs went back

    first_outputs = {p: p.stat().st_mtime_ns for p in setup["outbox"].rglob("*.ply")}
    again = daemons("--keep-inputs")
    again.wait_for(lambda e: e["event"] in ("delivered", "skipped"), count=8)
    time.sleep(2 * STABILITY)
    again.stop()
    assert len(again.of("skipped")) == len(first_outputs)  # done before: not redone
    for path, mtime in first_outputs.items():
        assert path.stat().st_mtime_ns == mtime
    assert setup["repo"].job_counts() == {"pending": 0, "running": 0, "done": 8, "failed": 0}
    issued = [i for owner in OWNERS for i in setup["repo"].issues_for_owner(owner)]
    assert len(issued) == 8 and len({i.output_path for i in issued}) == 8

    third = daemons("--keep-inputs")  # a third start with every input still in place
    time.sleep(4 * STABILITY + 1.0)
    third.wait_for(lambda e: e["event"] == "skipped", count=8)
    third.stop()
    assert not third.of("delivered") and not third.of("queued")


@pytest.mark.slow
def test_symlink_escaping_the_inbox_is_refused(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], tmp_path: Path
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
    assert setup["repo"].job_counts()["done"] == 0


@pytest.mark.slow
def test_status_shows_queue_counts_and_recent_failures(
    setup: dict[str, Any], daemons: Callable[..., WatchDaemon], run_cli: Callable[..., Any],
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
