"""Issue 12, finding 7: every file a customer can receive is attributable.

The issue is recorded after the copy is written to its temporary name and before it is renamed
to its final path, so a kill -9 right after the first output appears leaves a recorded copy;
temporary files a killed run left beside an output are removed by the next run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, ply_bytes

from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.files import sha256_file

KILLED_AFTER_RENAME = """
import os, sys
real = os.replace
def replace(src, dst, *args, **kwargs):
    real(src, dst, *args, **kwargs)
    if os.fspath(dst).endswith(sys.argv[1]):
        os._exit(137)  # as kill -9 the moment the copy appears under its final name
os.replace = replace
from meshmark.pipeline.cli import main
main(sys.argv[2:])
"""


@pytest.fixture
def settings(meshmark_home: Path):
    return load_settings(home=meshmark_home, environ={})


@pytest.fixture
def repo(settings):
    repository = open_repository(settings, create=True)
    repository.add_owner("alice")
    repository.add_owner("bob")
    yield repository
    repository.close()


@pytest.fixture
def model(tmp_path: Path) -> Path:
    V, F = bumpy_sphere(4)
    path = tmp_path / "in" / "m.ply"
    path.parent.mkdir()
    path.write_bytes(ply_bytes(V, F))
    return path


def test_a_copy_killed_the_moment_it_appears_is_already_recorded(tmp_path, model, repo,
                                                                 cli_env):
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", KILLED_AFTER_RENAME, os.sep + "alice" + os.sep + "m.ply",
         "embed", str(model), "--owner", "alice", "--owner", "bob", "--out", str(out)],
        env=cli_env, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 137, done.stderr
    delivered = out / "alice" / "m.ply"
    assert delivered.is_file()
    issue = repo.find_issue_by_output_hash(sha256_file(delivered))
    assert issue is not None and issue.owner_id == "alice"
    assert not (out / "bob" / "m.ply").exists()


def test_leftover_temporary_files_are_removed_by_the_next_run(tmp_path, model, settings, repo):
    target = tmp_path / "out" / "m.ply"
    target.parent.mkdir()
    leftover = target.parent / ".m.ply.k1ll3d.tmp"
    leftover.write_bytes(b"half a copy")
    embed_file(model, ["alice"], target, settings=settings, repo=repo)
    assert not leftover.exists() and target.is_file()
