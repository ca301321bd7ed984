"""The robust profile's own choices: the cell statistic, the step calibration, the restore."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api, kernels, robust
from meshmark.core.canonical import ambiguous_sign_patterns
from meshmark.core.hashing import prf_bits
from meshmark.core.lattice import Lattice, cube_areas, sample_points
from meshmark.core.metrics import snr_db
from meshmark.testing.shapes import blob, box, rounded_box


@pytest.mark.slow
def test_calibration_spends_the_snr_budget():
    """The key's QIM step puts the calibration codeword at or above the target SNR, and close to
    it: budget left unused is mark strength given away. SNR(step) jumps where a cell's nearest
    coset changes, so single keys can settle a jump above; the median over fixed keys is tight
    (docs/DESIGN.md, "QIM and its calibration")."""
    gaps = []
    for mesh in (blob(4, seed=3), rounded_box(4), box(12)):
        analysis = api.analyze(mesh)
        for i in range(3):
            key = api.create_key(analysis, 32, secret=bytes([i + 1]) * 32, target_snr_db=55.0)
            probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
            gaps.append(snr_db(mesh.vertices, robust.mark(analysis, key, probe)) - 55.0)
    assert min(gaps) >= 0.0
    assert float(np.median(gaps)) < 0.2


def test_patches_oblique_to_the_radius_are_writable():
    """A box's faces meet the radius from its centre at every angle; reading each cell along its
    own patch normal leaves almost every well-filled cell writable (a radial statistic lost the
    oblique ones)."""
    mesh = box(16)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"s" * 32, target_snr_db=55.0)
    u = robust.stored_pose(key).coordinates(mesh.vertices)
    area = kernels.face_areas(u, mesh.faces) / 3.0  # each of a face's three samples
    _, W = cube_areas(sample_points(u, mesh.faces), np.repeat(area, 3), robust.lattice_of(key))
    threshold = key.params["min_cell_weight"] * key.params["reference_cell_area"]
    well_filled = int(np.count_nonzero(threshold <= W))
    kept = len(robust.reader_of(key).table_bits)
    assert kept >= 0.9 * well_filled


def test_every_cell_is_read_along_a_unit_normal_stored_in_the_key():
    analysis = api.analyze(blob(4, seed=5))
    key = api.create_key(analysis, 32, target_snr_db=55.0)
    reader = robust.reader_of(key)
    normals = reader.cells.normals
    assert normals.shape == (len(reader.table_bits), 3)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)


def test_a_costly_pose_restoration_is_skipped_and_the_copy_still_reads():
    """A model whose principal variances tie (a cube-like box) turns freely under the mark's tiny
    change of covariance: restoring its pose would cost more than the mark, so it is left."""
    mesh = box(14, size=(1.0, 1.0, 1.0))
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"r" * 32, target_snr_db=55.0)
    bits = prf_bits(b"o" * 32, "owner", 32)
    result = api.embed(analysis, key, bits, target_snr_db=55.0)
    assert result.snr_db >= 55.0
    read = api.extract(api.analyze(mesh.with_vertices(result.vertices)), key)
    assert np.array_equal(read.bits, bits)


def test_lattice_spacing_is_what_the_key_says():
    analysis = api.analyze(blob(4, seed=2))
    key = api.create_key(analysis, 32, target_snr_db=55.0)
    assert isinstance(robust.lattice_of(key), Lattice)
    assert robust.lattice_of(key).spacing == key.params["spacing"]


def test_detect_with_no_owner_to_score_returns_nothing():
    analysis = api.analyze(blob(4, seed=2))
    key = api.create_key(analysis, 32, secret=b"d" * 32, target_snr_db=55.0)
    assert api.detect(analysis, key, {}, n_candidates=1, stop_below=1e-6) == {}


def _reposed_blob_copy():
    """An asset of blob(5) (all three axis signs ambiguous), a copy marked for one owner, and that
    copy rotated, moved and rescaled (read in its own pose)."""
    from meshmark.testing import attacks

    mesh = blob(5)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"p" * 32)
    bits = prf_bits(b"o" * 32, "owner", 64)
    marked = mesh.with_vertices(api.embed(analysis, key, bits).vertices)
    return analysis, key, bits, attacks.random_rigid(marked, seed=5, scale=1.7)


def test_the_original_in_its_own_pose_is_read_once():
    """The unmarked original is also its own canonical pose and its own rescaling by 1: one
    reading, not eight (the correction still counts every hypothesis)."""
    analysis, key, _, _ = _reposed_blob_copy()
    assert len(ambiguous_sign_patterns(analysis.pose)) == 8
    reader = robust.reader_of(key)
    names = [name for name, *_ in robust.pose_hypotheses(analysis, key, reader)]
    assert names == ["in-place"]
    assert robust.pose_count(analysis) == 11


def test_a_reposed_copy_is_read_first_in_its_right_sign_pattern():
    """The pattern whose surface fills the key's cells is read first and names the owner; the
    hypotheses not read could not have named anyone (each, read, scores worse)."""
    _, key, bits, copy = _reposed_blob_copy()
    suspect = api.analyze(copy)
    reader = robust.reader_of(key)
    faces = copy.faces
    read = [name for name, *_ in robust.pose_hypotheses(suspect, key, reader)]
    every = {name: robust.read_pose(u, faces, key, reader, area, signs)
             for name, u, area, signs in robust.pose_hypotheses(suspect, key)}  # fmt: skip
    agreement = {name: np.mean(soft.bits == bits) for name, soft in every.items()}
    right = max(agreement, key=agreement.get)
    assert right.startswith("own") and agreement[right] == 1.0
    assert read[0] == right  # the stored pose puts the rotated copy outside the table: not read
    assert all(agreement[name] < 0.8 for name in every if name not in read)
    codeword = {"owner": bits}
    assert api.detect(suspect, key, codeword)["owner"].false_alarm_probability < 1e-12


def test_a_sign_pattern_read_in_place_equals_reading_the_flipped_copy():
    """read_pose(u, signs=s) flips the key's cells instead of the suspect: bitwise the same."""
    analysis, key, _, copy = _reposed_blob_copy()
    suspect = api.analyze(copy)
    reader = robust.reader_of(key)
    faces = copy.faces
    u, area = suspect.own_coordinates, suspect.own_sample_area
    for signs in ambiguous_sign_patterns(suspect.pose):
        flipped = robust.read_pose(u, faces, key, reader, area, signs)
        copied = robust.read_pose(u * signs, faces, key, reader, area)
        assert np.array_equal(flipped.z, copied.z)
        assert np.array_equal(flipped.carriers, copied.carriers)


