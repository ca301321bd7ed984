"""Issue 12, finding 1: a delivered copy never carries a file from outside the input's folder.

Side files (an OBJ's mtl and textures, a glTF's buffers and images) are taken only when they are
regular files inside the input's own folder tree (or an admin's asset roots), never through a
symlink leading out of it and never from the meshmark home; anything else refuses the job.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, call_with_deadline, write_gltf, write_obj

from meshmark.core.errors import MeshmarkError
from meshmark.db.models import JOB_FAILED
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.inbox import JobPlan
from meshmark.pipeline.worker import enqueue, run_job
from meshmark.plugins.formats.errors import UnsafeFileError as UnsafePathError


@pytest.fixture
def settings(meshmark_home: Path) -> Settings:
    return load_settings(home=meshmark_home, environ={})


@pytest.fixture
def repo(settings: Settings):
    repository = open_repository(settings, create=True)
    repository.add_owner("alice")
    yield repository
    repository.close()


@pytest.fixture
def secret(repo, settings: Settings) -> bytes:
    """The master key's bytes, as a file under the home."""
    return (settings.home / "master.key").read_bytes()


def leaked(folder: Path, secret: bytes) -> list[Path]:
    """Files under ``folder`` holding the secret."""
    if not folder.exists():
        return []
    return [p for p in folder.rglob("*") if p.is_file() and secret in p.read_bytes()]


def obj_with(folder: Path, header: str) -> Path:
    V, F = bumpy_sphere()
    return write_obj(folder / "model.obj", V, F, header)


def test_mtllib_symlink_to_the_master_key_is_refused(tmp_path, settings, repo, secret):
    source = obj_with(tmp_path / "in", "mtllib model.mtl")
    (source.parent / "model.mtl").symlink_to(settings.home / "master.key")
    out = tmp_path / "out"
    with pytest.raises(UnsafePathError, match="model.mtl"):
        embed_file(source, ["alice"], out / "model.obj", settings=settings, repo=repo)
    assert leaked(out, secret) == []
    assert not (out / "model.obj").exists()


def test_texture_symlink_to_the_master_key_is_refused(tmp_path, settings, repo, secret):
    source = obj_with(tmp_path / "in", "mtllib model.mtl")
    (source.parent / "model.mtl").write_text("newmtl a\nmap_Kd tex/key.png\n")
    (source.parent / "tex").mkdir()
    (source.parent / "tex" / "key.png").symlink_to(settings.home / "master.key")
    out = tmp_path / "out"
    with pytest.raises(UnsafePathError, match="key.png"):
        embed_file(source, ["alice"], out / "model.obj", settings=settings, repo=repo)
    assert leaked(out, secret) == []


def test_side_file_inside_the_home_is_refused_even_without_a_symlink(
    tmp_path, settings, repo, secret
):
    # The input sits in a folder that also holds the home (embed ~/model.obj, home ~/.meshmark).
    rel = os.path.relpath(settings.home / "master.key", tmp_path)
    source = obj_with(tmp_path, f"mtllib {rel}")
    out = tmp_path / "delivered"
    with pytest.raises(UnsafePathError, match="home"):
        embed_file(source, ["alice"], out / "model.obj", settings=settings, repo=repo)
    assert leaked(out, secret) == []


def test_gltf_image_and_spare_buffer_symlinks_are_refused(tmp_path, settings, repo, secret):
    V, F = bumpy_sphere()
    key = settings.home / "master.key"
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "look.png").symlink_to(key)
    source = write_gltf(folder / "scene.gltf", V, F, extra={"images": [{"uri": "look.png"}]})
    out = tmp_path / "out"
    with pytest.raises(UnsafePathError, match="look.png"):
        embed_file(source, ["alice"], out / "scene.gltf", settings=settings, repo=repo)
    assert leaked(out, secret) == []

    (folder / "spare.bin").symlink_to(key)
    source = write_gltf(folder / "scene2.gltf", V, F,
                        extra={"buffers": [{"uri": "spare.bin", "byteLength": 32}]})
    with pytest.raises(UnsafePathError, match="spare.bin"):
        embed_file(source, ["alice"], out / "scene2.gltf", settings=settings, repo=repo)
    assert leaked(out, secret) == []


def test_a_fifo_side_file_is_refused_not_waited_for(tmp_path, settings, repo):
    source = obj_with(tmp_path / "in", "mtllib model.mtl")
    fifo = source.parent / "model.mtl"
    os.mkfifo(fifo)
    with pytest.raises(UnsafePathError, match="regular file"):
        call_with_deadline(lambda: embed_file(
            source, ["alice"], tmp_path / "out" / "model.obj", settings=settings, repo=repo
        ), 60.0, (fifo,))


def test_side_files_inside_the_input_tree_are_still_copied(tmp_path, settings, repo):
    source = obj_with(tmp_path / "in", "mtllib mat/model.mtl")
    (source.parent / "mat").mkdir()
    (source.parent / "mat" / "model.mtl").write_text("newmtl a\nmap_Kd ../tex/a.png\n")
    (source.parent / "tex").mkdir()
    (source.parent / "tex" / "a.png").write_bytes(b"png")
    (source.parent / "alias.mtl").symlink_to("mat/model.mtl")  # a symlink that stays inside
    out = tmp_path / "out" / "model.obj"
    embed_file(source, ["alice"], out, settings=settings, repo=repo)
    assert (out.parent / "mat" / "model.mtl").read_text().startswith("newmtl a")
    assert (out.parent / "tex" / "a.png").read_bytes() == b"png"


def test_the_daemon_refuses_and_fails_the_job_permanently(tmp_path, settings, repo, secret):
    inbox, outbox = tmp_path / "inbox", tmp_path / "outbox"
    source = obj_with(inbox / "alice", "mtllib .m.mtl")  # hidden: the daemon never takes it
    (source.parent / ".m.mtl").symlink_to(settings.home / "master.key")
    output = outbox / "alice" / "model.obj"
    job = enqueue(repo, JobPlan(source, "alice", output, Path("model.obj")))
    outcome = run_job(job.id, settings=settings, repo=repo)
    assert outcome.state == JOB_FAILED and outcome.permanent
    assert "outside" in (outcome.error or "") or "home" in (outcome.error or "")
    assert leaked(outbox, secret) == []


def test_refusal_is_a_meshmark_error_naming_the_input(tmp_path, settings, repo):
    source = obj_with(tmp_path / "in", "mtllib /etc/hostname")
    if not Path("/etc/hostname").is_file():
        pytest.skip("no /etc/hostname here")
    with pytest.raises(MeshmarkError) as caught:
        embed_file(source, ["alice"], tmp_path / "out" / "m.obj", settings=settings, repo=repo)
    assert str(source) in str(caught.value)
