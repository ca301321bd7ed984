"""The public contract of DESIGN.md as a user meets it at the prompt: every error is one line
on stderr and exit 2, usage errors included; the documented options exist; help reads whole."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (("scan",), ("scan", "FILE")),
        (("embed", "model.ply"), ("embed", "--owner")),
        (("owners", "add"), ("owners add", "ID")),
        (("scan", "--no-such-option", "x.ply"), ("scan", "--no-such-option")),
        (("no-such-command",), ("no-such-command",)),
        (("audit", "--limit", "0"), ("audit", "--limit")),
        (("status", "--limit", "-1"), ("status", "--limit")),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(run_cli, args, names) -> None:
    done = run_cli(*args)
    lines = done.stderr.splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("meshmark: "), done.stderr
    assert all(name in lines[0] for name in names), lines[0]
    assert done.stdout == ""


def test_assets_reindex_takes_from_as_design_names_it(run_cli, tmp_path) -> None:
    assert run_cli("init").returncode == 0
    for option in ("--from", "--path"):
        done = run_cli("assets", "reindex", "a-000000000000", option, tmp_path / "missing.ply")
        assert "No such option" not in done.stderr, done.stderr
        assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr


def test_help_paragraphs_are_wrapped_whole_not_at_the_docstring_line_breaks(run_cli) -> None:
    done = run_cli("scan", "--help", env={"COLUMNS": "200"})
    assert done.returncode == 0
    text = " ".join(line.strip(" │") for line in done.stdout.splitlines())
    # the docstring breaks after "(each error"; a whole paragraph keeps the phrase on one line
    assert "(each error is one line on stderr" in done.stdout, done.stdout
    assert "Exit 0 if every file matched" in text


def test_embed_of_an_unsupported_input_names_the_input_not_the_output(run_cli, tmp_path) -> None:
    assert run_cli("init").returncode == 0
    assert run_cli("owners", "add", "acme").returncode == 0
    source = tmp_path / "model.stl"
    source.write_text("solid x\nendsolid x\n")
    out = tmp_path / "out" / "copy.stl"
    done = run_cli("embed", source, "--owner", "acme", "--out", out)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"meshmark: {source}: unsupported file type"), done.stderr
    assert not out.parent.exists()


def test_a_folder_given_as_a_model_is_called_a_folder(run_cli, tmp_path) -> None:
    assert run_cli("init").returncode == 0
    folder = tmp_path / "models.ply"
    folder.mkdir()
    done = run_cli("scan", folder)
    assert done.returncode == 2
    assert done.stderr.strip() == f"meshmark: {folder}: is a folder, not a file", done.stderr


def test_debug_shows_meshmark_logs_without_the_compiler_chatter() -> None:
    import logging

    from meshmark.pipeline.cli import configure_logging

    root = logging.getLogger()
    saved = root.level, list(root.handlers)
    try:
        configure_logging(True)
        assert logging.getLogger("meshmark.pipeline.scan").isEnabledFor(logging.DEBUG)
        for chatty in ("numba.core.ssa", "numba.core.byteflow", "matplotlib.font_manager"):
            assert not logging.getLogger(chatty).isEnabledFor(logging.DEBUG), chatty
            assert logging.getLogger(chatty).isEnabledFor(logging.WARNING), chatty
    finally:
        root.setLevel(saved[0])
        root.handlers[:] = saved[1]


def test_export_into_a_missing_folder_is_one_line_naming_the_file(run_cli, tmp_path) -> None:
    assert run_cli("init").returncode == 0
    target = tmp_path / "no-such-folder" / "backup.json"
    done = run_cli("export", target)
    assert done.returncode == 2
    reason = "cannot write the export: No such file or directory"
    assert done.stderr.strip() == f"meshmark: {target}: {reason}"


def test_export_leaves_a_users_file_of_the_temporary_name_alone(run_cli, tmp_path) -> None:
    assert run_cli("init").returncode == 0
    mine = tmp_path / "backup.json.tmp"
    mine.write_text("my notes")
    assert run_cli("export", tmp_path / "backup.json").returncode == 0
    assert mine.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(("backup", ".backup"))) \
        == ["backup.json", "backup.json.tmp"]


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_report_verify_of_a_fifo_or_device_refuses_at_once(run_cli, tmp_path, kind) -> None:
    import os

    path = tmp_path / "evidence.html"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    done = run_cli("report", "verify", path, "--public-key", tmp_path / "k.pem", timeout=30)
    assert done.returncode == 2
    assert done.stderr.strip() == f"meshmark: {path}: not a regular file (a FIFO, device or socket)"


@pytest.mark.parametrize("role", ["import", "source-key-file", "public-key"])
def test_admin_files_that_are_fifos_are_refused_at_once(run_cli, tmp_path, role) -> None:
    import os

    assert run_cli("init").returncode == 0
    fifo = tmp_path / f"{role}.fifo"
    os.mkfifo(fifo)
    export = tmp_path / "backup.json"
    assert run_cli("export", export).returncode == 0
    report = tmp_path / "evidence.html"
    report.write_text("not a report\n")
    args = {
        "import": ("import", fifo),
        "source-key-file": ("import", export, "--source-key-file", fifo),
        "public-key": ("report", "verify", report, "--public-key", fifo),
    }[role]
    done = run_cli(*args, timeout=30)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"meshmark: {fifo}: not a regular file (a FIFO, device or socket)"


def test_watch_takes_json_as_design_lists_it_and_logs_json_lines(cli_env, tmp_path) -> None:
    import json
    import signal
    import subprocess
    import sys

    assert subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", "init"], env=cli_env,
                          capture_output=True).returncode == 0  # fmt: skip
    watch = subprocess.Popen(
        [sys.executable, "-m", "meshmark.pipeline.cli", "watch", str(tmp_path / "in"),
         "--out", str(tmp_path / "out"), "--json", "--workers", "1"],
        env=cli_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        first = watch.stdout.readline() if watch.stdout else ""
    finally:
        watch.send_signal(signal.SIGTERM)
        _, err = watch.communicate(timeout=60)
    assert json.loads(first)["event"] == "started", (first, err)
    assert watch.returncode == 0, err


@pytest.mark.parametrize("target", ["suspect", "suspect-respelt", "side-file"])
def test_a_report_never_overwrites_the_suspect_or_a_model_file(run_cli, tmp_path, target) -> None:
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.shapes import icosphere

    assert run_cli("init").returncode == 0
    suspect = tmp_path / "leak.ply"
    mesh = icosphere(3)
    write_ply_mesh(suspect, mesh.vertices, mesh.faces)
    evidence = suspect.read_bytes()
    report = {"suspect": suspect, "suspect-respelt": tmp_path / "x" / ".." / "leak.ply",
              "side-file": tmp_path / "leak.bin"}[target]
    (tmp_path / "x").mkdir()
    done = run_cli("scan", suspect, "--report", report)
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and str(report) in done.stderr, done.stderr
    assert suspect.read_bytes() == evidence  # the evidence is untouched
    assert target != "side-file" or not report.exists()


def test_one_owner_and_an_existing_folder_gets_the_owner_layout_as_help_says(tmp_path) -> None:
    from meshmark.pipeline.embed import output_paths

    (tmp_path / "out").mkdir()
    paths = output_paths(tmp_path / "robot.glb", ["acme"], tmp_path / "out")
    assert paths == {"acme": tmp_path / "out" / "acme" / "robot.glb"}
    assert output_paths(tmp_path / "robot.glb", ["acme"], tmp_path / "x.glb") == {
        "acme": tmp_path / "x.glb"}


@pytest.mark.parametrize(
    ("command", "name"),
    [
        (("export",), "master.key"),
        (("export",), "registry.db"),
        (("export",), "registry.db-wal"),
        (("report", "public-key", "--out"), "report-signing.pem"),
        (("report", "public-key", "--out"), "master.key"),
        (("scan", "SUSPECT", "--report"), "master.key"),
    ],
)
def test_outputs_never_replace_meshmarks_own_state(
    run_cli, tmp_path, meshmark_home, command, name
) -> None:
    """`export ~/.meshmark/master.key` replaced the master key with the backup: every asset key
    was lost at once."""
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.shapes import icosphere

    assert run_cli("init").returncode == 0
    assert run_cli("report", "public-key").returncode == 0  # creates the signing key
    suspect = tmp_path / "leak.ply"
    mesh = icosphere(3)
    write_ply_mesh(suspect, mesh.vertices, mesh.faces)
    state = {p.name: p.read_bytes() for p in meshmark_home.iterdir() if p.is_file()}
    target = meshmark_home / name
    args = [suspect if a == "SUSPECT" else a for a in command]
    done = run_cli(*args, target)
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and "own state" in done.stderr, done.stderr
    assert state["master.key"] == (meshmark_home / "master.key").read_bytes()
    assert state["report-signing.pem"] == (meshmark_home / "report-signing.pem").read_bytes()
    assert run_cli("owners", "list").returncode == 0


@pytest.mark.parametrize("where", ["missing-folder", "a-folder"])
def test_public_key_out_is_a_file_in_an_existing_folder_as_report_is(
    run_cli, tmp_path, where
) -> None:
    """`report public-key --out keys` (an existing folder) ended in "internal error:
    IsADirectoryError", and `--out typo/k.pem` made the folder `typo/`, where `--report` and
    `export` refuse a missing folder: one line, exit 2, nothing written."""
    assert run_cli("init").returncode == 0
    folder = tmp_path / "keys"
    if where == "a-folder":
        folder.mkdir()
    target = folder if where == "a-folder" else folder / "k.pem"
    done = run_cli("report", "public-key", "--out", target)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "cannot write the public key" in lines[0], done.stderr
    assert "internal error" not in done.stderr
    assert not (folder / "k.pem").exists() and folder.exists() == (where == "a-folder")
    assert list(tmp_path.glob("**/*.tmp")) == []


def test_one_owner_and_out_with_a_trailing_slash_is_a_folder_even_if_missing(
    run_cli, tmp_path
) -> None:
    """`embed robot.ply --owner acme --out delivered/` with no `delivered/` yet said
    "delivered: unsupported file type '(no suffix)'": the slash says it is a folder. A path
    with neither a suffix nor a slash now says what --out wants."""
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.shapes import icosphere

    assert run_cli("init").returncode == 0
    assert run_cli("owners", "add", "acme").returncode == 0
    source = tmp_path / "robot.ply"
    mesh = icosphere(3)
    write_ply_mesh(source, mesh.vertices, mesh.faces)
    done = run_cli("embed", source, "--owner", "acme", "--out", f"{tmp_path / 'delivered'}/")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "delivered" / "acme" / "robot.ply").is_file()
    done = run_cli("embed", source, "--owner", "acme", "--out", tmp_path / "plain")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "trailing '/'" in done.stderr and not (tmp_path / "plain").exists()


def test_init_with_a_file_where_the_home_or_registry_goes_is_one_line(run_cli, tmp_path) -> None:
    """`meshmark --home model.obj init` ended in "internal error: FileExistsError"."""
    blocker = tmp_path / "model.obj"
    blocker.write_text("v 0 0 0\n")
    for args in (("--home", blocker), ("--home", tmp_path / "h", "--db",
                                       f"sqlite:///{blocker}/registry.db")):  # fmt: skip
        done = run_cli(*args, "init")
        lines = done.stderr.splitlines()
        assert done.returncode == 2 and len(lines) == 1, done.stderr
        assert "internal error" not in lines[0] and str(blocker) in lines[0], lines
    assert blocker.read_text() == "v 0 0 0\n"


def test_an_export_from_another_master_key_names_the_options_that_import_it(
    run_cli, tmp_path
) -> None:
    """The refusal said "give the source master key or allow a foreign master key", naming
    neither option a user would type."""
    other = {"MESHMARK_HOME": str(tmp_path / "other-home")}
    assert run_cli("init", env=other).returncode == 0
    assert run_cli("export", tmp_path / "backup.json", env=other).returncode == 0
    assert run_cli("init").returncode == 0
    done = run_cli("import", tmp_path / "backup.json")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "--source-key-file" in done.stderr and "--allow-foreign-master-key" in done.stderr
    assert run_cli("import", tmp_path / "backup.json", "--source-key-file",
                   tmp_path / "other-home" / "master.key").returncode == 0  # fmt: skip
