"""Surface samples: area-uniform points with face normals, thinned on a voxel grid.

Registration works on samples, never on every vertex, so its cost is bounded whatever the mesh
size; a voxel grid whose spacing is a fixed fraction of the model's size gives the reference and
a copy of it (at any scale, any resolution) the same sample density.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from meshmark.core import kernels as core_kernels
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


def face_areas(mesh: Mesh) -> np.ndarray:
    """(m,) areas of every face, in one compiled pass (not via the mesh's cached properties: a
    1M-vertex mesh would keep them)."""
    return core_kernels.face_areas(np.ascontiguousarray(mesh.vertices, np.float64),
                                   np.ascontiguousarray(mesh.faces))  # fmt: skip


def area_sample(
    mesh: Mesh,
    count: int,
    seed: int,
    component_of_face: np.ndarray | None = None,
    areas: np.ndarray | None = None,
) -> Sample:
    """``count`` points drawn uniformly by area (a seeded generator: the same mesh gives the same
    sample), each with its face's unit normal; ``areas``: :func:`face_areas` if known."""
    area = face_areas(mesh) if areas is None else areas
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
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    points = w[:, 0:1] * A + w[:, 1:2] * B + w[:, 2:3] * C
    cross = np.cross(B - A, C - A)
    normals = cross / np.maximum(np.linalg.norm(cross, axis=1), 1e-300)[:, None]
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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _volume_moments(V, F, o):  # pragma: no cover - compiled
    # scalars: a new 3-vector per face cost most of the pass (the same sums in the same order)
    total = 0.0
    first = np.zeros(3)
    second = np.zeros((3, 3))
    for f in range(F.shape[0]):
        i, j, k = F[f, 0], F[f, 1], F[f, 2]
        a0, a1, a2 = V[i, 0] - o[0], V[i, 1] - o[1], V[i, 2] - o[2]
        b0, b1, b2 = V[j, 0] - o[0], V[j, 1] - o[1], V[j, 2] - o[2]
        c0, c1, c2 = V[k, 0] - o[0], V[k, 1] - o[1], V[k, 2] - o[2]
        vol = (a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0)
               + a2 * (b0 * c1 - b1 * c0)) / 6.0  # fmt: skip
        a = (a0, a1, a2)
        b = (b0, b1, b2)
        c = (c0, c1, c2)
        s = (a0 + b0 + c0, a1 + b1 + c1, a2 + b2 + c2)  # the fourth vertex is the origin
        total += vol
        for p in range(3):
            first[p] += vol * s[p]
            for q in range(3):
                second[p, q] += vol * (a[p] * a[q] + b[p] * b[q] + c[p] * c[q] + s[p] * s[q])
    return total, first / 4.0, second / 20.0


def volume_moments(mesh: Mesh) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centroid (3,), covariance (3, 3)) of the solid a closed mesh bounds, from signed
    tetrahedra on the vertices' mean, in one compiled pass. Exactly affine-covariant (unlike area
    moments, which a stretch reweighs), and the same for any tessellation of the same surface;
    the volume is near 0 for an open or inconsistently wound mesh."""
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    o = V.mean(axis=0)
    # the vertices relabelled in the order the faces first use them (the same sums, in the same
    # face order: a welded mesh's position-sorted rows would miss the cache; core.kernels)
    faces, local = core_kernels.for_face_loops(np.ascontiguousarray(mesh.faces, np.int64), V)
    total, first, second = _volume_moments(local, faces, o)
    if not abs(total) > 0:
        return 0.0, o, np.zeros((3, 3))
    mean = first / total
    return float(total), o + mean, second / total - np.outer(mean, mean)
