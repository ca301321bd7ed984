"""Welding and MeshLab cleaning: the analysis mesh and its map back to the file's vertices."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.errors import DegenerateMeshError, InvalidMeshError
from meshmark.core.mesh import Mesh
from meshmark.plugins.cleaning import apply_displacement, weld_and_clean
from meshmark.testing.meshlab_metrics import hausdorff_distance

CUBE_CORNERS = np.array(
    [[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)], dtype=np.float64
)
CUBE_QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]


def split_cube() -> tuple[np.ndarray, np.ndarray]:
    """(24, 3) positions, (12, 3) faces: a cube whose six faces share no vertex (UV seams)."""
    positions, faces = [], []
    for quad in CUBE_QUADS:
        base = len(positions)
        positions.extend(CUBE_CORNERS[quad])
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(positions), np.array(faces, dtype=np.int64)


def test_split_cube_welds_to_8_vertices_with_a_consistent_vertex_map():
    P, F = split_cube()
    analysis = weld_and_clean(P, F)
    assert analysis.mesh.n_vertices == 8
    assert analysis.mesh.n_faces == 12
    assert analysis.vertex_map.shape == (24,) and analysis.vertex_map.dtype == np.int64
    np.testing.assert_array_equal(analysis.mesh.vertices[analysis.vertex_map], P)
    # every original triangle survives as an analysis triangle over the mapped vertices
    mapped = {tuple(sorted(f)) for f in analysis.vertex_map[F]}
    assert mapped == {tuple(sorted(f)) for f in analysis.mesh.faces}


def test_displacement_moves_all_seam_copies_together_so_seams_stay_closed():
    P, F = split_cube()
    analysis = weld_and_clean(P, F)
    rng = np.random.default_rng(1)
    moved = analysis.mesh.vertices + rng.normal(0, 0.01, analysis.mesh.vertices.shape)
    out = apply_displacement(P, analysis, moved)
    for k in range(8):
        copies = out[analysis.vertex_map == k]
        assert len(copies) == 3
        np.testing.assert_array_equal(copies, np.repeat(copies[:1], 3, axis=0))
        np.testing.assert_allclose(copies[0], moved[k])


def test_isolated_vertices_are_dropped_and_left_unchanged():
    P, F = split_cube()
    P = np.vstack([P, [[5.0, 5.0, 5.0]]])
    analysis = weld_and_clean(P, F)
    assert analysis.vertex_map[-1] == -1
    out = apply_displacement(P, analysis, analysis.mesh.vertices + 1.0)
    np.testing.assert_array_equal(out[-1], [5.0, 5.0, 5.0])
    np.testing.assert_allclose(out[:-1], P[:-1] + 1.0)


def test_zero_area_and_duplicate_faces_are_removed():
    P, F = split_cube()
    P = np.vstack([P, [[0.5, 0.0, 0.0]]])  # on the cube edge 0-4: a zero-area sliver
    F = np.vstack([F, [[0, 4, 24]], F[:2], [[1, 1, 2]]])
    analysis = weld_and_clean(P, F)
    assert analysis.mesh.n_faces == 12
    assert np.all(analysis.mesh.face_areas > 0)


def test_non_manifold_edge_is_repaired_to_at_most_two_faces_per_edge():
    P, F = split_cube()
    P = np.vstack([P, [[0.5, 0.5, 2.0]]])
    # a fin on the top edge (z = 1, x = 0): a third face on an edge of two cube faces
    top_edge = [i for i, p in enumerate(CUBE_CORNERS) if p[0] == 0 and p[2] == 1]
    F = np.vstack([F, [[top_edge[0], top_edge[1], 24]]])
    analysis = weld_and_clean(P, F)
    Fc = analysis.mesh.faces
    edges = np.sort(np.vstack([Fc[:, [0, 1]], Fc[:, [1, 2]], Fc[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2
    kept = analysis.vertex_map >= 0
    np.testing.assert_array_equal(analysis.mesh.vertices[analysis.vertex_map[kept]], P[kept])


def test_nan_positions_raise_invalid_mesh_error_with_the_reason():
    P, F = split_cube()
    P[3, 1] = np.nan
    with pytest.raises(InvalidMeshError, match="NaN"):
        weld_and_clean(P, F)


def test_bad_shapes_and_indices_raise_invalid_mesh_error():
    P, F = split_cube()
    with pytest.raises(InvalidMeshError):
        weld_and_clean(P[:, :2], F)
    with pytest.raises(InvalidMeshError, match="out of range"):
        weld_and_clean(P, F + 100)
    with pytest.raises(InvalidMeshError, match="no faces"):
        weld_and_clean(P, np.zeros((0, 3), dtype=np.int64))


def test_only_zero_area_faces_raise_degenerate_mesh_error():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    with pytest.raises(DegenerateMeshError):
        weld_and_clean(P, np.array([[0, 1, 2], [1, 2, 3]]))


def test_the_cleaned_mesh_is_the_welded_one():
    P, F = split_cube()
    mesh = weld_and_clean(P, F).mesh
    assert isinstance(mesh, Mesh) and mesh.n_vertices == 8


def test_hausdorff_is_zero_for_identical_meshes_and_tracks_a_shift():
    P, F = split_cube()
    cube = weld_and_clean(P, F).mesh
    same = hausdorff_distance(cube, cube)
    assert same["max"] == pytest.approx(0.0, abs=1e-12)
    shifted = cube.with_vertices(cube.vertices + [0.0, 0.0, 0.01])
    d = hausdorff_distance(cube, shifted)
    assert set(d) >= {"max", "mean", "rms"}
    assert d["max"] == pytest.approx(0.01, rel=1e-6)
    assert 0 < d["mean"] <= d["rms"] <= d["max"]


def _reference(positions: np.ndarray, faces: np.ndarray):
    """weld_and_clean as it was before its numpy fast path: np.unique, then every filter."""
    from meshmark.plugins import cleaning

    welded, weld_map = np.unique(positions, axis=0, return_inverse=True)
    weld_map = weld_map.reshape(-1).astype(np.int64)
    V, F, origin = cleaning._meshlab_clean(welded, weld_map[faces])
    of_welded = np.full(len(welded), -1, dtype=np.int64)
    first = np.unique(origin, return_index=True)
    of_welded[first[0]] = first[1]
    return V, F, of_welded[weld_map]


def _bowtie() -> tuple[np.ndarray, np.ndarray]:
    """Two closed tetrahedra sharing one vertex: edge-manifold, one non-manifold vertex."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                  [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float)  # fmt: skip
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    other = np.where(tet == 0, 0, tet + 3)
    return V, np.vstack([tet, other[:, ::-1]])


