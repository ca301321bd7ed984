"""The residual a correct alignment can reach on a suspect's own surface: its roughness.

A copy with added noise cannot be aligned closer than its noise lets any surface be: the
residual of the right alignment grows with the suspect's roughness, not with the alignment's
error. So the residual gate is relative to it (:func:`floor` at the points an alignment reached).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

NEIGHBOURS = 12  # suspect sample points in each local plane fit: the nearest few, so that the
# surface's own curvature adds little (a clean blob's roughness is ~1e-3 radii, bench/leaks/GATE.md)


def floor(points: np.ndarray, tree: cKDTree, rows: np.ndarray, trimmed: float) -> float:
    """RMS (suspect units) over the best ``trimmed`` of the distances of the sample points
    ``points[rows]`` to the least-squares plane of their ``NEIGHBOURS`` nearest other sample
    points: what a point of the surface is off a smooth local plane."""
    rows = np.unique(np.asarray(rows, np.int64))
    if len(rows) == 0 or len(points) <= NEIGHBOURS:
        return 0.0
    _, nb = tree.query(points[rows], k=NEIGHBOURS + 1)
    nb = nb[:, 1:]  # the point itself left out: its own offset is what is measured
    Q = points[nb]  # (r, k, 3)
    c = Q.mean(axis=1)
    D = Q - c[:, None, :]
    cov = np.einsum("rki,rkj->rij", D, D)
    _, vec = np.linalg.eigh(cov)
    normal = vec[:, :, 0]  # the smallest eigenvalue's vector
    r = np.abs(np.sum(normal * (points[rows] - c), axis=1))
    r = np.sort(r)[: max(1, int(trimmed * len(r)))]
    return float(np.sqrt(np.mean(r**2)))
