"""Keyed lattice cells over a surface, and the surface samples that integrate over them.

A cell is a cube of a randomly rotated and offset cubic lattice in canonical coordinates. A point
counts in its cube with a window ``prod_d 4 f_d (1 - f_d)`` (f its position in the cube): 1 at the
centre, 0 on the faces, so a point that noise or resampling moves across a face carries no weight
on either side. Statistics are surface integrals (three-point Gauss rule per face), not vertex sums:
simplification resamples the same surface and moves them much less (docs/DESIGN.md, "A cell's
statistic").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

QUADRATURE = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])
_BIAS = 1 << 20  # packing: each lattice coordinate in [-2^20, 2^20)


@dataclass(frozen=True)
class Lattice:
    """``rotation`` (3, 3), ``offset`` (3,) in cell units, ``spacing`` in canonical units."""

    rotation: np.ndarray
    offset: np.ndarray
    spacing: float

    def cubes(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Packed cube id (n,) int64 and window (n,) in [0, 1] of canonical ``points`` (n, 3)."""
        x = apply_3x3(points, self.rotation.T / self.spacing) + self.offset
        base = np.floor(x)
        f = x - base
        g = 4.0 * f * (1.0 - f)
        return pack(base.astype(np.int64)), g[:, 0] * g[:, 1] * g[:, 2]


def apply_3x3(points: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``points @ M`` for (n, 3) x (3, 3), written out: BLAS threads on a product this thin cost
    more than the product (docs/DESIGN.md, "Speed")."""
    return points[:, 0:1] * M[0] + points[:, 1:2] * M[1] + points[:, 2:3] * M[2]


def pack(rows: np.ndarray) -> np.ndarray:
    """(n, 3) int64 lattice coordinates -> (n,) int64 ids (21 bits each)."""
    s = rows + _BIAS
    return (s[:, 0] << 42) | (s[:, 1] << 21) | s[:, 2]


def unpack(ids: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack`."""
    mask = (1 << 21) - 1
    return np.column_stack([(ids >> 42) & mask, (ids >> 21) & mask, ids & mask]) - _BIAS


def sample_points(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Quadrature points (3m, 3) of every face, in face order: (2/3, 1/6, 1/6) and rotations,
    i.e. centroid / 2 + corner / 2 (written out: einsum is ten times slower here)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    half_centroid = (a + b + c) / 6.0
    out = np.empty((len(faces), 3, 3))
    out[:, 0] = half_centroid + 0.5 * a
    out[:, 1] = half_centroid + 0.5 * b
    out[:, 2] = half_centroid + 0.5 * c
    return out.reshape(-1, 3)


def surface_samples(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature points (3m, 3) of every face, and their area weights (3m,)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return sample_points(vertices, faces), np.repeat(area / 3.0, 3)


def cube_areas(points: np.ndarray, area: np.ndarray, lattice: Lattice):
    """Windowed surface area of every cube met: sorted ids (c,) and areas (c,)."""
    ids, window = lattice.cubes(points)
    unique, inverse = np.unique(ids, return_inverse=True)
    return unique, np.bincount(inverse.ravel(), area * window, len(unique))


def locate(ids: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Index of each id in the sorted ``table`` (c,), -1 where absent."""
    if len(table) == 0:
        return np.full(len(ids), -1, np.int64)
    pos = np.clip(np.searchsorted(table, ids), 0, len(table) - 1)
    return np.where(table[pos] == ids, pos, -1)
