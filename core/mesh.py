"""A small triangle-mesh value whose derived quantities are computed once, lazily.

Detection, embedding and extraction all need the same adjacency, areas and normals; computing them
once on the value (the trimesh habit) keeps the keyed steps cheap and avoids hidden global state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from meshmark.core.errors import DegenerateMeshError, InvalidMeshError

if TYPE_CHECKING:  # imported where used: `meshmark owners list` and the robust path skip scipy
    import scipy.sparse as sp


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh.

    Parameters
    ----------
    vertices : (n, 3) float64
        Positions, in the model's own units.
    faces : (m, 3) int64
        Vertex indices of each triangle, counter-clockwise seen from outside.
    """

    vertices: np.ndarray
    faces: np.ndarray

    @classmethod
    def from_arrays(cls, vertices: np.ndarray, faces: np.ndarray) -> Mesh:
        """Validate and copy the arrays; raises :class:`InvalidMeshError` with a one-line reason."""
        V = np.array(vertices, dtype=np.float64, copy=True)
        F = np.array(faces, copy=True)
        if V.ndim != 2 or V.shape[1] != 3:
            raise InvalidMeshError(f"vertices must be (n, 3), got {V.shape}")
        if F.size == 0:
            raise InvalidMeshError("the mesh has no faces")
        if F.ndim != 2 or F.shape[1] != 3:
            raise InvalidMeshError(f"faces must be (m, 3) triangles, got {F.shape}")
        if not np.issubdtype(F.dtype, np.integer) and not np.all(np.equal(np.mod(F, 1), 0)):
            raise InvalidMeshError("face indices are not integers")
        F = F.astype(np.int64, copy=False)  # already a copy of its own
        if F.min() < 0 or F.max() >= len(V):
            raise InvalidMeshError(
                f"face indices out of range [0, {len(V)}): min {F.min()}, max {F.max()}"
            )
        if not np.all(np.isfinite(V)):
            bad = int(np.count_nonzero(~np.isfinite(V).all(axis=1)))
            raise InvalidMeshError(f"{bad} vertices have NaN or infinite coordinates")
        V.setflags(write=False)
        F.setflags(write=False)
        return cls(V, F)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def face_cross(self) -> np.ndarray:
        """(m, 3) float64: cross product of two edges per face (twice the area times the normal)."""
        V, F = self.vertices, self.faces
        return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float64: triangle areas, in model units squared."""
        return 0.5 * np.linalg.norm(self.face_cross, axis=1)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(m, 3) float64: unit normals; zero for zero-area faces."""
        twice = 2.0 * self.face_areas[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            N = np.where(twice > 0, self.face_cross / np.where(twice > 0, twice, 1.0), 0.0)
        return N

    @cached_property
    def vertex_face_matrix(self) -> sp.csr_matrix:
        """(n, m) sparse incidence: 1 where vertex i is a corner of face f."""
        import scipy.sparse as sp

        m = self.n_faces
        rows = self.faces.ravel()
        cols = np.repeat(np.arange(m), 3)
        return sp.csr_matrix(
            (np.ones(3 * m), (rows, cols)), shape=(self.n_vertices, m), dtype=np.float64
        )

    @cached_property
    def vertex_areas(self) -> np.ndarray:
        """(n,) float64: one third of the area of the faces around each vertex (barycentric)."""
        return self.vertex_face_matrix @ (self.face_areas / 3.0)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(n, 3) float64: area-weighted face normals averaged at vertices, unit (or zero)."""
        N = self.vertex_face_matrix @ self.face_cross  # |cross| = 2 area: area weighting
        return normalize_rows(N)

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """(n, n) sparse symmetric 0/1 matrix of mesh edges (no diagonal)."""
        import scipy.sparse as sp

        F = self.faces
        i = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
        j = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
        n = self.n_vertices
        A = sp.csr_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n))
        A = ((A + A.T) > 0).astype(np.int8)
        A.setdiag(0)
        A.eliminate_zeros()
        return A.tocsr()

    @cached_property
    def edges(self) -> np.ndarray:
        """(e, 2) int64: unique undirected edges, i < j."""
        import scipy.sparse as sp

        A = sp.triu(self.adjacency, k=1).tocoo()
        return np.column_stack([A.row, A.col]).astype(np.int64)

    @cached_property
    def referenced(self) -> np.ndarray:
        """(n,) bool: vertices used by at least one face."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.faces.ravel()] = True
        return used

    @cached_property
    def total_area(self) -> float:
        return float(self.face_areas.sum())

    def require_surface(self) -> None:
        """Raise :class:`DegenerateMeshError` unless the mesh spans a non-flat, non-zero area."""
        if self.total_area <= 0.0:
            raise DegenerateMeshError("every face has zero area")
        used = self.vertices[self.referenced]
        spread = np.linalg.svd(used - used.mean(axis=0), compute_uv=False)
        if spread[0] <= 0 or spread[2] <= 1e-9 * spread[0]:
            raise DegenerateMeshError("the mesh is flat (all vertices on one plane or line)")

    def with_vertices(self, vertices: np.ndarray) -> Mesh:
        """Same connectivity, new positions (derived data recomputed lazily)."""
        V = np.array(vertices, dtype=np.float64, copy=True)
        V.setflags(write=False)
        return Mesh(V, self.faces)


def normalize_rows(X: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(X, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, X / np.where(norm > 0, norm, 1.0), 0.0)
