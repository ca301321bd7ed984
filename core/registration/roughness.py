"""The residual a correct alignment can reach on a suspect's own surface: its roughness.

A copy with added noise cannot be aligned closer than its noise lets any surface be: the
residual of the right alignment grows with the suspect's roughness, not with the alignment's
error. So the residual gate is relative to it (:func:`floor` at the points an alignment reached).
A point's offset depends on the suspect alone, so :class:`Offsets` computes each point's once per
scan, whatever the number of alignments that reach it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

NEIGHBOURS = 12  # suspect sample points in each local plane fit: the nearest few, so that the
# surface's own curvature adds little (a clean blob's roughness is ~1e-3 radii, bench/leaks/GATE.md)


def offsets(points: np.ndarray, tree: cKDTree, rows: np.ndarray) -> np.ndarray:
    """(len(rows),) distance (suspect units) of each sample point ``points[rows]`` to the
    least-squares plane of its ``NEIGHBOURS`` nearest other sample points."""
    rows = np.asarray(rows, np.int64)
    if len(rows) == 0 or len(points) <= NEIGHBOURS:
        return np.zeros(len(rows))
    _, nb = tree.query(points[rows], k=NEIGHBOURS + 1)
    nb = nb[:, 1:]  # the point itself left out: its own offset is what is measured
    Q = points[nb]  # (r, k, 3)
    c = Q.mean(axis=1)
    D = Q - c[:, None, :]
    cov = np.einsum("rki,rkj->rij", D, D)
    _, vec = np.linalg.eigh(cov)
    normal = vec[:, :, 0]  # the smallest eigenvalue's vector
    return np.abs(np.sum(normal * (points[rows] - c), axis=1))


def trimmed_rms(values: np.ndarray, trimmed: float) -> float:
    """RMS of the smallest ``trimmed`` fraction of ``values`` (0 for none)."""
    if len(values) == 0:
        return 0.0
    r = np.sort(values)[: max(1, int(trimmed * len(values)))]
    return float(np.sqrt(np.mean(r**2)))


def floor(points: np.ndarray, tree: cKDTree, rows: np.ndarray, trimmed: float) -> float:
    """RMS (suspect units) over the best ``trimmed`` of the offsets of the distinct sample
    points ``points[rows]`` (:func:`offsets`): what a point of the surface is off a smooth
    local plane."""
    return trimmed_rms(offsets(points, tree, np.unique(np.asarray(rows, np.int64))), trimmed)


class Offsets:
    """Every sample point's offset (:func:`offsets`) of one suspect, each computed when an
    alignment first reaches it and kept: :meth:`floor` equals :func:`floor` on the same rows."""

    def __init__(self, points: np.ndarray, tree: cKDTree) -> None:
        self.points = points
        self.tree = tree
        self.known = np.full(len(points), np.nan)

    def floor(self, rows: np.ndarray, trimmed: float) -> float:
        rows = np.unique(np.asarray(rows, np.int64))
        missing = rows[np.isnan(self.known[rows])]
        if len(missing):
            self.known[missing] = offsets(self.points, self.tree, missing)
        return trimmed_rms(self.known[rows], trimmed)
