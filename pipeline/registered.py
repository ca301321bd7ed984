"""Reading a suspect registered to an asset's original: the plumbing around
:mod:`meshmark.core.registration` that the scan, verify and ingest share.

At ingest an asset gets a reference (:func:`reference_blobs`: the sealed reference and its
shortlist descriptors). At a scan the suspect is described once (:func:`describe`), registered
to each shortlisted asset's reference, and each alignment found gives one hypothesis: the
suspect's vertices moved into the original's frame, its faces far from the original's surface
dropped (the rest of a scene, which would only add noise to the key's cells), read in the key's
stored pose (``robust.detect(..., in_original_frame=True)``). Every hypothesis is one test in the
false-alarm correction; an asset where no alignment is found gives none.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from meshmark.core import robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.mesh import Mesh
from meshmark.pipeline.shortlist import index_blob

if TYPE_CHECKING:  # the registration stack (scipy.spatial) loads when a scan first needs it
    from meshmark.core import registration

log = logging.getLogger(__name__)

MAX_ALIGNMENTS = 3  # alignments read per shortlisted asset (each one test in the correction)
REGISTRATION_K = 3  # assets the partial-match shortlist may name per scan
NEAR_SPACINGS = 4.0  # a face is the original's if its centroid is this many sample spacings near


@dataclass(frozen=True)
class Hypothesis:
    """One alignment of the suspect to an asset's original, ready to read."""

    asset_id: str
    index: int  # which of the asset's alignments
    analysis: robust.RobustAnalysis  # of the suspect in the original's frame
    overlap: float
    rmse: float


def reference_blobs(mesh: Mesh, *, seed: int = 0) -> tuple[bytes, bytes]:
    """(reference, shortlist descriptors) of an original, as the registry seals them."""
    from meshmark.core import registration

    reference = registration.build_reference(mesh, seed=seed)
    return reference.to_bytes(), index_blob(reference.descriptors, seed=seed)


def describe(mesh: Mesh) -> registration.SuspectFeatures | None:
    """The suspect's keypoints and descriptors, once per scan; None (logged) when it has none
    that could be registered (a sphere): no registration candidate, not an error."""
    try:
        from meshmark.core import registration

        return registration.describe_suspect(mesh)
    except MeshmarkError as exc:
        log.info("no registration features on the suspect: %s", exc)
        return None


def transformed(matrix: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """``vertices`` (n, 3) moved by the 4x4 ``matrix`` (homogeneous, last row 0 0 0 1)."""
    M = np.asarray(matrix, np.float64)
    return np.asarray(vertices, np.float64) @ M[:3, :3].T + M[:3, 3]


def near_the_original(mesh: Mesh, points: np.ndarray) -> Mesh:
    """``mesh`` (already in the original's frame) keeping only the faces whose centroid lies
    within ``NEAR_SPACINGS`` sample spacings of the original's surface samples ``points``; every
    vertex is kept, so vertex indices still match the suspect's."""
    points = np.asarray(points, np.float64)
    if len(points) < 2 or mesh.n_faces == 0:
        return mesh
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points, k=2)[0][:, 1]))
    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    distance, _ = tree.query(centroids, k=1, distance_upper_bound=NEAR_SPACINGS * spacing)
    keep = np.isfinite(distance)
    if keep.all():
        return mesh
    return Mesh.from_arrays(mesh.vertices, mesh.faces[keep])


def hypotheses(
    asset_id: str,
    reference_bytes: bytes,
    suspect_mesh: Mesh,
    features: registration.SuspectFeatures,
) -> list[Hypothesis]:
    """The asset's alignments of the suspect, each as a mesh in the original's frame analysed
    for reading. A reference this version cannot read raises MeshmarkError (the caller skips
    the asset); an alignment whose moved suspect cannot be analysed is dropped (logged)."""
    from meshmark.core import registration

    reference = registration.Reference.from_bytes(reference_bytes)
    out: list[Hypothesis] = []
    alignments = registration.register(reference, features, max_alignments=MAX_ALIGNMENTS)
    for i, alignment in enumerate(alignments[:MAX_ALIGNMENTS]):
        moved = Mesh.from_arrays(transformed(alignment.matrix, suspect_mesh.vertices),
                                 suspect_mesh.faces)  # fmt: skip
        moved = near_the_original(moved, reference.points)
        try:
            analysis = robust.analyze(moved)
        except MeshmarkError as exc:
            log.info("alignment %d of asset %s left nothing to read: %s", i, asset_id, exc)
            continue
        out.append(Hypothesis(asset_id, i, analysis, float(alignment.overlap),
                              float(alignment.rmse)))  # fmt: skip
    return out
