"""Work the key and the registration reference no longer repeat, each against the computation it
replaces, to the bit: the own pose's coordinates and areas reused by the cell table, vertex areas
from the sample weights, one-pass bounds and sample selection, the solid's moments over the
relabelled vertices (bench/speed/RESULTS.md, "The key's and the reference's repeated passes")."""

from __future__ import annotations

import numpy as np

from meshmark.core import api, kernels
from meshmark.core.mesh import Mesh
from meshmark.core.registration import sampling
from meshmark.core.robust import key as robust_key
from meshmark.core.robust.analysis import c_order, sample_area
from meshmark.testing.shapes import blob, rounded_box


def _welded_like(mesh: Mesh) -> Mesh:
    """``mesh`` with its vertices sorted by position, as the weld leaves them (faces far apart)."""
    order = np.lexsort(mesh.vertices.T[::-1])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return Mesh.from_arrays(mesh.vertices[order], rank[mesh.faces])


def test_the_cell_table_on_the_own_pose_is_the_table_of_the_stored_pose(monkeypatch):
    mesh = _welded_like(blob(5, seed=3))
    keys = []
    for reuse in (True, False):
        if not reuse:  # the path a key whose pose is not the analysis's own takes
            monkeypatch.setattr(robust_key, "_same_pose", lambda a, b: False)
        analysis = api.analyze(mesh)
        keys.append(api.create_key(analysis, 32, secret=b"t" * 32, target_snr_db=55.0).to_bytes())
    assert keys[0] == keys[1]


def test_vertex_sums_of_the_thirds_are_the_vertex_areas():
    mesh = rounded_box(4)
    u = np.ascontiguousarray(mesh.vertices * np.array([1.0, 3.0, 0.7]))
    faces = c_order(mesh.faces)
    areas = kernels.face_areas(u, faces)
    expected = kernels.vertex_areas(faces, areas, len(u))
    assert kernels.vertex_sums(faces, sample_area(u, faces), len(u)).tobytes() == expected.tobytes()


def test_bounds_are_numpys():
    u = np.random.default_rng(1).normal(size=(1000, 3)) * [1.0, 10.0, 1e-3]
    low, high = kernels._bounds(u)
    assert np.array_equal(low, u.min(axis=0)) and np.array_equal(high, u.max(axis=0))


def test_restricted_layout_selects_as_numpy():
    rng = np.random.default_rng(2)
    n, cells = 5000, 40
    layout = kernels.SampleLayout(np.sort(rng.choice(30000, n, replace=False)).astype(np.int32),
                                  rng.integers(0, cells, n).astype(np.int32),
                                  rng.uniform(size=n))  # fmt: skip
    kept = np.where(rng.uniform(size=cells) < 0.6, 0, -1)
    kept[kept == 0] = np.arange(int(np.count_nonzero(kept == 0)))
    got = kernels.restricted_layout(layout, kept)
    where = kept[layout.cell]
    counts = where >= 0
    assert np.array_equal(got.sample, layout.sample[counts]) and got.sample.dtype == np.int32
    assert np.array_equal(got.cell, where[counts]) and got.cell.dtype == np.int32
    assert got.weight.tobytes() == layout.weight[counts].tobytes()


def test_volume_moments_over_relabelled_vertices_are_the_same(monkeypatch):
    mesh = _welded_like(blob(6, seed=4))  # above LOCAL_MIN_VERTICES
    assert mesh.n_vertices > kernels.LOCAL_MIN_VERTICES
    results = []
    for limit in (kernels.LOCAL_MIN_VERTICES, 10**12):  # relabelled, then not
        monkeypatch.setattr(kernels, "LOCAL_MIN_VERTICES", limit)
        volume, centre, C = sampling.volume_moments(mesh)
        results.append((volume, centre.tobytes(), C.tobytes()))
    assert results[0] == results[1]
