"""Integration: Celery workers on the real Redis and PostgreSQL deliver every copy exactly once.

Two ``celery worker --concurrency 1`` processes, 50 files x 3 owners sent through
``meshmark batch``'s Celery executor; one worker is SIGKILLed while it holds a job. Every output
must exist, every issue be recorded once, every job be done. Redis: ``MESHMARK_TEST_REDIS_URL``
(default db 7, flushed); PostgreSQL: ``MESHMARK_TEST_PG_URL``, a fresh schema per run. Skipped
when either is unreachable, failed instead under ``MESHMARK_REQUIRE_SERVICES=1``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.files import sha256_file
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import icosphere

pytestmark = pytest.mark.services

PG_URL = os.environ.get("MESHMARK_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
REDIS_URL = os.environ.get("MESHMARK_TEST_REDIS_URL", "redis://127.0.0.1:6379/7")
OWNERS = ("alice", "bob", "carol")
N_FILES = 50


def _unavailable(reason: str) -> None:
    if os.environ.get("MESHMARK_REQUIRE_SERVICES") == "1":
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture
def redis_url() -> Iterator[str]:
    import redis

    client = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=2)
    try:
        client.ping()
    except Exception as exc:
        _unavailable(f"Redis not reachable at {REDIS_URL}: {exc}")
    client.flushdb()
    yield REDIS_URL
    client.flushdb()


@pytest.fixture
def pg_url() -> Iterator[str]:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    engine = create_engine(make_url(PG_URL), isolation_level="AUTOCOMMIT")
    schema = f"mm_celery_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    try:
        with engine.connect() as conn:
            conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    except Exception as exc:
        engine.dispose()
        _unavailable(f"PostgreSQL not reachable at {make_url(PG_URL).render_as_string()}: {exc}")
    url = make_url(PG_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    yield url.render_as_string(hide_password=False)
    with engine.connect() as conn:
        conn.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
    engine.dispose()


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (Linux /proc): the Celery pool process under a worker."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def _start_worker(name: str, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    celery = Path(sys.executable).with_name("celery")
    return subprocess.Popen(
        [str(celery), "-A", "meshmark.pipeline.tasks", "worker",
         "--concurrency", "1", "-Q", "meshmark", "-n", f"{name}@%h", "--loglevel", "INFO",
         "--without-gossip", "--without-mingle"],
        env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group: SIGKILL takes the pool child too
    )


@pytest.mark.slow
def test_two_celery_workers_deliver_150_copies_exactly_once_when_one_is_killed(
    tmp_path: Path, redis_url: str, pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    home = tmp_path / "home"
    home.mkdir()
    (home / "meshmark.toml").write_text(
        f'n_bits = 32\n[daemon]\nexecutor = "celery"\nbroker_url = "{redis_url}"\n'
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env.update(MESHMARK_HOME=str(home), MESHMARK_DB=pg_url,
               MESHMARK_CELERY_MAX_TASKS_PER_CHILD="20")  # child recycling is exercised too
    for key in [k for k in os.environ if k.startswith("MESHMARK_")]:
        monkeypatch.delenv(key)
    monkeypatch.setenv("MESHMARK_HOME", str(home))
    monkeypatch.setenv("MESHMARK_DB", pg_url)

    settings = load_settings()
    assert settings.executor == "celery" and settings.broker_url == redis_url
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    mesh = icosphere(3)
    models = tmp_path / "models"
    for i in range(N_FILES):
        write_ply_mesh(models / f"group{i % 5}" / f"m{i:02d}.ply",
                       mesh.vertices * (1.0 + 0.01 * i), mesh.faces)
    outbox = tmp_path / "outbox"

    workers = [_start_worker(f"w{i}", env, tmp_path / f"w{i}.log") for i in (1, 2)]
    result: dict[str, Any] = {}

    def run() -> None:
        from meshmark.pipeline.batch import run_batch

        try:
            result["summary"] = run_batch(models, outbox, owner_ids=list(OWNERS),
                                          settings=settings, repo=repo)
        except BaseException as exc:  # reported by the main thread
            result["error"] = exc

    driver = threading.Thread(target=run, daemon=True)
    driver.start()
    try:
        # Kill worker 1 while its pool process holds a job (a 'running' row naming its pid).
        victim = workers[0]
        host = socket.gethostname()
        killed_job = None
        deadline = time.monotonic() + 90
        while killed_job is None and time.monotonic() < deadline:
            done = repo.journal.counts()["done"]
            pids = {f"{host}:{pid}" for pid in _children(victim.pid)}
            held = [j for j in repo.journal.running() if j.worker in pids]
            if held and done >= 15:
                os.killpg(victim.pid, signal.SIGKILL)
                killed_job = held[0].id
            time.sleep(0.05)
        assert killed_job is not None, "worker 1 never held a job: " + (
            tmp_path / "w1.log").read_text()[-2000:]
        victim.wait(timeout=10)

        # a hang check, not a speed figure (bench/pipeline measures speed): one worker is left to
        # do most of the 150 copies, each new asset's key costs seconds, children are recycled
        driver.join(timeout=600)
        assert not driver.is_alive(), f"batch did not finish: {repo.journal.counts()}"
    finally:
        for worker in workers:
            if worker.poll() is None:
                os.killpg(worker.pid, signal.SIGTERM)
        for worker in workers:
            try:
                worker.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(worker.pid, signal.SIGKILL)
    if "error" in result:
        raise result["error"]
    summary = result["summary"]
    assert summary.failed == 0, summary.failures
    assert summary.delivered + summary.skipped == 3 * N_FILES
    assert repo.journal.counts() == {"pending": 0, "running": 0, "done": 150, "failed": 0}
    assert repo.journal.get(killed_job).attempts >= 2  # the killed worker's job was redone

    issued = [issue for owner in OWNERS for issue in repo.issues_for_owner(owner)]
    per_copy = Counter((i.asset_id, i.owner_id) for i in issued)
    assert len(per_copy) == 150 and set(per_copy.values()) == {1}  # no duplicate records
    assert len(repo.list_assets()) == N_FILES
    for owner in OWNERS:
        for i in range(N_FILES):
            output = outbox / owner / f"group{i % 5}" / f"m{i:02d}.ply"
            assert output.is_file(), output
    for issue in issued:
        assert sha256_file(issue.output_path) == issue.output_sha256
    assert not list(outbox.rglob(".*.tmp"))  # no half-written leftovers under real names
    repo.close()