def _cases():
    from meshmark.testing import shapes

    rng = np.random.default_rng(3)
    blob = shapes.blob(4, seed=5)
    sphere = shapes.icosphere(3)
    split = split_cube()
    shuffled = rng.permutation(len(blob.vertices))
    V_shuffled = blob.vertices[shuffled]
    F_shuffled = np.argsort(shuffled)[blob.faces]
    open_F = sphere.faces[sphere.vertices[sphere.faces].mean(axis=1)[:, 2] < 0.5]
    used = np.unique(open_F)
    remap = np.full(len(sphere.vertices), -1)
    remap[used] = np.arange(len(used))
    cases = {
        "blob": (blob.vertices, blob.faces),
        "shuffled blob": (V_shuffled, F_shuffled),
        "box": (shapes.box(6).vertices, shapes.box(6).faces),
        "open sphere": (sphere.vertices[used], remap[open_F]),
        "split cube": split,
        "bowtie": _bowtie(),
        "isolated vertex": (np.vstack([sphere.vertices, [[5.0, 5, 5]]]), sphere.faces),
        "duplicate face": (sphere.vertices, np.vstack([sphere.faces, sphere.faces[:1, ::-1]])),
        "zero-area face": (sphere.vertices, np.vstack([sphere.faces, [[0, 0, 1]]])),
        "non-manifold edge": (
            np.vstack([sphere.vertices, [[0.0, 0.0, 3.0]]]),
            np.vstack([sphere.faces, [[*sphere.faces[0, :2], len(sphere.vertices)]]]),
        ),
    }
    return cases


@pytest.mark.parametrize("name", list(_cases()))
def test_weld_and_clean_is_bitwise_what_the_filters_give(name):
    """The numpy fast path (skip pymeshlab when nothing needs repair) changes no bit."""
    positions, faces = _cases()[name]
    V, F, vertex_map = _reference(np.asarray(positions, float), np.asarray(faces))
    got = weld_and_clean(positions, faces)
    assert np.array_equal(got.mesh.vertices, V)
    assert np.array_equal(got.mesh.faces, F)
    assert np.array_equal(got.vertex_map, vertex_map)


@pytest.mark.parametrize("name", ["bowtie", "isolated vertex", "duplicate face",
                                  "zero-area face", "non-manifold edge"])  # fmt: skip
