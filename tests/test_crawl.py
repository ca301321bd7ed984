"""Specification of forensic crawls: ``meshmark scan FILE... --workers N`` (pipeline.crawl).

One registry (a 2.5k-vertex asset marked for alice and bob) and a handful of suspects: both
copies (bob's with noise), an unrelated model, a corrupt file and a missing one. The same
command with ``--workers 1`` (in-process) and ``--workers 2`` (worker processes) must print the
same bytes on stdout and stderr and exit alike; a worker killed mid-file costs that file only.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from meshmark.db.repository import Repository
from meshmark.pipeline import crawl
from meshmark.pipeline.cli import progress
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob")


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("crawl")
    settings = load_settings(home=root / "home", environ={})
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    model = root / "models" / "vase.ply"
    mesh = blob(subdivisions=4)
    write_ply_mesh(model, mesh.vertices, mesh.faces)
    issued = {r.owner_id: r for r in embed_file(model, list(OWNERS), root / "out",
                                                 settings=settings, repo=repo)}  # fmt: skip
    repo.close()
    suspects = root / "suspects"
    suspects.mkdir()
    from meshmark.core.mesh import Mesh
    from meshmark.plugins.formats import read_mesh

    bob = read_mesh(issued["bob"].output)
    noisy = attacks.add_noise(Mesh.from_arrays(bob.positions, bob.faces), 0.0005, seed=3)
    write_ply_mesh(suspects / "bob-noisy.ply", noisy.vertices, noisy.faces)
    other = blob(subdivisions=4, seed=23)
    write_ply_mesh(suspects / "unrelated.ply", other.vertices, other.faces)
    (suspects / "corrupt.ply").write_bytes(Path(issued["alice"].output).read_bytes()[:4000])
    files = [
        Path(issued["alice"].output), suspects / "bob-noisy.ply", suspects / "corrupt.ply",
        suspects / "unrelated.ply", suspects / "missing.ply",
    ]
    return {"root": root, "settings": settings, "files": files,
            "asset_id": issued["alice"].asset_id}  # fmt: skip


def audit_count(settings: Any) -> int:
    with sqlite3.connect(settings.home / "registry.db") as db:
        return int(db.execute("SELECT count(*) FROM scans").fetchone()[0])


@pytest.fixture(scope="module")
def runs(world: dict[str, Any]) -> dict[int, Any]:
    """``scan --json`` of the suspects with 1 and 2 workers, and the audit records each added."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(world["settings"].home)
    done = {}
    for workers in (1, 2):
        before = audit_count(world["settings"])
        run = subprocess.run(
            [sys.executable, "-m", "meshmark.pipeline.cli", "scan", "--json",
             "--workers", str(workers), *map(str, world["files"])],
            env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        done[workers] = (run, audit_count(world["settings"]) - before)
    return done


@pytest.mark.slow
def test_workers_print_the_same_json_and_errors_as_one_process(world, runs) -> None:
    (one, audited_one), (two, audited_two) = runs[1], runs[2]
    assert one.returncode == two.returncode == 2, (one.stderr, two.stderr)  # any error: 2
    assert one.stdout == two.stdout  # byte for byte: no field of a scan's JSON is per run
    assert one.stderr == two.stderr
    results = json.loads(two.stdout)
    names = [Path(r["file"]).name for r in results]
    assert names == ["vase.ply", "bob-noisy.ply", "unrelated.ply"]  # input order, errors out
    assert [(r["verdict"], (r["best"] or {}).get("owner_id")) for r in results[:2]] == [
        ("match", "alice"), ("match", "bob")
    ]
    assert results[2]["verdict"] == "no_match"
    lines = two.stderr.strip().splitlines()
    corrupt, missing = world["files"][2], world["files"][4]
    assert len(lines) == 2 and "Traceback" not in two.stderr
    assert lines[0].startswith(f"meshmark: {corrupt}: ")
    assert lines[1].startswith(f"meshmark: {missing}: ")
    # every file that was scanned has its audit record, whichever process scanned it
    assert audited_one == audited_two == 3


@pytest.mark.slow
def test_exit_code_is_one_when_any_file_is_no_match_and_zero_when_all_match(world, run_cli):
    env = {"MESHMARK_HOME": str(world["settings"].home)}
    alice, noisy, _, unrelated, _ = world["files"]
    matched = run_cli("scan", "--workers", "2", alice, noisy, env=env)
    assert matched.returncode == 0, matched.stderr
    assert "match" in matched.stdout and matched.stderr == ""  # no bar: stderr is a pipe
    mixed = run_cli("scan", "--workers", "2", "--json", alice, unrelated, env=env)
    assert mixed.returncode == 1, mixed.stderr
    assert [r["verdict"] for r in json.loads(mixed.stdout)] == ["match", "no_match"]


@pytest.mark.slow
def test_a_killed_worker_costs_its_file_an_error_and_the_crawl_goes_on(world) -> None:
    settings, files = world["settings"], world["files"]
    good = [files[0], files[1], files[3], files[0]]
    def hung(*_: object) -> None:
        raise TimeoutError("the crawl hung after its worker was killed")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(600)  # a hang fails the test instead of blocking the suite
    try:
        with crawl.ScanPool(settings, 2) as pool:
            victim = pool._workers[0]
            os.kill(victim.process.pid, signal.SIGSTOP)  # it cannot finish file 0 before the kill
            killed: list[int] = []

            def kill_when_busy() -> None:
                deadline = time.monotonic() + 60
                while victim.task is None and time.monotonic() < deadline:
                    time.sleep(0.001)
                killed.append(victim.task[0] if victim.task else -1)
                victim.process.kill()

            killer = threading.Thread(target=kill_when_busy)
            killer.start()
            outcomes = list(pool.scan(good))
            killer.join()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert killed == [0]
    assert [o.index for o in outcomes] == [0, 1, 2, 3]
    assert outcomes[0].result is None
    died = f"{files[0]}: the worker process scanning it died (killed by SIGKILL)"
    assert outcomes[0].error == died
    assert [o.result.verdict for o in outcomes[1:]] == ["match", "no_match", "match"]


def test_crawl_repository_fetches_each_sealed_key_once(world, monkeypatch) -> None:
    settings = world["settings"]
    asked: list[list[str]] = []
    original = Repository.sealed_keys

    def counting(self: Repository, asset_ids: Any) -> Any:
        ids = list(asset_ids)
        asked.append(ids)
        return original(self, ids)

    monkeypatch.setattr(Repository, "sealed_keys", counting)
    repo = crawl.open_crawl_repository(settings)
    try:
        first = repo.sealed_keys([world["asset_id"], "a-none"])
        second = repo.sealed_keys([world["asset_id"]])
        third = repo.sealed_keys(["a-none"])
    finally:
        repo.close()
    assert list(first) == list(second) == [world["asset_id"]] and third == {}
    assert first[world["asset_id"]] == second[world["asset_id"]]
    # the stored key once; an asset without one is asked again (a key may be stored meanwhile)
    assert asked == [[world["asset_id"], "a-none"], ["a-none"]]


def test_in_process_crawl_reports_each_file_in_order(world) -> None:
    settings, files = world["settings"], world["files"]
    done: list[int] = []
    repo = crawl.open_crawl_repository(settings)
    try:
        outcomes = list(crawl.scan_in_process(files, settings=settings, repo=repo,
                                              on_done=lambda o: done.append(o.index)))  # fmt: skip
    finally:
        repo.close()
    assert done == [o.index for o in outcomes] == [0, 1, 2, 3, 4]
    assert [o.result is None for o in outcomes] == [False, False, True, False, True]
    assert outcomes[2].error is not None and outcomes[2].error.startswith(f"{files[2]}: ")


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


@pytest.mark.parametrize(
    ("n_files", "stderr_tty", "stdout_tty", "as_json", "shown"),
    [
        (5, True, True, False, True),
        (5, True, False, False, True),  # tables to a file: the person still watches stderr
        (5, True, True, True, True),
        (5, True, False, True, False),  # --json to a pipe: nothing extra
        (5, False, True, False, False),  # stderr not a terminal
        (1, True, True, False, False),  # one file: nothing to count
    ],
)
def test_progress_bar_only_for_people(monkeypatch, n_files, stderr_tty, stdout_tty, as_json,
                                      shown) -> None:  # fmt: skip
    monkeypatch.setattr("sys.stderr", _Stream(stderr_tty))
    monkeypatch.setattr("sys.stdout", _Stream(stdout_tty))
    assert progress.wanted(n_files, as_json) is shown
