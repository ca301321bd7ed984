"""Issue 12, finding 2: nothing is written outside the owner's output folder.

Owner ids follow one documented pattern (letters, digits, ``-_.@``, no leading dot, at most 200
characters and 255 UTF-8 bytes, NFC, no control or bidi characters), and every side file's
destination must resolve inside the output folder.
"""

from __future__ import annotations

import unicodedata
from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, write_gltf, write_obj

from meshmark.core.errors import MeshmarkError
from meshmark.db.errors import RegistryError
from meshmark.db.owner_ids import check_owner_id
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.inbox import plan_inbox_file
from meshmark.plugins.formats.errors import UnsafeFileError as UnsafePathError
from meshmark.plugins.formats.safety import side_policy


@pytest.fixture
def settings(meshmark_home: Path) -> Settings:
    return load_settings(home=meshmark_home, environ={})


@pytest.fixture
def repo(settings: Settings):
    repository = open_repository(settings, create=True)
    repository.add_owner("alice")
    yield repository
    repository.close()


BAD_IDS = [
    "..", ".", ".hidden", "a/b", "a\\b", "", " alice", "al ice", "a\nb", "a\x00b", "a\x1bb",
    "a\u202eb", "a\u200fb", "x" * 201, "\u00e9" * 130,  # 260 UTF-8 bytes
    unicodedata.normalize("NFD", "caf\u00e9"), "a:b", "a*b",
]
GOOD_IDS = ["alice2", "Bob-2", "ops@acme.example", "a.b_c-d", "caf\u00e9", "x" * 200, "3d"]


@pytest.mark.parametrize("owner_id", BAD_IDS, ids=repr)
def test_bad_owner_ids_are_refused_when_added(repo, owner_id):
    with pytest.raises(RegistryError, match="invalid owner id"):
        repo.add_owner(owner_id)


@pytest.mark.parametrize("owner_id", GOOD_IDS)
def test_good_owner_ids_are_accepted(repo, owner_id):
    assert check_owner_id(owner_id) == owner_id
    assert repo.add_owner(owner_id).id == owner_id


def test_owner_dot_dot_already_in_the_registry_cannot_write_above_the_output(
    tmp_path, settings, repo
):
    from meshmark.db.models import Owner, utcnow

    with repo.database.write() as session:  # as an older meshmark let it in
        session.add(Owner(id="..", status="active", created_at=utcnow()))
    V, F = bumpy_sphere()
    source = write_obj(tmp_path / "in" / "m.obj", V, F)
    out = tmp_path / "deep" / "out"
    with pytest.raises(MeshmarkError, match="invalid owner id"):
        embed_file(source, ["alice", ".."], out, settings=settings, repo=repo)
    assert not (tmp_path / "deep" / "m.obj").exists()
    assert not out.exists() or not any(out.rglob("*.obj"))


def test_inbox_owner_folder_must_be_a_valid_owner_id(tmp_path):
    inbox, outbox = tmp_path / "inbox", tmp_path / "outbox"
    with pytest.raises(UnsafePathError, match="invalid owner id"):
        plan_inbox_file(inbox, outbox, inbox / "al ice" / "m.obj")


def test_mtllib_above_the_input_is_not_written_above_the_output(tmp_path, settings, repo):
    V, F = bumpy_sphere()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "x.mtl").write_text("newmtl a\n")
    source = write_obj(tmp_path / "assets" / "in" / "m.obj", V, F, "mtllib ../../elsewhere/x.mtl")
    out = tmp_path / "o1" / "o2" / "m.obj"
    # Even from an asset root that holds the material, the destination must stay inside.
    with side_policy(asset_roots=[tmp_path]), pytest.raises(UnsafePathError, match="x.mtl"):
        from meshmark.plugins.formats import read_mesh

        read_mesh(source).write(out, V + 1e-4)
    assert (tmp_path / "elsewhere" / "x.mtl").read_text() == "newmtl a\n"
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.rglob("x.mtl")) == ["x.mtl"]


def test_gltf_buffer_uri_with_dot_dot_is_not_written_outside(tmp_path, settings, repo):
    V, F = bumpy_sphere()
    folder = tmp_path / "a" / "b"
    source = write_gltf(folder / "scene.gltf", V, F)
    (folder / "scene.bin").rename(tmp_path / "a" / "scene.bin")
    text = source.read_text().replace('"uri": "scene.bin"', '"uri": "../scene.bin"')
    source.write_text(text)
    out = tmp_path / "out" / "x" / "scene.gltf"
    with side_policy(asset_roots=[tmp_path / "a"]), pytest.raises(UnsafePathError):
        from meshmark.plugins.formats import read_mesh

        read_mesh(source).write(out, V + 1e-4)
    assert not (tmp_path / "out" / "scene.bin").exists()
    assert not out.exists()
