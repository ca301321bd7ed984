"""Specification of the embed use case (meshmark.pipeline.embed), in-process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshmark.core.errors import MeshmarkError
from meshmark.core.mesh import Mesh
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.embed import EmbedError, embed_file, load_asset_key
from meshmark.pipeline.files import sha256_file
from meshmark.plugins.formats import read_mesh
from meshmark.plugins.formats.errors import CorruptFileError


@pytest.fixture
def settings(registry) -> Settings:
    return registry[0]


@pytest.fixture
def repo(registry):
    return registry[1]


@pytest.fixture
def model(tmp_path: Path, small_blob_mesh: Mesh, write_ply) -> Path:
    return write_ply(tmp_path / "in" / "model.ply", small_blob_mesh)


def files_under(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


def test_one_owner_gets_one_file_that_differs_only_in_positions(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    out = tmp_path / "out" / "alice.ply"
    [issue] = embed_file(model, ["alice"], out, settings=settings, repo=repo)
    assert issue.output == out and out.is_file()
    assert issue.owner_id == "alice" and issue.bits == settings.n_bits and issue.new_asset
    assert issue.output_sha256 == sha256_file(out)
    source, copy = read_mesh(model), read_mesh(out)
    np.testing.assert_array_equal(source.faces, copy.faces)
    moved = np.linalg.norm(copy.positions - source.positions, axis=1)
    assert moved.max() > 0.0
    assert moved.max() < 0.05 * np.ptp(source.positions, axis=0).max()
    [recorded] = repo.issues_for_asset(issue.asset_id)
    assert (recorded.owner_id, recorded.output_sha256) == ("alice", issue.output_sha256)


def test_several_owners_get_owner_folders_with_the_input_name(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    out = tmp_path / "delivered"
    issues = embed_file(model, ["alice", "bob", "alice"], out, settings=settings, repo=repo)
    assert [i.owner_id for i in issues] == ["alice", "bob"]  # duplicates given once
    assert files_under(out) == [out / "alice" / "model.ply", out / "bob" / "model.ply"]
    assert len({i.output_sha256 for i in issues}) == 2
    assert len({i.asset_id for i in issues}) == 1


def test_same_source_file_reuses_its_asset_and_key(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    [first] = embed_file(model, ["alice"], tmp_path / "a.ply", settings=settings, repo=repo)
    [again] = embed_file(model, ["bob"], tmp_path / "b.ply", settings=settings, repo=repo)
    assert again.asset_id == first.asset_id and not again.new_asset
    assert repo.count_assets() == 1
    key = load_asset_key(repo, first.asset_id)
    assert key.n_bits == settings.n_bits and key.profile == settings.profile


def test_explicit_asset_with_other_bit_count_is_refused(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    [first] = embed_file(model, ["alice"], tmp_path / "a.ply", settings=settings, repo=repo)
    with pytest.raises(EmbedError, match=f"carries {settings.n_bits} bits"):
        embed_file(
            model, ["bob"], tmp_path / "b.ply", asset_id=first.asset_id, n_bits=128,
            settings=settings, repo=repo,
        )
    assert not (tmp_path / "b.ply").exists()


@pytest.mark.parametrize("owners", [["nobody"], ["alice", "nobody"]])
def test_unknown_owner_is_refused_and_nothing_is_written(
    owners: list[str], model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    out = tmp_path / "out"
    with pytest.raises(EmbedError, match="unknown owner 'nobody'"):
        embed_file(model, owners, out / "x.ply", settings=settings, repo=repo)
    assert files_under(out) == []
    assert repo.count_assets() == 0


def test_disabled_owner_is_refused_and_nothing_is_written(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    repo.disable_owner("carol")
    with pytest.raises(EmbedError, match="'carol' is disabled"):
        embed_file(model, ["alice", "carol"], tmp_path / "out", settings=settings, repo=repo)
    assert files_under(tmp_path / "out") == []


def test_output_equal_to_input_is_refused(
    model: Path, settings: Settings, repo: Repository
) -> None:
    before = sha256_file(model)
    with pytest.raises(EmbedError, match="overwrite the input"):
        embed_file(model, ["alice"], model, settings=settings, repo=repo)
    assert sha256_file(model) == before


def test_output_folder_layout_that_hits_the_input_is_refused(
    tmp_path: Path, small_blob_mesh: Mesh, write_ply, settings: Settings, repo: Repository
) -> None:
    model = write_ply(tmp_path / "store" / "alice" / "model.ply", small_blob_mesh)
    with pytest.raises(EmbedError, match="overwrite the input"):
        embed_file(model, ["alice", "bob"], tmp_path / "store", settings=settings, repo=repo)
    assert not (tmp_path / "store" / "bob").exists()


def test_output_in_another_format_is_refused(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    with pytest.raises(EmbedError, match="keep the input's format"):
        embed_file(model, ["alice"], tmp_path / "x.obj", settings=settings, repo=repo)


@pytest.mark.parametrize(
    "content", [b"", b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n", b"hello"]
)
def test_unreadable_input_writes_and_registers_nothing(
    content: bytes, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    bad = tmp_path / "bad.ply"
    bad.write_bytes(content)
    with pytest.raises(CorruptFileError) as caught:
        embed_file(bad, ["alice"], tmp_path / "out" / "x.ply", settings=settings, repo=repo)
    assert caught.value.path == str(bad) and "\n" not in str(caught.value)
    assert files_under(tmp_path / "out") == []
    assert repo.count_assets() == 0


def test_missing_input_is_an_error_naming_the_file(
    tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    with pytest.raises(MeshmarkError) as caught:
        embed_file(tmp_path / "nope.ply", ["alice"], tmp_path / "x.ply",
                    settings=settings, repo=repo)
    assert str(tmp_path / "nope.ply") in str(caught.value)


def test_ingest_opens_the_registry_from_settings_when_not_given(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    [issue] = embed_file(model, ["bob"], tmp_path / "b.ply", settings=settings)
    assert repo.get_asset(issue.asset_id).name == "model.ply"


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
@pytest.mark.slow
def test_clean_output_delivers_the_welded_mesh_and_it_scans_to_its_owner(
    suffix: str, tmp_path: Path, settings: Settings, repo: Repository, blob_mesh
) -> None:
    from meshmark.pipeline.scan import scan_file
    from meshmark.plugins.formats import read_mesh, write_obj_mesh, write_ply_mesh

    # a source with split seams: every face has its own three vertices (like a UV-mapped export)
    F = blob_mesh.faces
    V = blob_mesh.vertices[F.ravel()]
    split = np.arange(len(V)).reshape(-1, 3)
    source = tmp_path / f"split{suffix}"
    (write_ply_mesh if suffix == ".ply" else write_obj_mesh)(source, V, split)
    [issue] = embed_file(source, ["alice"], tmp_path / f"clean{suffix}", clean_output=True,
                          settings=settings, repo=repo)  # fmt: skip
    delivered = read_mesh(issue.output)
    assert len(delivered.positions) == blob_mesh.n_vertices  # welded: seams merged
    result = scan_file(issue.output, settings=settings, repo=repo)
    assert (result.verdict, result.best.owner_id) == ("match", "alice")


def test_clean_output_refuses_gltf_with_a_reason(tmp_path: Path, settings: Settings, repo) -> None:
    target = tmp_path / "in.glb"
    target.write_bytes(b"glTF")
    with pytest.raises(EmbedError, match="--clean-output writes PLY or OBJ"):
        embed_file(target, ["alice"], tmp_path / "out.glb", clean_output=True,
                    settings=settings, repo=repo)  # fmt: skip


@pytest.mark.parametrize("target", [48.0, 70.0])
def test_a_new_asset_is_marked_at_the_snr_asked_for(
    model: Path, tmp_path: Path, settings: Settings, repo: Repository, target: float
) -> None:
    """The key's strength is calibrated for the asked SNR: a louder mark than the default (60 dB)
    must not silently come out at 60 dB."""
    [issue] = embed_file(model, ["alice"], tmp_path / "out" / "a.ply", target_snr_db=target,
                          settings=settings, repo=repo)  # fmt: skip
    assert target <= issue.snr_db < target + 2.0
