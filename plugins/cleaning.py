"""Welding and MeshLab cleaning: the analysis mesh the watermark is computed on.

Files split vertices along UV and normal seams and carry duplicates, isolated points, zero-area
and non-manifold faces. The mark is computed on a welded, cleaned copy; :func:`apply_displacement`
then moves every original vertex with the analysis vertex it maps to, so seams never open.

The original-to-analysis map is carried through pymeshlab as the per-vertex quality (an exact
float64 integer); MeshLab's filters delete and split vertices but keep each one's quality.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymeshlab

from meshmark.core.errors import DegenerateMeshError, InvalidMeshError
from meshmark.core.mesh import Mesh


@dataclass(frozen=True, eq=False)
class AnalysisMesh:
    """A welded, cleaned mesh and where each original vertex went.

    Attributes
    ----------
    mesh : Mesh
        The analysis mesh, (k, 3) vertices and (t, 3) faces.
    vertex_map : (n_orig,) int64
        Analysis vertex of each original vertex, ``-1`` if it was dropped (isolated, or only
        on removed faces).
    """

    mesh: Mesh
    vertex_map: np.ndarray


def weld_and_clean(positions: np.ndarray, faces: np.ndarray) -> AnalysisMesh:
    """Weld coincident vertices, then run MeshLab's cleaning filters.

    Parameters
    ----------
    positions : (n, 3) float64
        Original vertex positions (any units).
    faces : (m, 3) int64
        Original triangles.

    Returns
    -------
    AnalysisMesh
        The cleaned mesh and the (n,) map from original to analysis vertices.

    Raises
    ------
    InvalidMeshError
        NaN/infinite positions, bad shapes or out-of-range face indices.
    DegenerateMeshError
        No face with non-zero area is left after cleaning.
    """
    V, F = _validated(positions, faces)
    welded, weld_map = np.unique(V, axis=0, return_inverse=True)
    weld_map = weld_map.reshape(-1).astype(np.int64)
    V_clean, F_clean, origin = _meshlab_clean(welded, weld_map[F])
    analysis_of_welded = np.full(len(welded), -1, dtype=np.int64)
    # a vertex MeshLab split (non-manifold repair) maps to its first copy
    first = np.unique(origin, return_index=True)
    analysis_of_welded[first[0]] = first[1]
    vertex_map = analysis_of_welded[weld_map]
    return AnalysisMesh(Mesh.from_arrays(V_clean, F_clean), vertex_map)


def apply_displacement(
    positions: np.ndarray, analysis: AnalysisMesh, new_analysis_vertices: np.ndarray
) -> np.ndarray:
    """Move each original vertex by the displacement of its analysis vertex.

    Parameters
    ----------
    positions : (n, 3) float64
        The original positions :func:`weld_and_clean` was given.
    analysis : AnalysisMesh
        Its result.
    new_analysis_vertices : (k, 3) float64
        Marked positions of the analysis vertices.

    Returns
    -------
    (n, 3) float64
        New original positions; dropped vertices (map ``-1``) unchanged. Vertices welded
        together get the same displacement, so seams stay closed.
    """
    P = np.array(positions, dtype=np.float64, copy=True)
    new = np.asarray(new_analysis_vertices, dtype=np.float64)
    if new.shape != analysis.mesh.vertices.shape:
        raise InvalidMeshError(
            f"new analysis vertices must be {analysis.mesh.vertices.shape}, got {new.shape}"
        )
    if len(P) != len(analysis.vertex_map):
        raise InvalidMeshError(f"positions must be ({len(analysis.vertex_map)}, 3)")
    kept = analysis.vertex_map >= 0
    target = analysis.vertex_map[kept]
    P[kept] += new[target] - analysis.mesh.vertices[target]
    return P


def _validated(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(positions, dtype=np.float64)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InvalidMeshError(f"positions must be (n, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        bad = int(np.count_nonzero(~np.isfinite(V).all(axis=1)))
        raise InvalidMeshError(f"{bad} vertices have NaN or infinite coordinates")
    if F.size == 0:
        raise InvalidMeshError("the mesh has no faces")
    if F.ndim != 2 or F.shape[1] != 3:
        raise InvalidMeshError(f"faces must be (m, 3) triangles, got {F.shape}")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise InvalidMeshError(f"face indices out of range [0, {len(V)})")
    return V, F


def _meshlab_clean(
    V: np.ndarray, F: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the cleaning filters; returns vertices, faces and each vertex's input index."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=V,
            face_matrix=F.astype(np.int32),
            v_scalar_array=np.arange(len(V), dtype=np.float64),
        )
    )
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_null_faces()  # repairs can leave slivers; and drop what they orphaned
    ms.meshing_remove_unreferenced_vertices()
    out = ms.current_mesh()
    if out.face_number() == 0:
        raise DegenerateMeshError("no face with non-zero area is left after cleaning")
    V_out = np.asarray(out.vertex_matrix(), dtype=np.float64)
    F_out = np.asarray(out.face_matrix(), dtype=np.int64)
    origin = _origin_indices(out, V, V_out)
    return V_out, F_out, origin


def _origin_indices(out: pymeshlab.Mesh, V_in: np.ndarray, V_out: np.ndarray) -> np.ndarray:
    """Input index of each output vertex, from the carried quality (checked by position)."""
    origin = np.rint(np.asarray(out.vertex_scalar_array(), dtype=np.float64)).astype(np.int64)
    ok = (
        len(origin) == len(V_out)
        and origin.min(initial=0) >= 0
        and origin.max(initial=0) < len(V_in)
        and np.array_equal(V_in[origin], V_out)
    )
    if ok:
        return origin
    # quality lost: fall back to exact position lookup (welded vertices are unique positions)
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(V_in).query(V_out)
    return np.asarray(nearest, dtype=np.int64)
