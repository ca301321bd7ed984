"""The hostile-file suite (issue 12): every generated bad file gets the exact expected treatment.

For each case of :mod:`generate`: ``scan`` and ``embed`` exit with the expected code (2), print
exactly one stderr line that starts ``meshmark:`` and names the file (escaped as the CLI shows
it), leave the input's bytes (and its side files) unchanged, write nothing outside the case's
output folder, never put the master key in an output, and stay under the memory ceiling: all
cases run in one child process under ``RLIMIT_AS`` = :data:`MEMORY_CEILING`.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import resource
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from generate import Case, generate

from meshmark.pipeline.cli.common import one_line

MEMORY_CEILING = 3 * 1024**3  # address space (numba/LLVM reserve ~1 GB of it at import)
HARNESS = Path(__file__).with_name("harness.py")


def snapshot(root: Path, skip: tuple[Path, ...]) -> dict[str, str]:
    """Every entry under ``root`` (not following symlinks) with a digest of what it is."""
    entries: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = [d for d in dirnames if here / d not in skip]
        for name in dirnames + filenames:
            path = here / name
            info = path.lstat()
            if stat.S_ISREG(info.st_mode):
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            elif stat.S_ISLNK(info.st_mode):
                digest = "link:" + os.readlink(path)
            else:
                digest = f"mode:{stat.S_IFMT(info.st_mode)}"
            entries[os.fsencode(path).hex()] = digest
    return entries


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> dict:
    work = tmp_path_factory.mktemp("hostile")
    control = tmp_path_factory.mktemp("hostile-control")  # the harness's own files
    home = work / "home"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(home)
    for args in (["init"], ["owners", "add", "alice"]):
        subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", *args], env=env,
                       check=True, capture_output=True, timeout=300)
    cases = generate(work / "cases", home)
    outputs = work / "out"
    listing = [{"kind": c.kind,
                "path_b64": base64.b64encode(os.fsencode(c.path)).decode(),
                "out_b64": base64.b64encode(os.fsencode(outputs / c.kind / "copy"
                                                        / os.path.basename(c.path))).decode()}
               for c in cases]
    (control / "cases.json").write_text(json.dumps(listing))
    before = snapshot(work, skip=(outputs, home))
    key_before = (home / "master.key").read_bytes()

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CEILING, MEMORY_CEILING))

    done = subprocess.run(
        [sys.executable, str(HARNESS), str(control / "cases.json"),
         str(control / "results.json")],
        env=env, capture_output=True, text=True, timeout=1500, preexec_fn=limit,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return {
        "cases": {c.kind: c for c in cases},
        "results": json.loads((control / "results.json").read_text()),
        "before": before,
        "after": snapshot(work, skip=(outputs, home)),
        "outputs": outputs,
        "key": key_before,
        "key_after": (home / "master.key").read_bytes(),
    }


def _kinds() -> list[str]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "home").mkdir()
        return [c.kind for c in generate(Path(tmp) / "cases", Path(tmp) / "home")]


KINDS = _kinds()


def test_there_are_at_least_60_kinds_across_the_four_formats(hostile):
    cases = hostile["cases"].values()
    assert len(KINDS) >= 60
    assert {c.fmt for c in cases} == {"obj", "ply", "gltf", "glb"}


@pytest.mark.parametrize("command", ["scan", "embed"])
@pytest.mark.parametrize("kind", KINDS)
def test_each_bad_file_is_refused_in_one_line_naming_it(hostile, kind, command):
    case: Case = hostile["cases"][kind]
    code, stderr = hostile["results"][kind][command]
    expected = case.scan_exit if command == "scan" else case.embed_exit
    assert code == expected, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("meshmark: ") and one_line(str(case.path)) in lines[0], lines[0]
    assert "internal error" not in lines[0], lines[0]


def test_inputs_are_unchanged_and_nothing_is_written_outside_the_outputs(hostile):
    assert hostile["after"] == hostile["before"]
    assert hostile["key_after"] == hostile["key"]


def test_no_output_holds_the_master_key_and_refused_jobs_deliver_nothing(hostile):
    outputs: Path = hostile["outputs"]
    written = [p for p in outputs.rglob("*") if p.is_file()] if outputs.exists() else []
    assert [p for p in written if hostile["key"] in p.read_bytes()] == []
    assert written == []


def test_memory_stayed_under_the_ceiling(hostile):
    peak = hostile["results"]["__peak_rss_kb__"] * 1024
    assert peak < MEMORY_CEILING, f"peak RSS {peak / 2**20:.0f} MB"
