"""The part of a suspect an alignment explains, in the original's frame: what a reader of the
key in the registered frame reads (a scene's other geometry would otherwise count against the
key's table, as a copy in a larger scene does)."""

from __future__ import annotations

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.core.registration.align import Alignment
from meshmark.core.registration.reference import Reference

NEAR = 2.0  # a vertex this many reference spacings from the reference's samples is explained


def explained_faces(
    mesh: Mesh, reference: Reference, matrix: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices mapped by the 4x4 ``matrix`` into the original's frame, (m,) bool: the faces
    whose three vertices lie within ``NEAR`` spacings of the reference's surface samples)."""
    M = np.asarray(matrix, np.float64)
    V = np.asarray(mesh.vertices, np.float64) @ M[:3, :3].T + M[:3, 3]
    dist, _ = reference.tree.query(V, distance_upper_bound=NEAR * reference.spacing)
    near = np.isfinite(dist)
    return V, near[mesh.faces].all(axis=1)


def registered_part(
    mesh: Mesh, reference: Reference, alignment: Alignment, *, keep_vertices: bool = False
) -> Mesh | None:
    """``mesh`` mapped by ``alignment.matrix`` into the original's frame, keeping only the faces
    the reference explains (:func:`explained_faces`); None if no face is. ``keep_vertices``:
    every vertex stays (unreferenced ones weigh nothing in a reading), so vertex indices still
    match ``mesh``'s (a report colours the suspect's vertices by the cells read)."""
    V, keep = explained_faces(mesh, reference, alignment.matrix)
    faces = mesh.faces[keep]
    if len(faces) == 0:
        return None
    if keep_vertices:
        return Mesh.from_arrays(V, faces)
    used = np.unique(faces)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return Mesh.from_arrays(V[used], remap[faces])
