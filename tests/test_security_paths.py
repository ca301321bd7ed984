"""Issue 12, finding 5: file names that are not UTF-8 are stored losslessly and shown escaped.

The registry's path columns store such names through surrogateescape (a marked, reversible
escape), so the daemon's journal, an issued copy's output path and the audit log keep the exact
bytes; the CLI shows them escaped.
"""

from __future__ import annotations

import os
from pathlib import Path

from meshfiles import bumpy_sphere, ply_bytes

from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import plan_inbox_file
from meshmark.pipeline.scan import scan_file
from meshmark.pipeline.worker import enqueue

BAD = os.fsdecode(b"caf\xe9-\xff.ply")  # Latin-1 bytes: not UTF-8


def mesh_file(path: Path) -> Path:
    V, F = bumpy_sphere(4)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(ply_bytes(V, F))
    return path


def test_the_journal_stores_a_non_utf8_name_losslessly(tmp_path, repo):
    inbox, outbox = tmp_path / "inbox", tmp_path / "outbox"
    path = mesh_file(inbox / "alice" / BAD)
    job = enqueue(repo, plan_inbox_file(inbox, outbox, path))
    again = repo.journal.get(job.id) if hasattr(repo.journal, "get") else job
    assert os.fsencode(again.input_path) == os.fsencode(str(path))
    assert enqueue(repo, plan_inbox_file(inbox, outbox, path)).id == job.id  # found again


def test_embed_to_a_non_utf8_name_records_it_and_scan_names_it(tmp_path, settings, repo):
    model = mesh_file(tmp_path / "in" / "m.ply")
    out = tmp_path / "out" / BAD
    [issue] = embed_file(model, ["alice"], out, settings=settings, repo=repo)
    recorded = repo.find_issue_by_output_hash(sha256_file(out))
    assert recorded is not None and os.fsencode(recorded.output_path) == os.fsencode(str(out))
    result = scan_file(out, settings=settings, repo=repo)
    assert result.verdict == "match" and result.best.owner_id == "alice"
    [audit] = repo.recent_scans(1)
    assert os.fsencode(audit.file_name) == os.fsencode(str(out))


def test_the_cli_shows_a_non_utf8_name_escaped(run_cli, tmp_path):
    assert run_cli("init").returncode == 0
    path = tmp_path / BAD
    path.write_bytes(b"garbage")
    done = run_cli("scan", path)
    assert done.returncode == 2
    assert "caf\\xe9-\\xff.ply" in done.stderr and len(done.stderr.splitlines()) == 1
