"""Finer surface quadrature for suspects much coarser than their original.

A cell's statistic is a surface integral taken with three samples per face. A copy simplified to
a tenth of its faces has faces as large as a cell, and three samples per face integrate a cell's
window poorly (docs/DESIGN.md, "Coarse suspects"). Splitting every face into
four at its edge midpoints leaves the surface exactly where it is (a midpoint lies on its face)
and only adds samples; being linear, it commutes with every pose map, so the split is done on
whatever coordinates a pose hypothesis gives. A suspect as fine as its original is read as it
is: the embedding wrote its cells as three samples per face of the original see them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_LEVELS = 3  # 64 faces per face at most
MAX_FACES = 1 << 22  # and 4M faces in all (a 4M-face read is about what a 1M-vertex original costs)
COARSER_THAN = 1.5  # split while the suspect's faces are this much larger than the original's


@dataclass(frozen=True)
class Refinement:
    """``levels`` rounds of midpoint splitting of one face list: the faces that result and, per
    round, the vertex pairs whose midpoints that round appends (in order)."""

    levels: int
    faces: np.ndarray  # (4^levels m, 3) int64, C order
    midpoints: tuple[np.ndarray, ...]  # per round, (e, 2) int64 vertex pairs

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Coordinates (n', 3) of the split mesh's vertices, given the original's (n, 3)."""
        for pairs in self.midpoints:
            u = np.concatenate([u, 0.5 * (u[pairs[:, 0]] + u[pairs[:, 1]])])
        return np.ascontiguousarray(u)


def refinement(faces: np.ndarray, n_vertices: int, levels: int) -> Refinement:
    """Split every face of ``faces`` (m, 3) into four, ``levels`` times (shared midpoints
    merged, as :func:`meshmark.testing.shapes.icosphere` splits)."""
    F = np.asarray(faces, np.int64)
    n = int(n_vertices)
    rounds = []
    for _ in range(levels):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = n + inverse.reshape(3, -1).T  # midpoint index of edges 01, 12, 20 per face
        a, b, c = F[:, 0], F[:, 1], F[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        F = np.vstack(
            [np.column_stack(x) for x in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))]
        )
        rounds.append(np.ascontiguousarray(unique))
        n += len(unique)
    return Refinement(levels, np.ascontiguousarray(F), tuple(rounds))


def levels_for(suspect_scale: float, original_scale: float, n_faces: int = 0) -> int:
    """How many rounds bring the suspect's face size (``sqrt`` of the mean face area, in
    canonical units) within ``COARSER_THAN`` of the original's, without splitting ``n_faces``
    past ``MAX_FACES``; 0 if it already is or either size is unknown."""
    if not (original_scale > 0 and suspect_scale > 0):
        return 0
    levels = 0
    while (
        suspect_scale / 2.0**levels > COARSER_THAN * original_scale
        and levels < MAX_LEVELS
        and n_faces * 4 ** (levels + 1) <= MAX_FACES
    ):
        levels += 1
    return levels
