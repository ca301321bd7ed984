"""Welding and MeshLab cleaning: the analysis mesh the watermark is computed on.

Files split vertices along UV and normal seams and carry duplicates, isolated points, zero-area
and non-manifold faces. The mark is computed on a welded, cleaned copy; :func:`apply_displacement`
then moves every original vertex with the analysis vertex it maps to, so seams never open.

The original-to-analysis map is carried through pymeshlab as the per-vertex quality (an exact
float64 integer); MeshLab's filters delete and split vertices but keep each one's quality.

Most files need no repair once welded: when numpy finds nothing for any filter to do (no
zero-area, duplicate or non-manifold face, no non-manifold vertex, no unreferenced vertex), the
filters would return the welded mesh unchanged, so it is used as is and pymeshlab is not run
(bench/speed/RESULTS.md has what that saves).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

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
    welded, weld_map = _weld(V)
    F_welded = weld_map[F]
    if _needs_no_repair(welded, F_welded):
        return AnalysisMesh(Mesh.from_arrays(welded, F_welded), weld_map)
    V_clean, F_clean, origin = _meshlab_clean(welded, F_welded)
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


def _weld(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(V, axis=0, return_inverse=True)``: the distinct rows in lexicographic order
    and each row's index among them, by a lexsort of the columns (several times faster than
    unique's sort of row records; rows equal as floats are one vertex either way)."""
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    S = V[order]
    new = np.empty(len(S), dtype=bool)
    new[:1] = True
    np.any(S[1:] != S[:-1], axis=1, out=new[1:])
    rank = np.cumsum(new) - 1
    inverse = np.empty(len(V), dtype=np.int64)
    inverse[order] = rank
    return S[new], inverse


def _needs_no_repair(V: np.ndarray, F: np.ndarray) -> bool:
    """True only if none of :func:`_meshlab_clean`'s filters has anything to do on (V, F), whose
    rows are distinct (welded): every vertex used, no face of zero area (VCG's test: the cross
    product of two edges is 0; near-underflow products count as maybe 0), no two faces on one
    vertex set, every edge on at most two faces and the faces around each vertex one fan."""
    if len(F) == 0 or not _faces_plain(V, F):
        return False
    # the half-edge of corner h = 3 f + k runs from F[f, k] to F[f, (k + 1) % 3]
    n = np.int64(len(V))  # a * n + b fits int64 for any mesh read_limits lets in
    start = F.ravel()
    h = np.arange(len(start))
    h_next = h + 1
    h_next[2::3] -= 3
    end = start[h_next]
    forward = start < end
    keys = np.where(forward, start, end) * n + np.where(forward, end, start)
    order = np.argsort(keys)
    keys = keys[order]
    same = keys[1:] == keys[:-1]
    if np.any(same[1:] & same[:-1]):  # an edge on three or more faces
        return False
    i = np.flatnonzero(same)
    first, second = order[i], order[i + 1]
    h_third = h_next[h_next]
    if np.any(start[h_third[first]] == start[h_third[second]]):  # two faces on one vertex set
        return False
    # the corners around a vertex are one fan iff the faces sharing its edges link them all:
    # the two faces on an edge (a, b) link their corners at a, and their corners at b
    low = np.where(forward, h, h_next)  # corner of the edge's smaller vertex
    high = np.where(forward, h_next, h)
    links_a = np.concatenate([low[first], high[first]])
    links_b = np.concatenate([low[second], high[second]])
    return _count_sets(len(start), links_a, links_b) == len(V)


@numba.njit(cache=True, nogil=True)
def _faces_plain(V, F):  # pragma: no cover - compiled
    """Every vertex on a face, and no face whose edge cross product may be 0 (three distinct
    corners follow: a repeated corner makes it exactly 0)."""
    used = np.zeros(V.shape[0], np.bool_)
    for f in range(F.shape[0]):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        used[a] = used[b] = used[c] = True
        e0, e1, e2 = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
        g0, g1, g2 = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
        x = max(abs(e1 * g2 - e2 * g1), abs(e2 * g0 - e0 * g2), abs(e0 * g1 - e1 * g0))
        if not x >= 1e-140:
            return False
    return used.all()


@numba.njit(cache=True, nogil=True)
def _count_sets(n, a, b):  # pragma: no cover - compiled
    """Number of connected sets of ``n`` elements linked pairwise by ``a[i]``, ``b[i]``."""
    parent = np.arange(n)
    sets = n
    for i in range(a.shape[0]):
        x, y = a[i], b[i]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x != y:
            parent[max(x, y)] = min(x, y)
            sets -= 1
    return sets


def _meshlab_clean(
    V: np.ndarray, F: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the cleaning filters; returns vertices, faces and each vertex's input index."""
    import pymeshlab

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


def _origin_indices(out: Any, V_in: np.ndarray, V_out: np.ndarray) -> np.ndarray:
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
