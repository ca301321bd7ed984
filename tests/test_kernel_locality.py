"""The face loops read a large mesh's vertices relabelled in the order its faces first use them
(kernels._local): the same values summed in the same face order, so the same results to the bit,
and only for faces that cannot change under the cache."""

from __future__ import annotations

import numpy as np

from meshmark.core import api, kernels
from meshmark.core.hashing import prf_bits
from meshmark.core.mesh import Mesh
from meshmark.testing.shapes import blob


def _welded_like(mesh: Mesh) -> Mesh:
    """``mesh`` with its vertices sorted by position, as the weld leaves them (faces far apart)."""
    order = np.lexsort(mesh.vertices.T[::-1])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return Mesh.from_arrays(mesh.vertices[order], rank[mesh.faces])


def test_relabelled_face_loops_give_the_same_key_and_copy_bitwise(monkeypatch):
    mesh = _welded_like(blob(6, seed=4))  # 40k vertices: above LOCAL_MIN_VERTICES
    assert mesh.n_vertices > kernels.LOCAL_MIN_VERTICES
    assert kernels._face_order(mesh.faces) is not None
    bits = prf_bits(b"o" * 32, "owner", 32)
    results = []
    for limit in (kernels.LOCAL_MIN_VERTICES, 10**12):  # relabelled, then not
        monkeypatch.setattr(kernels, "LOCAL_MIN_VERTICES", limit)
        analysis = api.analyze(mesh)
        key = api.create_key(analysis, 32, secret=b"l" * 32, target_snr_db=55.0)
        marked = api.embed(analysis, key, bits, target_snr_db=55.0).vertices
        read = api.extract(api.analyze(mesh.with_vertices(marked)), key)
        results.append((key.to_bytes(), marked.tobytes(), read.z.tobytes()))
    assert results[0] == results[1]


def test_faces_that_may_change_are_not_relabelled():
    faces = np.array(blob(3).faces)  # a writable copy
    assert kernels._face_order(faces) is None