def _ground_plane(lo: np.ndarray, hi: np.ndarray, height: float, n: int = 30):
    """A square grid (vertices, faces) spanning x and z of the box, at y = ``height``."""
    s = np.linspace(0.0, 1.0, n)
    gx, gz = np.meshgrid(s, s, indexing="ij")
    V = np.column_stack([lo[0] + gx.ravel() * (hi[0] - lo[0]), np.full(n * n, height),
                         lo[2] + gz.ravel() * (hi[2] - lo[2])])  # fmt: skip
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return V, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_poses_that_do_not_fill_the_keys_table_are_not_read() -> None:
    """A model the key was not made for fills none of its cells as the original did: no pose is
    read and every owner gets p = 1. A cropped copy, and a copy standing on a ground plane in a
    scene (more surface in the table's box, not less in its cells), still fill it and read."""
    from meshmark.core.mesh import Mesh
    from meshmark.testing import attacks

    _, key, bits, _ = _reposed_blob_copy()
    reader = robust.reader_of(key)
    other = api.analyze(rounded_box(5))
    assert list(robust.pose_hypotheses(other, key, reader)) == []
    assert api.detect(other, key, {"owner": bits})["owner"].false_alarm_probability == 1.0
    assert np.all(api.extract(other, key).erased)

    mesh = blob(5)
    marked = mesh.with_vertices(api.embed(api.analyze(mesh), key, bits).vertices)
    lo, hi = marked.vertices.min(axis=0), marked.vertices.max(axis=0)
    P, PF = _ground_plane(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), lo[1] + 0.1 * (hi[1] - lo[1]))
    scene = Mesh.from_arrays(np.vstack([marked.vertices, P]),
                             np.vstack([marked.faces, PF + len(marked.vertices)]))  # fmt: skip
    for copy in (attacks.crop(marked, 0.4), scene):
        suspect = api.analyze(copy)
        assert [name for name, *_ in robust.pose_hypotheses(suspect, key, reader)][:1] == [
            "in-place"
        ]
        assert api.detect(suspect, key, {"owner": bits})["owner"].false_alarm_probability < 1e-6
