"""The key-independent analysis of a mesh for the robust profile: its vertex weights, its own
canonical pose and what every key's reading of it shares."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np

from meshmark.core import kernels
from meshmark.core.canonical import CanonicalPose, canonical_pose
from meshmark.core.errors import DegenerateMeshError, MeshmarkError
from meshmark.core.mesh import Mesh
from meshmark.core.profile import Analysis
from meshmark.core.quadrature import Refinement, refinement

PROFILE = "robust"


@dataclass(frozen=True)
class RobustAnalysis:
    """Key-independent analysis: the mesh, its vertex weights and its own canonical pose."""

    profile: ClassVar[str] = PROFILE
    mesh: Mesh
    weights: np.ndarray
    pose: CanonicalPose

    @cached_property
    def own_coordinates(self) -> np.ndarray:
        """(n, 3) the suspect in its own canonical pose: the same for every key a scan tries
        (read-only: shared by every reading, and the face loops keep its relabelled copy)."""
        u = self.pose.coordinates(self.mesh.vertices)
        u.setflags(write=False)
        return u

    @cached_property
    def radius(self) -> float:
        """Largest distance of a face's vertex from the centroid (bounds how far two poses differ
        where anything is read: a stray unreferenced vertex does not count)."""
        V = self.mesh.vertices[self.mesh.referenced]
        return float(np.sqrt(np.max(np.sum((V - self.pose.origin) ** 2, axis=1))))

    @cached_property
    def own_sample_area(self) -> np.ndarray:
        """Sample weights in the own pose (any axis-sign pattern of it has the same areas)."""
        return sample_area(self.own_coordinates, c_order(self.mesh.faces))

    @cached_property
    def own_vertex_area(self) -> np.ndarray:
        """Vertex areas in the own pose (for how a pose fills a key's table)."""
        # a third of each face's area is its sample weight: vertex_areas' own terms, summed alike
        return kernels.vertex_sums(c_order(self.mesh.faces), self.own_sample_area,
                                   len(self.mesh.vertices))  # fmt: skip

    @cached_property
    def sample_scale(self) -> float:
        """Square root of the mean face area in the own pose: how coarse the surface is sampled,
        in the scale-free canonical units (what a key records of its original)."""
        return float(np.sqrt(3.0 * np.sum(self.own_sample_area) / max(len(self.mesh.faces), 1)))

    def refined(self, levels: int) -> Refinement:
        """The faces split ``levels`` times (:mod:`meshmark.core.quadrature`), made once."""
        cache = self.__dict__.setdefault("_refinements", {})
        if levels not in cache:
            cache[levels] = refinement(self.mesh.faces, len(self.mesh.vertices), levels)
        return cache[levels]

    def refined_own(self, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """The own pose's coordinates and sample weights after ``levels`` splits, made once."""
        cache = self.__dict__.setdefault("_refined_own", {})
        if levels not in cache:
            split = self.refined(levels)
            u = split.apply(self.own_coordinates)
            cache[levels] = (u, sample_area(u, split.faces))
        return cache[levels]


def analyze(mesh: Mesh, params: dict | None = None) -> RobustAnalysis:
    """The mesh's vertex weights (vertex areas: unreferenced vertices get 0) and its own canonical
    pose; refuses a mesh without a surface. ``params`` are not used: the analysis is the same for
    every key."""
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    faces = np.ascontiguousarray(mesh.faces)
    area = kernels.face_areas(V, faces)
    _require_surface(mesh, area)
    w = kernels.vertex_areas(faces, area, len(V))
    return RobustAnalysis(mesh, w, canonical_pose(V, w))


def own(analysis: Analysis) -> RobustAnalysis:
    """``analysis`` as this profile's (a clear refusal for another profile's)."""
    if not isinstance(analysis, RobustAnalysis):
        raise MeshmarkError(
            f"a {analysis.profile}-profile analysis cannot be read as a {PROFILE} one"
        )
    return analysis


def _require_surface(mesh: Mesh, face_area: np.ndarray) -> None:
    """``mesh.require_surface()``, whose SVD of the used vertices is skipped when their spread is
    plainly three-dimensional (singular values within 1e6 of each other, the test's threshold
    being 1e9: the covariance's rounding cannot reach it)."""
    if float(face_area.sum()) <= 0.0:
        raise DegenerateMeshError("every face has zero area")
    _, _, C = kernels.pose_moments(mesh.vertices, mesh.referenced.astype(np.float64))
    vals = np.linalg.eigvalsh(C)
    if not (vals[2] > 0 and vals[0] > 1e-12 * vals[2]):
        mesh.require_surface()


def c_order(faces: np.ndarray) -> np.ndarray:
    """``faces`` in C order, which the fused loops read without a copy (meshes loaded through
    pymeshlab come in Fortran order; docs/DESIGN.md, "Speed")."""
    return np.ascontiguousarray(faces)


def sample_area(u: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) the area weight of each of a face's three samples (a third of the face's area)."""
    return kernels.face_areas(u, faces) / 3.0
