"""A suspect's features, computed once per scan whatever the number of references tried.

The suspect's scale relative to an asset is unknown, and the asset may be only part of it (a
scene) or only part of the asset may be there (a crop). So it is described in several views,
each at the size of one part: the whole suspect and each of its largest connected components (a
model merged into a scene is usually a component of its own). A part that is a crop of the
asset is smaller than the asset: the reference is described at several sizes for that
(:data:`meshmark.core.registration.reference.LADDER`). One more view, whitened, serves copies
stretched along axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from meshmark.core.errors import DegenerateMeshError
from meshmark.core.mesh import Mesh
from meshmark.core.registration import features
from meshmark.core.registration.reference import DENSITY, whitening_of
from meshmark.core.registration.sampling import (
    MAX_DENSE,
    Sample,
    area_sample,
    face_areas,
    rms_radius,
)

MAX_PARTS = 3  # connected components described besides the whole suspect
MIN_PART = 0.02  # of the suspect's sampled area, for a component to be described
SUSPECT_KEYPOINTS = 600  # most keypoints per view
PILOT = 2000


@dataclass(frozen=True, eq=False)
class SuspectFeatures:
    """The suspect's dense sample (``sample``: points, normals, component) and its ``views``:
    each a :class:`features.View` at the size (RMS radius) of one part. ``affine``: the
    whitened view (None for a flat suspect) and its map ``whitening`` (3, 3) and ``centre``
    (3,): ``whitening @ (x - centre)``."""

    sample: Sample
    views: tuple[features.View, ...]
    affine: features.View | None
    whitening: np.ndarray
    centre: np.ndarray

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree of the dense sample (the refinement's target)."""
        return cKDTree(self.sample.points)

    @property
    def keypoints(self) -> np.ndarray:
        """(k, 3) every view's keypoints (for a descriptor index: ``descriptors`` row by row)."""
        return np.concatenate([v.keypoints for v in self.views] + [np.zeros((0, 3))])

    @property
    def descriptors(self) -> np.ndarray:
        """(k, DIM) float32 every view's descriptors, in ``keypoints``' order."""
        return np.concatenate([v.descriptors for v in self.views]).astype(np.float32)


def face_components(mesh: Mesh) -> np.ndarray:
    """(m,) the connected component of every face (by shared vertices)."""
    _, label = connected_components(mesh.adjacency, directed=False)
    return label[mesh.faces[:, 0]].astype(np.int64)


def describe_suspect(mesh: Mesh) -> SuspectFeatures:
    """Sample the suspect once (dense enough for its smallest view) and describe every view."""
    areas = face_areas(mesh)
    area = float(areas.sum())
    if not area > 0:
        raise DegenerateMeshError("every face has zero area")
    comp = face_components(mesh)
    pilot = area_sample(mesh, PILOT, 1, comp, areas)
    parts = [np.ones(PILOT, bool)]
    labels, counts = np.unique(pilot.component, return_counts=True)
    if len(labels) > 1:
        for label in labels[np.argsort(-counts)][:MAX_PARTS]:
            if counts[labels == label][0] >= MIN_PART * PILOT:
                parts.append(pilot.component == label)
    radii = [rms_radius(pilot.points[p])[1] for p in parts]
    smallest = min((r for r in radii if r > 0), default=0.0)
    if not smallest > 0:
        raise DegenerateMeshError("the surface has no extent")
    count = int(np.clip(DENSITY * area / (features.VOXEL * smallest) ** 2, PILOT, MAX_DENSE))
    dense = area_sample(mesh, count, 0, comp, areas)
    views = []
    for index, part in enumerate(parts):
        if index == 0:
            sub = dense
        else:
            label = pilot.component[part][0]
            sub = dense.subset(dense.component == label)
        if len(sub.points) < PILOT // 4:
            continue
        _, R = rms_radius(sub.points)
        views.append(features.describe(sub.points, sub.normals, R, SUSPECT_KEYPOINTS))
    centre, _ = rms_radius(dense.points)
    whitened = whitening_of(mesh, dense.points)
    affine, W = None, None
    if whitened is not None:
        centre, W = whitened
        white = dense.transformed(W, -W @ centre)
        affine = features.describe(white.points, white.normals, float(np.sqrt(3.0)),
                                   SUSPECT_KEYPOINTS)  # fmt: skip
    return SuspectFeatures(dense, tuple(views), affine, np.eye(3) if W is None else W, centre)
