"""Scan and verify of copies cut, moved or put in a scene, through registration to the asset's
sealed reference (issue 9): ingest seals a reference, the scan's second stage names the owner of a
cropped and re-posed copy, never an unrelated model's, and the report counts what the scan
counted; ``assets reindex`` rebuilds references; a damaged reference is skipped."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import delete, select, update

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.core.registration import Reference
from meshmark.core.robust import pose_count
from meshmark.core.robust.collusion import DEFAULT_COLLUDERS, hypothesis_factor
from meshmark.db.models import AssetReferenceRow
from meshmark.pipeline import scan
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file, load_asset_key
from meshmark.pipeline.errors import ReindexError
from meshmark.pipeline.reindex import reindex
from meshmark.pipeline.report import evidence
from meshmark.pipeline.scan import MATCH, NO_MATCH, scan_file, scan_file_in_context, verify_file
from meshmark.pipeline.shortlist import descriptor_index
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import shapes

OWNERS = ("alice", "bob", "carol")
NEIGHBOUR_OWNER = "dave"


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def reposed(mesh: Mesh, seed: int, scale: float = 2.7) -> Mesh:
    """A rotation, a uniform scale and a move of ten radii."""
    V = mesh.vertices
    c = V.mean(axis=0)
    r = float(np.max(np.linalg.norm(V - c, axis=1)))
    return mesh.with_vertices(scale * (V - c) @ _rotation(seed).T + c + 10 * r * scale)


def cut(mesh: Mesh, fraction: float, direction: tuple[float, float, float]) -> Mesh:
    """The part of ``mesh`` left after removing ``fraction`` of its vertices by a plane."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    h = mesh.vertices @ d
    keep = h >= np.quantile(h, fraction)
    faces = mesh.faces[keep[mesh.faces].all(axis=1)]
    used = np.unique(faces)
    remap = -np.ones(mesh.n_vertices, np.int64)
    remap[used] = np.arange(len(used))
    return Mesh.from_arrays(mesh.vertices[used], remap[faces])


