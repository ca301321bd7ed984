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
from meshmark.core.kernels import first_use, remember_face_order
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
    order = _plain_order(welded, F_welded)
    if order is not None:
        mesh = Mesh.from_arrays(welded, F_welded)
        # the fused loops' face order of these faces: the test just computed it
        remember_face_order(mesh.faces, *order)
        return AnalysisMesh(mesh, weld_map)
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
    and each row's index among them. A stable sort of the first column, then a lexsort of the
    other two within the runs of equal first coordinates only (few, on a scanned or subdivided
    surface; every row on a grid): the lexsort's order, several times faster than unique's sort
    of row records. Rows equal as floats are one vertex either way."""
    order = np.argsort(V[:, 0], kind="stable")
    x = V[order, 0]
    same = x[1:] == x[:-1]
    if same.any():
        tie = np.zeros(len(x), dtype=bool)  # every member of a run of equal x, its first too
        tie[1:] |= same
        tie[:-1] |= same
        run = np.concatenate([[0], np.cumsum(~same)])  # the run of each row, along ``order``
        at = np.flatnonzero(tie)
        rows = order[at]
        # stable within a run: equal rows keep their input order, as in the lexsort
        order[at] = rows[np.lexsort((V[rows, 2], V[rows, 1], run[at]))]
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
    return _plain_order(V, F) is not None


def _plain_order(
    V: np.ndarray, F: np.ndarray
) -> tuple[np.ndarray, int, np.ndarray] | None:
    """:func:`_needs_no_repair`'s test, and when it passes, what it relabels the vertices with:
    ``kernels.first_use`` of ``F`` (every vertex used), which the fused loops of
    :mod:`meshmark.core.kernels` would otherwise compute again for the analysis mesh's faces."""
    if len(F) == 0 or not _faces_plain(V, F):
        return None
    rank, k, local = first_use(np.ascontiguousarray(F, dtype=np.int64), len(V))
    if not _edges_plain(local, int(k), len(V)):
        return None
    return rank, int(k), local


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
def _edges_plain(F, k, n):  # pragma: no cover - compiled
    """Every edge on at most two faces, no two faces on one vertex set, and the corners around
    each of the ``n`` vertices one fan; the faces' corners are distinct (:func:`_faces_plain`).
    ``F``, ``k``: the faces relabelled by ``first_use`` and how many vertices they use.

    The half-edge of corner h = 3 f + k runs from F[f, k] to F[f, (k + 1) % 3]; half-edges are
    bucketed by their smaller vertex (a counting sort) and sorted by the larger within a bucket.
    The two faces on an edge (a, b) link their corners at a, and their corners at b; the corners
    around a vertex are one fan iff those links join them all (a union-find over corners).

    The vertices are relabelled in the order the faces first use them (the answer does not
    depend on the labels): a welded mesh's are sorted by position, and the buckets, the corners
    and the union-find then read memory in face order, not scattered (what it saves:
    bench/speed/STARTUP.md)."""
    if k != n:  # an unused vertex has no fan
        return False
    H = 3 * F.shape[0]
    start = np.zeros(n + 1, np.int64)
    for h in range(H):
        a, b = F[h // 3, h % 3], F[h // 3, (h % 3 + 1) % 3]
        start[min(a, b) + 1] += 1
    for v in range(n):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    bucket = np.empty(H, np.int64)
    other = np.empty(H, np.int64)  # the larger vertex of each bucketed half-edge
    for h in range(H):
        a, b = F[h // 3, h % 3], F[h // 3, (h % 3 + 1) % 3]
        lo = min(a, b)
        bucket[fill[lo]] = h
        other[fill[lo]] = max(a, b)
        fill[lo] += 1
    parent = np.arange(H)
    sets = H
    for v in range(n):
        s, e = start[v], start[v + 1]
        _shell_sort(other, bucket, s, e)
        i = s
        while i < e:
            j = i + 1
            while j < e and other[j] == other[i]:
                j += 1
            if j - i >= 3:  # an edge on three or more faces
                return False
            if j - i == 2:
                h1, h2 = bucket[i], bucket[i + 1]
                f1, k1, f2, k2 = h1 // 3, h1 % 3, h2 // 3, h2 % 3
                if F[f1, (k1 + 2) % 3] == F[f2, (k2 + 2) % 3]:  # two faces on one vertex set
                    return False
                # link the two faces' corners at v, then at the edge's other end
                sets -= _union(parent, 3 * f1 + (k1 if F[f1, k1] == v else (k1 + 1) % 3),
                               3 * f2 + (k2 if F[f2, k2] == v else (k2 + 1) % 3))  # fmt: skip
                sets -= _union(parent, 3 * f1 + (k1 if F[f1, k1] != v else (k1 + 1) % 3),
                               3 * f2 + (k2 if F[f2, k2] != v else (k2 + 1) % 3))  # fmt: skip
            i = j
    return sets == n


@numba.njit(cache=True, nogil=True)
def _shell_sort(keys, values, s, e):  # pragma: no cover - compiled
    """Sort ``keys[s:e]`` in place, ``values[s:e]`` with them (a vertex's few edges; no library
    sort, which costs its compilation)."""
    gap = 1
    while gap < (e - s) // 3:
        gap = 3 * gap + 1
    while gap > 0:
        for i in range(s + gap, e):
            k, x = keys[i], values[i]
            j = i
            while j - gap >= s and keys[j - gap] > k:
                keys[j], values[j] = keys[j - gap], values[j - gap]
                j -= gap
            keys[j], values[j] = k, x
        gap //= 3


@numba.njit(cache=True, nogil=True)
def _union(parent, x, y):  # pragma: no cover - compiled
    """Join the sets of ``x`` and ``y`` (path halving); 1 if they were apart, else 0."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    while parent[y] != y:
        parent[y] = parent[parent[y]]
        y = parent[y]
    if x == y:
        return 0
    parent[max(x, y)] = min(x, y)
    return 1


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
