"""The part of a suspect an alignment explains, in the original's frame: what a reader of the
key in the registered frame reads (a scene's other geometry would otherwise count against the
key's table, as a copy in a larger scene does)."""

from __future__ import annotations

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.core.registration.align import Alignment
from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import Reference

NEAR = 2.0  # reference voxels: a vertex this close to the reference's samples is explained


def registered_part(mesh: Mesh, reference: Reference, alignment: Alignment) -> Mesh | None:
    """``mesh`` mapped by ``alignment.matrix`` into the original's frame, keeping only the faces
    whose three vertices lie within ``NEAR`` voxels of the reference's surface samples (None if
    no face does)."""
    M = alignment.matrix
    V = mesh.vertices @ M[:3, :3].T + M[:3, 3]
    dist, _ = reference.tree.query(V, distance_upper_bound=NEAR * VOXEL * reference.radius)
    near = np.isfinite(dist)
    faces = mesh.faces[near[mesh.faces].all(axis=1)]
    if len(faces) == 0:
        return None
    used = np.unique(faces)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return Mesh.from_arrays(V[used], remap[faces])