def merged(*meshes: Mesh) -> Mesh:
    offsets = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
    return Mesh.from_arrays(
        np.vstack([m.vertices for m in meshes]),
        np.vstack([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
    )


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory):
    """Asset A (blob, three owners) and asset B (rounded box, one owner), both ingested."""
    root = tmp_path_factory.mktemp("registration")
    settings = load_settings(home=root / "home", environ={})
    repo = open_repository(settings, create=True)
    for owner in (*OWNERS, NEIGHBOUR_OWNER):
        repo.add_owner(owner)
    a_mesh, b_mesh = shapes.blob(5, seed=7), shapes.rounded_box(4)
    a_path, b_path = root / "models" / "a.ply", root / "models" / "b.ply"
    write_ply_mesh(a_path, a_mesh.vertices, a_mesh.faces)
    write_ply_mesh(b_path, b_mesh.vertices, b_mesh.faces)
    issued = embed_file(a_path, list(OWNERS), root / "out", settings=settings, repo=repo)
    b_issued = embed_file(b_path, [NEIGHBOUR_OWNER], root / "b.ply", settings=settings, repo=repo)
    b_copy = read_mesh(b_issued[0].output)
    copies = {r.owner_id: read_mesh(r.output) for r in issued}
    yield {
        "root": root, "settings": settings, "repo": repo, "a": issued[0].asset_id,
        "b": b_issued[0].asset_id, "a_path": a_path, "a_mesh": a_mesh, "b_mesh": b_mesh,
        "copies": {o: Mesh.from_arrays(d.positions, d.faces) for o, d in copies.items()},
        "b_copy": Mesh.from_arrays(b_copy.positions, b_copy.faces),
    }
    repo.close()


def _write(world, name: str, mesh: Mesh) -> Path:
    path = world["root"] / "suspects" / name
    write_ply_mesh(path, mesh.vertices, mesh.faces)
    return path


@pytest.fixture(scope="module")
def cropped_bob(world) -> Path:
    """Bob's copy of A, 30 % cut away, rotated, scaled 2.7x and moved."""
    return _write(world, "cropped.ply", reposed(cut(world["copies"]["bob"], 0.3, (1, 2, 0.5)), 3))


def test_ingest_seals_a_reference_of_the_original(world) -> None:
    repo = world["repo"]
    blob = repo.load_reference(world["a"])
    reference = Reference.from_bytes(blob)
    assert len(blob) <= 256 * 1024 and len(reference.keypoints) > 0
    with repo.database.read() as session:
        row = session.get(AssetReferenceRow, world["a"])
    assert reference.points.tobytes()[:64] not in row.ciphertext
    assert reference.descriptors.astype("<f2").tobytes()[:64] not in row.index_ciphertext
    assert repo.get_asset(world["a"]).source_path == str(world["a_path"].absolute())


def test_a_cropped_and_reposed_copy_names_its_owner_through_scan_and_verify(
    world, cropped_bob: Path
) -> None:
    settings, repo = world["settings"], world["repo"]
    result = scan_file(cropped_bob, settings=settings, repo=repo)
    assert result.verdict == MATCH
    best = result.best
    assert (best.asset_id, best.owner_id) == (world["a"], "bob") and best.alignment is not None
    assert best.score.false_alarm_probability <= 1e-6
    assert all(c.score.false_alarm_probability > 1e-2 for c in result.candidates[1:])
    assert result.tests > result.registration_tests > 0  # blind tests plus the hypotheses
    verified = verify_file(cropped_bob, world["a"], "bob", settings=settings, repo=repo)
    assert verified.verdict == MATCH and verified.alignment is not None
    other = verify_file(cropped_bob, world["a"], "alice", settings=settings, repo=repo)
    assert other.verdict == NO_MATCH


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_a_cropped_reposed_copy_of_a_symmetric_asset_names_its_owner(world, seed: int) -> None:
    """B (a rounded box) registers as well in each of its half-turns; every pose is read."""
    rng = np.random.default_rng(seed)
    suspect = reposed(cut(world["b_copy"], 0.3, tuple(rng.normal(size=3))), seed, 0.6)
    result = scan_file(_write(world, f"b-{seed}.ply", suspect), settings=world["settings"],
                       repo=world["repo"])
    assert result.verdict == MATCH
    assert (result.best.asset_id, result.best.owner_id) == (world["b"], NEIGHBOUR_OWNER)
    assert result.best.score.false_alarm_probability <= 1e-6


def test_the_cli_scan_names_the_owner_of_a_cropped_reposed_copy(world, cropped_bob: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(world["settings"].home)
    run = subprocess.run(
        [sys.executable, "-m", "meshmark.pipeline.cli", "scan", str(cropped_bob), "--json"],
        env=env, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["verdict"] == MATCH and out["best"]["owner_id"] == "bob"
    assert out["best"]["registered"] is True


def test_a_part_of_a_beside_unmarked_b_names_a_owner_never_b(world) -> None:
    settings, repo = world["settings"], world["repo"]
    part = cut(world["copies"]["carol"], 0.3, (0, 1, 1))
    b = world["b_mesh"]
    shift = np.ptp(part.vertices, axis=0).max() * 1.5
    scene = merged(part, b.with_vertices(b.vertices * 0.8 + [shift, 0, 0]))
    result = scan_file(_write(world, "scene.ply", reposed(scene, 8, 0.4)), settings=settings,
                       repo=repo)
    assert result.verdict == MATCH
    assert (result.best.asset_id, result.best.owner_id) == (world["a"], "carol")
    assert all(c.verdict != MATCH for c in result.candidates if c.asset_id == world["b"])


@pytest.mark.parametrize("name", ["foreign", "sphere", "unmarked-b"])
def test_an_unrelated_or_unmarked_model_is_never_matched(world, name: str) -> None:
    mesh = {
        "foreign": lambda: reposed(cut(shapes.blob(5, seed=41), 0.3, (1, 0, 0)), 5),
        "sphere": lambda: shapes.icosphere(5),
        "unmarked-b": lambda: reposed(cut(world["b_mesh"], 0.3, (0, 0, 1)), 6),
    }[name]()
    result = scan_file(_write(world, f"{name}.ply", mesh), settings=world["settings"],
                       repo=world["repo"])
    assert result.verdict == NO_MATCH
    assert all(c.score.false_alarm_probability > 1e-2 for c in result.candidates)


def test_the_report_corrects_for_the_same_count_as_the_scan(world, cropped_bob: Path) -> None:
    settings, repo = world["settings"], world["repo"]
    result, context = scan_file_in_context(cropped_bob, settings=settings, repo=repo)
    assert result.best.alignment is not None and context.n_tests == result.tests
    hypothesis = context.hypotheses[(result.best.asset_id, result.best.alignment)]
    assert hypothesis.analysis.mesh.n_vertices == context.mesh.n_vertices  # the report's cells
    reading, _ = evidence._read_candidate(result.best, context, repo)
    # the scan's count, over the winning hypothesis's share of the budget (core.robust.collusion)
    owners = repo.owners_of_assets([result.best.asset_id])[result.best.asset_id]
    k = len(result.best.score.colluders) + 1
    assert reading.hypotheses == hypothesis_factor(1, len(owners), DEFAULT_COLLUDERS, k)
    assert reading.tries == round(result.tests * reading.hypotheses)
    assert reading.null is not None
    assert reading.null.score == replace(result.best.score, colluders=())
    page = evidence.gather(result, context, mode="scan", settings=settings, repo=repo,
                           report_path=world["root"] / "r.html", signing_key_id="test")
    corrected = next(r for r in page.figures if r.label == "Corrected for")
    assert corrected.value.startswith(f"{result.tests} tries")
    assert not any("differs" in n for n in page.notes)


def test_the_blind_and_registered_readings_share_one_false_alarm_budget(
    world, cropped_bob: Path
) -> None:
    """Each blind test counts STAGES x the blind pairs x poses, each registered reading STAGES x
    the planned readings: the weights of every test the scan could run sum to at most 1, so the
    reported probability bounds the whole scan's, whichever stage named the owner."""
    settings, repo = world["settings"], world["repo"]
    result, context = scan_file_in_context(cropped_bob, settings=settings, repo=repo)
    assert result.best.alignment is not None and result.stages == scan.STAGES > 1
    assert result.to_dict()["stages"] == scan.STAGES
    poses = pose_count(context.analyses["robust"])
    blind_tests = result.pairs_tested * poses
    assert context.blind_candidates == result.pairs_tested * scan.STAGES
    weights = (blind_tests / (context.blind_candidates * poses)
               + result.registration_tests / result.tests)  # fmt: skip
    assert weights <= 1.0
    # a blind candidate's figure is the detector's at the blind share of the budget
    key = load_asset_key(repo, world["a"])
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in OWNERS}
    alone = api.detect(context.analyses["robust"], key, codewords, n_candidates=result.pairs_tested)
    shared = api.detect(context.analyses["robust"], key, codewords,
                        n_candidates=context.blind_candidates)  # fmt: skip
    blind = {c.owner_id: c for c in result.candidates
             if c.alignment is None and c.asset_id == world["a"]}  # fmt: skip
    assert blind
    for owner, candidate in blind.items():
        assert candidate.score.log10_false_alarm == pytest.approx(
            shared[owner].log10_false_alarm)  # fmt: skip
        assert shared[owner].log10_false_alarm >= alone[owner].log10_false_alarm


def test_a_registry_without_references_gives_the_blind_search_the_whole_budget(
    tmp_path: Path,
) -> None:
    settings = load_settings(home=tmp_path / "home", environ={})
    repo = open_repository(settings, create=True)
    try:
        assert scan.stages_for(repo) == 1
    finally:
        repo.close()


def test_a_damaged_reference_is_skipped_with_a_reason_and_the_scan_goes_on(
    world, cropped_bob: Path, caplog: pytest.LogCaptureFixture
) -> None:
    repo, a = world["repo"], world["a"]
    with repo.database.read() as session:
        saved = session.get(AssetReferenceRow, a).ciphertext
    try:
        with repo.database.write() as session:
            session.execute(update(AssetReferenceRow).where(AssetReferenceRow.asset_id == a)
                            .values(ciphertext=saved[:-1] + bytes([saved[-1] ^ 1])))
        with caplog.at_level(logging.WARNING):
            result = scan_file(cropped_bob, settings=world["settings"], repo=repo)
        assert a in result.skipped_assets and result.verdict == NO_MATCH
        assert f"to asset {a}" in caplog.text and "cannot decrypt the reference" in caplog.text
    finally:
        with repo.database.write() as session:
            session.execute(update(AssetReferenceRow).where(AssetReferenceRow.asset_id == a)
                            .values(ciphertext=saved))


def test_reindex_rebuilds_the_same_reference_and_says_why_it_cannot(world) -> None:
    settings, repo, a = world["settings"], world["repo"], world["a"]
    before = repo.load_reference(a)
    with repo.database.write() as session:
        session.execute(delete(AssetReferenceRow).where(AssetReferenceRow.asset_id == a))
    assert [r.asset_id for r in reindex(repo, [], settings=settings)] == [a]  # the one missing
    assert repo.load_reference(a) == before
    assert reindex(repo, [a], settings=settings)[0].error is None  # idempotent
    assert repo.load_reference(a) == before

    moved = world["root"] / "moved.ply"
    shutil.move(world["a_path"], moved)
    try:
        (failed,) = reindex(repo, [a], settings=settings)
        assert "is no longer at" in failed.error and "--path" in failed.error
        wrong = _write(world, "wrong.ply", shapes.box(5))
        assert "is not the file" in reindex(repo, [a], settings=settings, path=wrong)[0].error
        with pytest.raises(ReindexError, match="no asset was registered from this file"):
            reindex(repo, [], settings=settings, path=wrong)
        (done,) = reindex(repo, [], settings=settings, path=moved)
        assert done.error is None and repo.load_reference(a) == before
    finally:
        shutil.move(moved, world["a_path"])


def test_the_cli_reindex_fails_in_one_line_for_a_missing_original(world, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(world["settings"].home)
    gone = tmp_path / "gone.ply"
    write_ply_mesh(gone, world["b_mesh"].vertices, world["b_mesh"].faces)
    run = subprocess.run(
        [sys.executable, "-m", "meshmark.pipeline.cli", "assets", "reindex", world["a"],
         "--path", str(gone)],
        env=env, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1 and "is not the file" in run.stderr


def test_the_descriptor_index_grows_without_a_rebuild(world, tmp_path: Path) -> None:
    settings, repo = world["settings"], world["repo"]
    index = descriptor_index(repo)
    assets = set(index.ids)
    extra = tmp_path / "extra.ply"
    mesh = shapes.blob(4, seed=5)
    write_ply_mesh(extra, mesh.vertices, mesh.faces)
    (issued,) = embed_file(extra, ["alice"], tmp_path / "x.ply", settings=settings, repo=repo)
    grown = descriptor_index(repo)
    assert grown is index and set(grown.ids) == assets | {issued.asset_id}
    with repo.database.read() as session:
        count = len(list(session.scalars(select(AssetReferenceRow.asset_id))))
    assert len(grown.seen) == count


def test_an_unrelated_scene_at_the_sampling_cap_counts_every_planned_reading(world) -> None:
    """A foreign model on a ground slab with boxes (sampled at the cap: the component fallback
    and the whitened search run) gives no match, and the correction counts ``MAX_ALIGNMENTS``
    readings per shortlisted (asset, owner) whatever was found or skipped."""
    from meshmark.core.registration import describe_suspect
    from meshmark.core.registration.sampling import MAX_DENSE
    from meshmark.pipeline import registered
    from meshmark.testing.leak_attacks import scene_around

    scene = scene_around(shapes.blob(5, seed=43), np.random.default_rng(2),
                         shapes.extruded_polygon())  # fmt: skip
    assert len(describe_suspect(scene).sample.points) >= MAX_DENSE  # the fallback's condition
    result = scan_file(_write(world, "foreign-scene.ply", reposed(scene, 9, 0.6)),
                       settings=world["settings"], repo=world["repo"])  # fmt: skip
    assert result.verdict == NO_MATCH
    assert all(c.score.false_alarm_probability > 1e-2 for c in result.candidates)
    assert result.registration_tests > 0
    assert result.registration_tests % registered.MAX_ALIGNMENTS == 0
    assert result.tests >= result.registration_tests


@pytest.mark.parametrize("shape", ["blob", "rounded_box"])
def test_a_stretched_copy_dominating_a_capped_scene_registers(shape: str) -> None:
    """A copy scaled along its axes beside three small boxes (the boxes push the sample to the
    cap; the copy keeps most of it): the component fallback's whitened view of the copy alone
    registers it, on every seed where the whole scene does not (why the fallback is not limited
    to components the cap starved)."""
    from meshmark.core.registration import build_reference, describe_suspect, register
    from meshmark.pipeline.registered import part_features
    from meshmark.testing.leak_attacks import make_leak

    original = {"blob": shapes.blob(5, seed=7), "rounded_box": shapes.rounded_box(4)}[shape]
    reference = build_reference(original)
    for seed in (0, 1, 2):
        copy = make_leak(original, "e", seed).mesh
        V = copy.vertices
        size = float(np.ptp(V, axis=0).max())
        boxes = [shapes.box(6, (0.12 * size, 0.1 * size, 0.08 * size)) for _ in range(3)]
        scene = merged(copy, *(b.with_vertices(b.vertices + V.max(axis=0) + 0.3 * size * (k + 1))
                               for k, b in enumerate(boxes)))  # fmt: skip
        features = describe_suspect(scene)
        if register(reference, features):
            continue
        assert any(register(reference, piece) for piece in part_features(scene, features)), seed