def test_meshes_needing_repair_are_not_taken_as_clean(name):
    from meshmark.plugins import cleaning

    positions, faces = _cases()[name]
    welded, weld_map = cleaning._weld(np.asarray(positions, float))
    assert not cleaning._needs_no_repair(welded, weld_map[np.asarray(faces)])


def test_clean_meshes_skip_the_filters():
    from meshmark.plugins import cleaning

    for name in ("blob", "shuffled blob", "box", "open sphere", "split cube"):
        positions, faces = _cases()[name]
        welded, weld_map = cleaning._weld(np.asarray(positions, float))
        assert cleaning._needs_no_repair(welded, weld_map[np.asarray(faces)]), name


@pytest.mark.parametrize("name", list(_cases()))
def test_the_manifold_test_does_not_depend_on_the_vertex_labels(name):
    """_edges_plain relabels the vertices in face order first: any labelling gives the same
    verdict (welded meshes come sorted by position, files in their own order)."""
    from meshmark.plugins import cleaning

    positions, faces = _cases()[name]
    welded, weld_map = cleaning._weld(np.asarray(positions, float))
    F = weld_map[np.asarray(faces)]
    expected = cleaning._needs_no_repair(welded, F)
    rng = np.random.default_rng(11)
    for _ in range(3):
        order = rng.permutation(len(welded))
        assert cleaning._needs_no_repair(welded[order], np.argsort(order)[F]) == expected


def _seamed(mesh: Mesh, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``mesh`` as a file holds it: every vertex of a random third of the faces duplicated
    (a UV seam), vertices shuffled."""
    rng = np.random.default_rng(seed)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces).copy()
    seam = rng.random(len(F)) < 1 / 3
    extra = np.unique(F[seam])
    copy_of = np.full(len(V), -1)
    copy_of[extra] = len(V) + np.arange(len(extra))
    F[seam] = copy_of[F[seam]]
    V = np.vstack([V, V[extra]])
    order = rng.permutation(len(V))
    return V[order], np.argsort(order)[F]


@pytest.mark.parametrize("seed", [0, 1])
def test_key_and_marked_positions_are_bitwise_those_of_the_filters(seed):
    """Through the whole embed chain (analyse, key with its calibration, embed, carry-back), the
    fast cleaning gives the key and the marked file positions the filters' cleaning gives."""
    from meshmark.core import api
    from meshmark.plugins.cleaning import AnalysisMesh
    from meshmark.testing import shapes

    mesh = (shapes.blob(5, seed=7 + seed), shapes.rounded_box(5))[seed]
    positions, faces = _seamed(mesh, seed)
    V, F, vertex_map = _reference(positions, faces)
    outputs = []
    for cleaned in (weld_and_clean(positions, faces),
                    AnalysisMesh(Mesh.from_arrays(V, F), vertex_map)):  # fmt: skip
        analysis = api.analyze(cleaned.mesh)
        key = api.create_key(analysis, 64, secret=bytes(range(32)), target_snr_db=50.0)
        bits = np.arange(64) % 3 == 0
        marked = api.embed(analysis, key, bits, target_snr_db=50.0).vertices
        outputs.append((key.to_bytes(), apply_displacement(positions, cleaned, marked)))
    assert outputs[0][0] == outputs[1][0]
    assert np.array_equal(outputs[0][1], outputs[1][1])


def test_the_weld_is_numpy_unique_on_ties_duplicates_and_signed_zeros():
    """The weld sorts the first column and lexsorts only its runs of ties: the same distinct
    rows, order and map as ``np.unique(axis=0)`` where most rows tie (a grid), where rows repeat
    exactly, and where -0.0 meets 0.0."""
    from meshmark.plugins import cleaning

    rng = np.random.default_rng(11)
    grid = rng.integers(0, 4, size=(2000, 3)).astype(float)  # every row ties, many repeat
    fine = rng.normal(size=(3000, 3))
    signed = np.array([[0.0, 1.0, 2.0], [-0.0, 1.0, 2.0], [0.0, -0.0, 0.0], [-0.0, 0.0, -0.0]])
    for V in (grid, fine, np.vstack([fine, fine[::7]]), signed, np.vstack([grid, signed])):
        welded, weld_map = cleaning._weld(V)
        rows, inverse = np.unique(V, axis=0, return_inverse=True)
        assert np.array_equal(welded, rows)
        assert np.array_equal(weld_map, inverse.reshape(-1))
        # a run of equal rows is represented by its first in input order (a stable lexsort's),
        # to the sign of a zero
        order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
        first = np.unique(inverse.reshape(-1)[order], return_index=True)[1]
        assert np.array_equal(np.signbit(welded), np.signbit(V[order[first]]))
