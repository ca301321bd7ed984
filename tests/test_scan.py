"""Specification of the scan and verify use cases (meshmark.pipeline.scan), in-process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import IssueResult, embed_file
from meshmark.pipeline.scan import MATCH, NO_MATCH, scan_file, verify_file
from meshmark.plugins.formats import read_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob", "carol")
CANDIDATE_FIELDS = {
    "asset_id", "owner_id", "bits_total", "bits_agree", "erasures", "bit_accuracy",
    "false_alarm_probability", "verdict",
}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, blob_mesh: Mesh):
    """One registry, one 10k-vertex asset, one marked copy per owner (built once: keys cost)."""
    from meshmark.plugins.formats import write_ply_mesh

    root = tmp_path_factory.mktemp("scan")
    settings = load_settings(home=root / "home", environ={})
    repository = open_repository(settings, create=True)
    for owner in OWNERS:
        repository.add_owner(owner)
    model = root / "models" / "blob.ply"
    write_ply_mesh(model, blob_mesh.vertices, blob_mesh.faces)
    results = embed_file(model, list(OWNERS), root / "out", settings=settings, repo=repository)
    yield settings, repository, model, {r.owner_id: r for r in results}
    repository.close()


@pytest.fixture
def settings(world) -> Settings:
    return world[0]


@pytest.fixture
def repo(world) -> Repository:
    return world[1]


@pytest.fixture
def source(world) -> Path:
    return world[2]


@pytest.fixture
def issued(world) -> dict[str, IssueResult]:
    return world[3]


def leak(copy: Path, attack, path: Path, write_ply) -> Path:
    document = read_mesh(copy)
    return write_ply(path, attack(Mesh.from_arrays(document.positions, document.faces)))


def test_scan_of_an_exact_copy_names_its_owner(
    issued: dict[str, IssueResult], settings: Settings, repo: Repository
) -> None:
    result = scan_file(issued["bob"].output, settings=settings, repo=repo)
    assert result.verdict == MATCH
    assert (result.best.asset_id, result.best.owner_id) == (issued["bob"].asset_id, "bob")
    assert result.best.score.false_alarm_probability <= settings.match_threshold
    # every owner of the asset was a candidate; the others are not matched
    assert result.pairs_tested == len(OWNERS) and result.assets_tested == 1
    assert [c.verdict for c in result.candidates[1:]] == [NO_MATCH] * (len(OWNERS) - 1)
    document = result.to_dict()
    assert {"file", "verdict", "best", "candidates"} <= set(document)
    assert set(document["best"]) >= CANDIDATE_FIELDS
    logs = [c["log10_false_alarm"] for c in document["candidates"]]
    assert logs == sorted(logs)


@pytest.mark.parametrize(
    ("attack_name", "attack"),
    [
        ("noise 0.1 %", lambda m: attacks.add_noise(m, 0.001)),
        ("20 % simplification", lambda m: attacks.simplify(m, 0.2)),
        ("10 % crop", lambda m: attacks.crop(m, 0.1)),
        ("rigid motion and reordering",
         lambda m: attacks.shuffle_order(attacks.random_rigid(m, seed=3, scale=2.5))),
    ],
)
def test_scan_names_owner_after_attack(
    attack_name: str, attack, issued, tmp_path: Path, write_ply, settings, repo
) -> None:
    suspect = leak(issued["carol"].output, attack, tmp_path / "leak.ply", write_ply)
    result = scan_file(suspect, settings=settings, repo=repo)
    assert result.verdict == MATCH, attack_name
    assert result.best.owner_id == "carol"


def test_scan_names_owner_after_demo_attack_noise_and_30_percent_simplification(
    issued, tmp_path: Path, write_ply, settings, repo
) -> None:
    suspect = leak(
        issued["alice"].output,
        lambda m: attacks.simplify(attacks.add_noise(m, 0.003), 0.3),
        tmp_path / "leak.ply",
        write_ply,
    )
    result = scan_file(suspect, settings=settings, repo=repo)
    assert result.verdict == MATCH and result.best.owner_id == "alice"


def test_scan_of_unmarked_model_is_no_match_and_audited(
    issued, tmp_path: Path, write_ply, settings: Settings, repo: Repository
) -> None:
    suspect = write_ply(tmp_path / "other.ply", blob(seed=11))
    result = scan_file(suspect, settings=settings, repo=repo)
    assert result.verdict == NO_MATCH
    assert all(c.verdict == NO_MATCH for c in result.candidates)
    [audit] = repo.recent_scans(1)
    assert (audit.file_name, audit.verdict) == (str(suspect), NO_MATCH)


def test_scan_of_the_unmarked_source_is_no_match(
    issued, source: Path, settings: Settings, repo: Repository
) -> None:
    result = scan_file(source, settings=settings, repo=repo)
    assert result.verdict == NO_MATCH
    assert result.best is not None and result.best.asset_id == issued["alice"].asset_id


def test_scan_with_an_empty_registry_is_no_match(blob_ply: Path, meshmark_home: Path) -> None:
    settings = load_settings(home=meshmark_home, environ={})
    repo = open_repository(settings, create=True)
    try:
        result = scan_file(blob_ply, settings=settings, repo=repo)
    finally:
        repo.close()
    assert (result.verdict, result.best, result.pairs_tested) == (NO_MATCH, None, 0)
    assert result.to_dict()["best"] is None


def test_verify_reports_one_pair_whatever_the_verdict(
    issued, settings: Settings, repo: Repository
) -> None:
    asset_id = issued["alice"].asset_id
    right = verify_file(issued["alice"].output, asset_id, "alice", settings=settings, repo=repo)
    wrong = verify_file(issued["alice"].output, asset_id, "bob", settings=settings, repo=repo)
    assert right.verdict == MATCH and wrong.verdict == NO_MATCH
    assert set(wrong.to_dict()) >= CANDIDATE_FIELDS
    assert wrong.score.bits_total > 0


def test_verify_refuses_unknown_asset_or_owner(
    issued, settings: Settings, repo: Repository
) -> None:
    from meshmark.db.errors import RegistryError

    with pytest.raises(RegistryError, match="no asset"):
        verify_file(issued["alice"].output, "a-000000000000", "alice",
                    settings=settings, repo=repo)
    with pytest.raises(RegistryError, match="no owner"):
        verify_file(issued["alice"].output, issued["alice"].asset_id, "zed",
                    settings=settings, repo=repo)


def test_scan_corrects_for_every_candidate_tried(
    issued, source: Path, tmp_path: Path, settings: Settings, repo: Repository
) -> None:
    """Adding owners to the asset raises every reported probability by the same factor.

    Last in the module: it issues one more copy of the shared asset."""
    before = scan_file(issued["bob"].output, settings=settings, repo=repo)
    repo.add_owner("dave")
    embed_file(source, ["dave"], tmp_path / "dave.ply", settings=settings, repo=repo)
    after = scan_file(issued["bob"].output, settings=settings, repo=repo)
    assert after.pairs_tested == before.pairs_tested + 1
    shift = after.best.score.log10_false_alarm - before.best.score.log10_false_alarm
    if before.best.score.log10_false_alarm < -1:  # not capped at 1
        assert shift == pytest.approx(np.log10(4 / 3), abs=1e-9)
