"""Issue 12, finding 4: a FIFO, a device or /dev/zero behind a symlink never hangs meshmark.

"Regular file" is checked on the open descriptor (opened without blocking) before anything is
read or hashed; the daemon quarantines such an entry with the reason and keeps serving.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, call_with_deadline, ply_bytes

from meshmark.core.errors import MeshmarkError
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.daemon import Daemon
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.scan import scan_file


@pytest.fixture
def settings(meshmark_home: Path):
    return load_settings(home=meshmark_home, environ={}, stability_seconds=0.0)


@pytest.fixture
def repo(settings):
    repository = open_repository(settings, create=True)
    repository.add_owner("alice")
    yield repository
    repository.close()


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    path = tmp_path / "in" / "pipe.ply"
    path.parent.mkdir(parents=True)
    os.mkfifo(path)
    return path


@pytest.fixture
def zero(tmp_path: Path) -> Path:
    path = tmp_path / "in" / "zero.ply"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to("/dev/zero")
    return path


def test_hashing_a_fifo_or_dev_zero_is_refused_at_once(fifo, zero):
    for path in (fifo, zero):
        with pytest.raises(MeshmarkError, match="not a regular file"):
            call_with_deadline(lambda p=path: sha256_file(p), 10.0, (fifo,))


def test_scan_and_embed_of_special_files_fail_naming_the_file(fifo, zero, settings, repo,
                                                              tmp_path):
    for path in (fifo, zero):
        with pytest.raises(MeshmarkError, match="not a regular file") as caught:
            call_with_deadline(lambda p=path: scan_file(p, settings=settings, repo=repo), 20.0,
                               (fifo,))
        assert str(path) in str(caught.value)
        with pytest.raises(MeshmarkError, match="not a regular file"):
            call_with_deadline(lambda p=path: embed_file(
                p, ["alice"], tmp_path / "out" / "x.ply", settings=settings, repo=repo
            ), 20.0, (fifo,))


def test_the_daemon_quarantines_a_fifo_and_keeps_serving(tmp_path, settings, repo):
    inbox, outbox = tmp_path / "inbox", tmp_path / "outbox"
    (inbox / "alice").mkdir(parents=True)
    os.mkfifo(inbox / "alice" / "pipe.ply")
    (inbox / "alice" / "zero.ply").symlink_to("/dev/zero")
    V, F = bumpy_sphere(3)
    events: list[dict] = []
    daemon = Daemon(inbox, outbox, settings=settings, repo=repo,
                    log=lambda event, **fields: events.append({"event": event, **fields}))
    stop = threading.Event()
    thread = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 90
        good = inbox / "alice" / "good.ply"
        tmp = inbox / "alice" / ".good.ply.part"
        tmp.write_bytes(ply_bytes(V, F))
        tmp.rename(good)
        while time.monotonic() < deadline and not (outbox / "alice" / "good.ply").exists():
            time.sleep(0.2)
        assert (outbox / "alice" / "good.ply").exists(), events
        quarantined = {Path(str(e.get("file"))).name for e in events
                       if e["event"] == "quarantined"}
        assert {"pipe.ply", "zero.ply"} <= quarantined, events
        reasons = [e.get("reason", "") for e in events if e["event"] == "quarantined"]
        assert all("regular file" in r or "outside" in r for r in reasons), reasons
    finally:
        stop.set()
        thread.join(30)
        with __import__("contextlib").suppress(OSError):  # release a reader blocked on it
            os.close(os.open(inbox / "alice" / "pipe.ply", os.O_WRONLY | os.O_NONBLOCK))
    assert not thread.is_alive(), "the daemon did not stop"
