"""The new asset's key and registration reference built beside each other (two threads) are the
bytes of each built alone, and a one-core process builds the reference in its own thread."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from meshmark.core import api
from meshmark.core.mesh import Mesh
from meshmark.pipeline import embed as embed_module
from meshmark.testing.shapes import blob


def _welded_like(seed: int) -> Mesh:
    """A mesh above the face loops' relabelling size, vertices sorted by position as the weld
    leaves them (so both threads fill the relabelling caches)."""
    mesh = blob(6, seed=seed)
    order = np.lexsort(mesh.vertices.T[::-1])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return Mesh.from_arrays(mesh.vertices[order], rank[mesh.faces])


def _key_and_reference(mesh: Mesh, beside: bool) -> tuple[bytes, tuple[bytes, bytes] | None]:
    analysis = api.analyze(mesh)
    if beside:
        later = embed_module._beside(embed_module.reference_for, mesh, Path("m.ply"))
    key = api.create_key(analysis, 32, secret=b"o" * 32, target_snr_db=55.0)
    reference = later() if beside else embed_module.reference_for(mesh, Path("m.ply"))
    return key.to_bytes(), reference


def test_key_and_reference_beside_each_other_are_the_bytes_of_each_alone(monkeypatch):
    monkeypatch.setattr(embed_module.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    for seed in (1, 4):
        alone = _key_and_reference(_welded_like(seed), beside=False)
        together = _key_and_reference(_welded_like(seed), beside=True)  # fresh caches
        assert alone[1] is not None
        assert together == alone


def test_one_core_builds_the_reference_in_the_callers_thread(monkeypatch):
    monkeypatch.setattr(embed_module.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    seen = []
    later = embed_module._beside(lambda: seen.append(threading.get_ident()) or 7)
    assert seen == []  # not started until asked
    assert later() == 7 and seen == [threading.get_ident()]
