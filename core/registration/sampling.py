"""Surface samples: area-uniform points with face normals, thinned on a voxel grid.

Registration works on samples, never on every vertex, so its cost is bounded whatever the mesh
size; a voxel grid whose spacing is a fixed fraction of the model's size gives the reference and
a copy of it (at any scale, any resolution) the same sample density.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core.errors import DegenerateMeshError
from meshmark.core.mesh import Mesh

MAX_DENSE = 60_000  # most area samples drawn from one mesh


@dataclass(frozen=True)
class Sample:
    """``points`` (n, 3) float64 on the surface, ``normals`` (n, 3) unit (the face's, oriented by
    the winding), ``component`` (n,) int64 the connected component of the face each came from."""

    points: np.ndarray
    normals: np.ndarray
    component: np.ndarray

    def subset(self, keep: np.ndarray) -> Sample:
        return Sample(self.points[keep], self.normals[keep], self.component[keep])

    def transformed(self, A: np.ndarray, t: np.ndarray) -> Sample:
        """The sample under ``x -> A x + t`` (normals by the inverse transpose, renormalised)."""
        N = self.normals @ np.linalg.inv(A)
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
        return Sample(self.points @ A.T + t, N, self.component)


def face_areas(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(m,) areas and (m, 3) cross products of every face (computed once, not via the cached
    properties: a 1M-vertex mesh would keep them)."""
    V, F = mesh.vertices, mesh.faces
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return 0.5 * np.linalg.norm(cross, axis=1), cross


def area_sample(
    mesh: Mesh, count: int, seed: int, component_of_face: np.ndarray | None = None
) -> Sample:
    """``count`` points drawn uniformly by area (a seeded generator: the same mesh gives the same
    sample), each with its face's unit normal."""
    area, cross = face_areas(mesh)
    total = float(area.sum())
    if not total > 0:
        raise DegenerateMeshError("every face has zero area")
    rng = np.random.default_rng(seed)
    cumulative = np.cumsum(area)
    faces = np.searchsorted(cumulative, rng.uniform(0.0, cumulative[-1], count), side="right")
    faces = np.minimum(faces, len(area) - 1)
    r1, r2 = np.sqrt(rng.uniform(size=count)), rng.uniform(size=count)
    w = np.column_stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2])
    F = mesh.faces[faces]
    V = mesh.vertices
    points = w[:, 0:1] * V[F[:, 0]] + w[:, 1:2] * V[F[:, 1]] + w[:, 2:3] * V[F[:, 2]]
    normals = cross[faces] / (2.0 * area[faces])[:, None]
    comp = (
        np.zeros(count, np.int64) if component_of_face is None else component_of_face[faces]
    )
    return Sample(points, normals, comp)


def voxel_thin(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of one point per occupied voxel of side ``spacing`` (the first in sample order:
    the sample is random, so the choice is too), sorted."""
    cells = np.floor(points / spacing).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    flat = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def rms_radius(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centroid and root-mean-square distance to it: the size a sample's scales are taken in."""
    c = points.mean(axis=0)
    return c, float(np.sqrt(np.mean(np.sum((points - c) ** 2, axis=1))))


def volume_moments(mesh: Mesh) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centroid (3,), covariance (3, 3)) of the solid a closed mesh bounds, from signed
    tetrahedra on the vertices' mean. Exactly affine-covariant (unlike area moments, which a
    stretch reweighs), and the same for any tessellation of the same surface; the volume is
    near 0 for an open or inconsistently wound mesh."""
    V, F = mesh.vertices, mesh.faces
    o = V.mean(axis=0)
    a, b, c = V[F[:, 0]] - o, V[F[:, 1]] - o, V[F[:, 2]] - o
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    total = float(vol.sum())
    if not abs(total) > 0:
        return 0.0, o, np.zeros((3, 3))
    s = a + b + c  # the tetrahedron's fourth vertex is the origin
    first = (vol[:, None] * s).sum(axis=0) / 4.0
    second = sum((vol[:, None] * x).T @ x for x in (a, b, c, s)) / 20.0
    mean = first / total
    cov = second / total - np.outer(mean, mean)
    return total, o + mean, cov
