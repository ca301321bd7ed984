"""The finer quadrature for coarse suspects (meshmark.core.quadrature)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from meshmark.core import api, kernels, quadrature, robust
from meshmark.core.hashing import prf_bits
from meshmark.testing import attacks
from meshmark.testing.shapes import _split, blob, icosphere, rounded_box


@pytest.mark.parametrize("levels", [1, 2])
def test_a_refinement_splits_faces_as_the_icosphere_does(levels: int) -> None:
    mesh = icosphere(2)
    V, F = mesh.vertices, mesh.faces
    for _ in range(levels):
        V, F = _split(V, F)
    split = quadrature.refinement(mesh.faces, len(mesh.vertices), levels)
    assert np.array_equal(split.faces, F)
    assert np.array_equal(split.apply(mesh.vertices), V)


def test_a_refinement_leaves_the_surface_where_it_was() -> None:
    """Same area, and every new vertex on a face of the original (a midpoint of its edge)."""
    mesh = blob(3, seed=4)
    split = quadrature.refinement(mesh.faces, len(mesh.vertices), 2)
    V = split.apply(mesh.vertices)
    before = kernels.face_areas(mesh.vertices, np.ascontiguousarray(mesh.faces)).sum()
    after = kernels.face_areas(V, split.faces).sum()
    assert after == pytest.approx(before, rel=1e-12)
    assert len(split.faces) == 16 * len(mesh.faces)


@pytest.mark.parametrize(
    ("ratio", "levels"),
    [(1.0, 0), (1.49, 0), (1.83, 1), (3.16, 2), (5.9, 2), (6.1, 3), (100.0, 3), (0.5, 0)],
)
def test_the_suspect_is_split_until_its_faces_are_near_the_originals(ratio, levels) -> None:
    assert quadrature.levels_for(ratio * 0.01, 0.01) == levels
    assert quadrature.levels_for(0.05, 0.0) == 0  # a key that did not record it


def test_a_coarse_copy_is_read_on_split_faces_and_a_fine_one_as_it_is() -> None:
    mesh = blob(5, seed=2)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"q" * 32)
    assert key.params["sample_scale"] == pytest.approx(analysis.sample_scale)
    unrecorded = dataclasses.replace(  # as keys issued before the record (schema 1)
        key, params={k: v for k, v in key.params.items() if k not in ("sample_scale", "schema")}
    )
    bits = prf_bits(b"o" * 32, "owner", 64)
    marked = mesh.with_vertices(api.embed(analysis, key, bits).vertices)

    fine = api.analyze(marked)
    assert robust.refinement_levels(fine, key) == 0
    for (_, a), (_, b) in zip(robust.extract_all(fine, key), robust.extract_all(fine, unrecorded),
                              strict=True):  # fmt: skip
        assert np.array_equal(a.z, b.z)

    coarse = api.analyze(attacks.simplify(marked, 0.7))
    assert robust.refinement_levels(coarse, key) == 1
    assert robust.refinement_levels(coarse, unrecorded) == 0
    split = dict(robust.extract_all(coarse, key))["in-place"]
    as_is = dict(robust.extract_all(coarse, unrecorded))["in-place"]
    assert not np.array_equal(split.z, as_is.z)
    assert np.array_equal(split.bits, bits)


def test_a_coarse_copy_fills_its_table_as_measured_on_the_faces_it_is_read_on(monkeypatch) -> None:
    """A rounded box simplified 90 % keeps few vertices on its flat faces: weighed at those
    vertices its area misses cells its large faces cross (about 0.89-0.93 of the original's
    fill), measured on the split faces it is read on it fills the table as the original did
    (0.99 or more: bench/robustness/WANG_MISSES.md). With the gate raised to 0.97 the vertex
    measure would refuse the in-place pose; the split one keeps it, and it names the owner."""
    from meshmark.core.robust import poses
    from meshmark.core.robust.analysis import c_order
    from meshmark.core.robust.key import fill_record

    mesh = rounded_box()
    analysis = api.analyze(mesh)
    # a QIM key: its copy simplifies to one whose vertex measure falls short (0.90 of the record;
    # the antipodal default's copy of this box to one that does not, 1.04, and is named as well)
    key = api.create_key(analysis, 64, secret=b"r" * 32, params={"modulation": "qim"})
    bits = prf_bits(b"o" * 32, "owner", 64)
    marked = mesh.with_vertices(api.embed(analysis, key, bits).vertices)
    coarse = api.analyze(attacks.simplify(marked, 0.9))
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(coarse.mesh.vertices)
    area, _ = poses.filled(u, c_order(coarse.mesh.faces), reader.cells)
    record = fill_record(key)
    assert record is not None and area < 0.97 * record[0]  # the vertex measure falls short
    monkeypatch.setattr(poses, "FILL_GATE", 0.97)
    names = [name for name, *_ in robust.pose_hypotheses(coarse, key, reader)]
    assert names[:1] == ["in-place"]
    score = api.detect(coarse, key, {"owner": bits})["owner"]
    assert score.false_alarm_probability < 1e-6


def test_a_coarse_copy_is_read_if_its_own_vertices_fill_the_table(monkeypatch) -> None:
    """Split faces are chords: where a 1024-bit key's cells are about as small as a simplified
    copy's faces they leave a curved surface's cells, and the split measure of the correct pose
    falls short (dragon and horse 70-90 %: 0.80-0.88 of the record, bench/paper/FILL_GATE.md)
    while the copy's own vertices, which simplification keeps on the surface, still fill it. A
    blob simplified 90 % under a 1024-bit key (about a vertex per 4 cells) fills its table 0.98
    on split faces and 1.2 on its vertices: with the gate raised to 0.99 the split measure alone
    refused every pose (every bit erased); either measure passing, the owner is named."""
    from meshmark.core.robust import poses
    from meshmark.core.robust.analysis import c_order
    from meshmark.core.robust.key import fill_record

    mesh = blob(5, seed=2)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 1024, secret=b"f" * 32)
    bits = prf_bits(b"o" * 32, "owner", 1024)
    marked = mesh.with_vertices(api.embed(analysis, key, bits).vertices)
    coarse = api.analyze(attacks.simplify(marked, 0.9))
    reader = robust.reader_of(key)
    record = fill_record(key)
    assert record is not None
    levels = robust.refinement_levels(coarse, key)
    assert levels > 0
    u = robust.stored_pose(key).coordinates(coarse.mesh.vertices)
    split = coarse.refined(levels)
    on_split = poses.filled(split.apply(u), split.faces, reader.cells)
    on_vertices = poses.filled(u, c_order(coarse.mesh.faces), reader.cells)
    monkeypatch.setattr(poses, "FILL_GATE", 0.99)
    assert on_split[0] < 0.99 * record[0] and on_split[1] < 0.99 * record[1]
    assert on_vertices[0] >= 0.99 * record[0]
    names = [name for name, *_ in robust.pose_hypotheses(coarse, key, reader)]
    assert names[:1] == ["in-place"]
    score = api.detect(coarse, key, {"owner": bits})["owner"]
    assert score.false_alarm_probability < 1e-6
