"""k nearest neighbours of a voxel-thinned sample's own points, on a uniform grid.

Describing a view asks each thinned point (or a third to a half of them) for its 48 nearest
points (:mod:`.features`). The sample is thinned to one point per voxel of a known side, so its
density is known: a grid of cells twice that side holds a few points each, and a point's
neighbours lie in the few cells around it. Searching those shells is about twice as fast as
``cKDTree.query`` on these samples (bench/scan/CRAWL_BLIND2.md) and gives the same answer,
bit for bit: the same k nearest in the same order, each distance the square root of the same
sum ``(dx*dx + dy*dy) + dz*dz`` cKDTree computes. (Two points at exactly the same distance
from a query could come in either order; on random area samples that does not happen, and the
tests compare both on generated shapes.)

Anything outside what the grid is for (non-finite coordinates, a grid of more cells than
``MAX_CELLS``, fewer points than ``k``) is answered by cKDTree.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

CELL = 2.0  # grid cell side, in the sample's voxel sides
MAX_CELLS = 1 << 22  # most cells of the grid (a scene far wider than its voxel: cKDTree)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _grid_knn(P, rows, k, cell, dims, out_d, out_i):  # pragma: no cover - compiled
    n = P.shape[0]
    lo0, lo1, lo2 = P[:, 0].min(), P[:, 1].min(), P[:, 2].min()
    n0, n1, n2 = dims[0], dims[1], dims[2]
    ci = np.empty((n, 3), np.int64)
    for i in range(n):
        ci[i, 0] = min(n0 - 1, int((P[i, 0] - lo0) / cell))
        ci[i, 1] = min(n1 - 1, int((P[i, 1] - lo1) / cell))
        ci[i, 2] = min(n2 - 1, int((P[i, 2] - lo2) / cell))
    # the points sorted by cell (counting sort), their coordinates copied in that order
    start = np.zeros(n0 * n1 * n2 + 1, np.int64)
    for i in range(n):
        start[(ci[i, 0] * n1 + ci[i, 1]) * n2 + ci[i, 2] + 1] += 1
    for j in range(n0 * n1 * n2):
        start[j + 1] += start[j]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    S = np.empty((n, 3))
    for i in range(n):
        f = (ci[i, 0] * n1 + ci[i, 1]) * n2 + ci[i, 2]
        order[fill[f]] = i
        S[fill[f], 0], S[fill[f], 1], S[fill[f], 2] = P[i, 0], P[i, 1], P[i, 2]
        fill[f] += 1
    widest = max(n0, max(n1, n2))
    # rounding in the cells' bounds: a few units in the last place of the largest coordinate
    eps = 1e-12 * (max(np.abs(P).max(), 1e-300) + cell * widest)
    bd = np.empty(k)
    bi = np.empty(k, np.int64)
    for row in range(rows.shape[0]):
        q = rows[row]
        x, y, z = P[q, 0], P[q, 1], P[q, 2]
        a, b, e = ci[q, 0], ci[q, 1], ci[q, 2]
        m = 0
        r = 0
        while True:  # the shell of cells at Chebyshev distance r from the query's
            for da in range(-r, r + 1):
                ia = a + da
                if ia < 0 or ia >= n0:
                    continue
                for db in range(-r, r + 1):
                    ib = b + db
                    if ib < 0 or ib >= n1:
                        continue
                    step = 1 if (da == -r or da == r or db == -r or db == r) else 2 * r
                    de = -r
                    while de <= r:
                        ie = e + de
                        if 0 <= ie < n2:
                            f = (ia * n1 + ib) * n2 + ie
                            for s in range(start[f], start[f + 1]):
                                u0 = S[s, 0] - x
                                u1 = S[s, 1] - y
                                u2 = S[s, 2] - z
                                dd = u0 * u0 + u1 * u1 + u2 * u2
                                if m < k:
                                    t = m
                                    m += 1
                                elif dd < bd[k - 1]:
                                    t = k - 1
                                else:
                                    continue
                                while t > 0 and bd[t - 1] > dd:  # sorted insertion, stable
                                    bd[t] = bd[t - 1]
                                    bi[t] = bi[t - 1]
                                    t -= 1
                                bd[t] = dd
                                bi[t] = order[s]
                        if r == 0:
                            break
                        de += step
            if r >= widest:
                break
            if m == k:  # every point not yet seen is outside the cube: at least g away
                g = min(x - (lo0 + (a - r) * cell), (lo0 + (a + r + 1) * cell) - x)
                g = min(g, min(y - (lo1 + (b - r) * cell), (lo1 + (b + r + 1) * cell) - y))
                g = min(g, min(z - (lo2 + (e - r) * cell), (lo2 + (e + r + 1) * cell) - z))
                g -= eps
                if g > 0 and bd[k - 1] < g * g * (1.0 - 1e-9):
                    break
            r += 1
        for t in range(k):
            out_d[row, t] = np.sqrt(bd[t])
            out_i[row, t] = bi[t]


def nearest(
    points: np.ndarray,
    rows: np.ndarray | None,
    k: int,
    spacing: float,
    tree: cKDTree | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(dist, index) (len(rows), k): ``cKDTree(points).query(points[rows], k)``, bit for bit
    (``rows`` None: every point), for a sample thinned at ``spacing`` (any positive length
    gives the same answer; the sample's voxel side makes it fast). ``tree``: a cKDTree of
    ``points`` to answer with where the grid does not apply (built if needed)."""
    P = np.ascontiguousarray(points, np.float64)
    rows = np.arange(len(P)) if rows is None else np.ascontiguousarray(rows, np.int64)
    k = int(k)
    cell = CELL * float(spacing)
    dims = None
    if len(P) and 0 < k <= len(P) and cell > 0 and np.isfinite(cell) and np.isfinite(P).all():
        extent = P.max(axis=0) - P.min(axis=0)
        cells = np.floor(extent / cell) + 1
        if float(np.prod(cells)) <= MAX_CELLS:
            dims = cells.astype(np.int64)
    if dims is None or len(rows) == 0:
        tree = cKDTree(P) if tree is None else tree
        if len(rows) == 0:
            return np.zeros((0, k)), np.zeros((0, k), np.int64)
        d, j = tree.query(P[rows], k=k)
        return d.reshape(len(rows), k), j.reshape(len(rows), k)
    dist = np.empty((len(rows), k))
    index = np.empty((len(rows), k), np.int64)
    _grid_knn(P, rows, k, cell, dims, dist, index)
    return dist, index
