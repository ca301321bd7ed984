"""Issue 12, finding 11: every failure is one stderr line naming the file, whatever it was.

Mesh-validity errors of ``scan``, internal errors (1e300 coordinates, a ``--home`` that is a file,
a deeply nested import), numpy warnings, and a file name holding a newline (which must not be
able to print a second ``meshmark:`` line).
"""

from __future__ import annotations

import pytest
from meshfiles import bumpy_sphere, write_obj


@pytest.fixture
def initialised(run_cli):
    done = run_cli("init")
    assert done.returncode == 0, done.stderr
    return run_cli


def one_line(done) -> str:
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("meshmark: ")
    return lines[0]


def test_scan_of_a_flat_mesh_names_the_file(initialised, tmp_path):
    path = tmp_path / "flat.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    done = initialised("scan", path)
    assert done.returncode == 2 and str(path) in one_line(done)


def test_huge_coordinates_are_one_line_naming_the_file(initialised, tmp_path):
    V, F = bumpy_sphere(3)
    path = write_obj(tmp_path / "huge.obj", V * 1e300, F)
    for command in (("scan", path), ("embed", path, "--owner", "x", "--out", tmp_path / "o.obj")):
        done = initialised(*command)
        assert done.returncode == 2 and str(path) in one_line(done), done.stderr


def test_a_file_name_with_a_newline_cannot_spoof_a_second_line(initialised, tmp_path):
    path = tmp_path / "a\nmeshmark: spoofed.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    done = initialised("scan", path)
    line = one_line(done)
    assert done.returncode == 2 and "a\\nmeshmark: spoofed.obj" in line


def test_home_that_is_a_file_is_one_line_naming_it(run_cli, tmp_path):
    home = tmp_path / "not-a-folder"
    home.write_text("x")
    done = run_cli("--home", home, "init")
    assert done.returncode == 2 and str(home) in one_line(done)


def test_deeply_nested_import_is_one_line_naming_the_file(initialised, tmp_path):
    path = tmp_path / "nested.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    done = initialised("import", path)
    assert done.returncode == 2 and str(path) in one_line(done)
    assert "internal error" not in done.stderr


def test_numpy_warnings_add_no_stderr_line(initialised, tmp_path):
    V, F = bumpy_sphere(3)
    path = write_obj(tmp_path / "tiny.obj", V * 1e-160, F)  # squares underflow, sums overflow
    done = initialised("scan", path)
    assert done.returncode in (1, 2)
    assert len(done.stderr.splitlines()) <= 1, done.stderr
    assert "Warning" not in done.stderr
