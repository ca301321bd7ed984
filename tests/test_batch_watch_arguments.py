"""`batch` and `watch` refuse arguments that cannot work, in one line and exit 2, before any
model is read: `batch missing/` and `batch model.obj` marked nothing and exited 0 (a script
took it for success); `batch DIR --out file` and `--owner typo` failed every model one by one;
`watch model.obj` and `watch INBOX --out file` ended in "internal error: FileExistsError"."""

from __future__ import annotations

from pathlib import Path

import pytest

from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import icosphere


@pytest.fixture
def models(run_cli, tmp_path: Path) -> Path:
    assert run_cli("init").returncode == 0
    assert run_cli("owners", "add", "acme").returncode == 0
    folder = tmp_path / "models"
    folder.mkdir()
    mesh = icosphere(3)
    write_ply_mesh(folder / "a.ply", mesh.vertices, mesh.faces)
    (tmp_path / "file.txt").write_text("not a folder\n")
    return folder


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (("batch", "{tmp}/missing", "--owner", "acme", "--out", "{tmp}/out"), "no such folder"),
        (("batch", "{tmp}/models/a.ply", "--owner", "acme", "--out", "{tmp}/out"), "not a folder"),
        (("batch", "{tmp}/models", "--owner", "acme", "--out", "{tmp}/file.txt"), "not a file"),
        (("batch", "{tmp}/models", "--owner", "acmee", "--out", "{tmp}/out"), "'acmee'"),
        (("watch", "{tmp}/file.txt", "--out", "{tmp}/out"), "inbox must be a folder"),
        (("watch", "{tmp}/models", "--out", "{tmp}/file.txt"), "outbox must be a folder"),
    ],
)
def test_impossible_arguments_are_one_line_exit_2_and_read_nothing(
    run_cli, models: Path, args: tuple[str, ...], said: str
) -> None:
    tmp = models.parent
    done = run_cli(*(a.format(tmp=tmp) for a in args), timeout=60)
    lines = done.stderr.splitlines()
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert len(lines) == 1 and said in lines[0] and "internal error" not in lines[0], lines
    assert not (tmp / "out").exists()  # nothing delivered, no OUTBOX made
