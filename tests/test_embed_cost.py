"""Session 12's repeated work removed from the embedding path (bench/speed/EMBED_COST_S12.md):
the weld's face order kept for the fused loops, and the per-vertex lattice table read for
relabelled vertices; both give the loops the same values, so the same bits."""

from __future__ import annotations

import numpy as np

from meshmark.core import kernels
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.testing.shapes import blob


def test_the_weld_keeps_its_face_order_for_the_loops(monkeypatch):
    """A mesh that needs no repair comes out with ``first_use`` of its faces already cached, the
    same arrays ``first_use`` gives, so no loop computes it again."""
    mesh = blob(3, seed=4)
    welded = weld_and_clean(np.asarray(mesh.vertices), np.asarray(mesh.faces)).mesh
    faces = welded.faces
    assert id(faces) in kernels._ORDERS
    calls = []
    monkeypatch.setattr(kernels, "first_use", lambda *a: calls.append(a) or None)
    (rank, k), local = kernels._face_order(faces)
    assert not calls  # the weld's, not computed again
    monkeypatch.undo()
    want_rank, want_k, want_local = kernels.first_use(kernels._ro(faces), int(faces.max()) + 1)
    assert k == want_k and np.array_equal(rank, want_rank) and np.array_equal(local, want_local)


def test_relabelled_vertices_read_the_vertex_table_and_get_the_same_moments(monkeypatch):
    """Above the table's size limit, vertices relabelled for the loops read the per-vertex
    lattice table (bitwise the moments without it)."""
    mesh = blob(3, seed=5)
    u = np.ascontiguousarray(mesh.vertices)
    faces = np.array(mesh.faces, np.int64)
    faces.setflags(write=False)  # a Mesh's: the face order is cached, the vertices relabelled
    monkeypatch.setattr(kernels, "LOCAL_MIN_VERTICES", 0)
    monkeypatch.setattr(kernels, "VERTEX_TABLE_LIMIT", 0)
    M = np.eye(3) / 0.3
    off = np.full(3, 0.25)
    cubes = np.unique(np.floor(u @ M + off).astype(np.int64), axis=0)
    table = np.sort(((cubes[:, 0] + (1 << 20)) << 42) | ((cubes[:, 1] + (1 << 20)) << 21)
                    | (cubes[:, 2] + (1 << 20)))  # fmt: skip
    index = kernels.cell_index(table)
    centres = np.zeros((len(table), 3))
    area = kernels.face_areas(u, faces) / 3.0
    tables = []
    real = kernels._vertex_lattice

    def counted(*a):
        tables.append(1)
        return real(*a)

    monkeypatch.setattr(kernels, "_vertex_lattice", counted)
    acc, _ = kernels.cell_moments(u, faces, area, M, off, index, centres)
    pair = kernels.cell_moments_pair(u, 1.001 * u, faces, area, M, off, index, centres)
    assert len(tables) == 2  # both read the table
    monkeypatch.setattr(kernels, "_vertex_table", lambda *a, **k: None)
    plain, _ = kernels.cell_moments(u, faces, area, M, off, index, centres)
    plain_pair = kernels.cell_moments_pair(u, 1.001 * u, faces, area, M, off, index, centres)
    assert np.array_equal(acc, plain)
    assert all(np.array_equal(a, b) for a, b in zip(pair, plain_pair, strict=True))
