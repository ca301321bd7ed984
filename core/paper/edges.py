"""Edge strength and edge vertices (docs/PAPER.md eqs. 17-21), vectorised over all vertices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core.mesh import Mesh, normalize_rows
from meshmark.core.paper.moments import MomentFit, NeighbourhoodPairs


@dataclass(frozen=True)
class TwoPlanes:
    """The two local planes of every neighbourhood.

    ``n1``, ``n2`` : (n, 3) unit normals (eq. 18); ``d1``, ``d2`` : (n,) offsets (eq. 20), so that
    ``H_l(v) = n_l . v + d_l`` (eq. 19); ``scale`` : (n,) the local edge length that makes plane
    distances scale-free; ``valid`` : (n,) bool.
    """

    n1: np.ndarray
    n2: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    scale: np.ndarray
    valid: np.ndarray

    def distances(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (n,) of ``points`` (n, 3) to both planes, in local edge lengths."""
        h1 = (np.sum(self.n1 * points, axis=1) + self.d1) / self.scale
        h2 = (np.sum(self.n2 * points, axis=1) + self.d2) / self.scale
        return h1, h2


def two_planes(
    mesh: Mesh, pairs: NeighbourhoodPairs, fit: MomentFit, scale: np.ndarray
) -> TwoPlanes:
    """Classify members into H1/H2 (eq. 17) and fit a plane to each (eqs. 18-20).

    ``GD`` in eq. (17) is ambiguous (v1, v2 are not on the surface); the Euclidean distance in the
    local frame is used: it is what the moment representation preserves.
    """
    v1 = fit.v1[pairs.centre]
    v2 = fit.v2[pairs.centre]
    P = mesh.vertices[pairs.member]
    in_h1 = np.sum((P - v1) ** 2, axis=1) <= np.sum((P - v2) ** 2, axis=1)
    N = mesh.vertex_normals[pairs.member]
    n = mesh.n_vertices
    w1 = in_h1.astype(np.float64)
    sum1 = np.column_stack([np.bincount(pairs.centre, N[:, c] * w1, n) for c in range(3)])
    sum2 = np.column_stack([np.bincount(pairs.centre, N[:, c] * (1 - w1), n) for c in range(3)])
    count1 = np.bincount(pairs.centre, w1, n)
    count2 = pairs.count - count1
    n1 = normalize_rows(sum1)
    n2 = normalize_rows(sum2)
    valid = fit.valid & (count1 > 0) & (count2 > 0) & (scale > 0)
    valid &= (np.linalg.norm(n1, axis=1) > 0.5) & (np.linalg.norm(n2, axis=1) > 0.5)
    d1 = -np.sum(n1 * fit.v1, axis=1)
    d2 = -np.sum(n2 * fit.v2, axis=1)
    return TwoPlanes(n1, n2, d1, d2, np.where(scale > 0, scale, 1.0), valid)


def edge_strength(mesh: Mesh, planes: TwoPlanes) -> np.ndarray:
    """(n,) ES of eq. (21), scale-free (plane distances in local edge lengths); 0 where invalid."""
    h1, h2 = planes.distances(mesh.vertices)
    a1, a2 = np.abs(h1), np.abs(h2)
    es = 0.5 * (a1 + a2) * np.exp(-np.abs(a1 - a2))
    return np.where(planes.valid, es, 0.0)


ES_FLOOR = 0.2  # local edge lengths


def edge_vertices(es: np.ndarray, valid: np.ndarray, floor: float = ES_FLOOR) -> np.ndarray:
    """(n,) bool: ES above tau = max(mean ES over valid vertices, ``floor``).

    The paper's tau is the mean alone, which calls half of any smooth surface "edges"; ES is
    scale-free here (plane distances in local edge lengths), so an absolute floor is meaningful
    (the floor's measurements: docs/DESIGN.md, "The paper profile").
    """
    if not np.any(valid):
        return np.zeros_like(valid)
    tau = max(float(es[valid].mean()), floor)
    return valid & (es > tau)
