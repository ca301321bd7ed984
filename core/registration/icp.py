"""Trimmed point-to-plane ICP from the reference's samples onto the suspect's dense sample.

The reference's points are mapped into the suspect, so the target is the denser of the two
samples (its tangent planes stand closer to the surface) and the reference's size fixes every
threshold. Only pairs within a shrinking distance and with agreeing normals count: the part of
the reference the suspect lacks (a crop) and the suspect's other geometry (a scene) drop out.
Two models: a similarity, and a rotation times per-axis scales of the reference's axes (a copy
stretched along the original's axes, then re-posed).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.registration.kernels import PointGrid

# (points of the reference used, iterations, trimming distances in reference voxels from, to):
# a few cheap steps on a small subset first, so that a wrong start is dropped early (ABORT)
STAGES = ((300, 3, 3.0, 1.5), (1000, 5, 1.5, 1.0), (2500, 3, 1.0, 0.6))
# a start whose subset is less present than this after the first and second stages is dropped
ABORT = (0.15, 0.2)
NORMAL_AGREEMENT = 0.5  # cosine between matched normals
MATCH = 0.75  # distance (reference voxels) at which a reference point counts as present


@dataclass(frozen=True)
class AxisMap:
    """``y = rotation @ (scales * (x - centre)) + offset``: reference point x to suspect y."""

    rotation: np.ndarray
    scales: np.ndarray
    centre: np.ndarray
    offset: np.ndarray

    @property
    def linear(self) -> np.ndarray:
        return self.rotation * self.scales[None, :]

    def apply(self, X: np.ndarray) -> np.ndarray:
        return (X - self.centre) @ self.linear.T + self.offset

    def matrix(self) -> np.ndarray:
        """(4, 4) reference -> suspect."""
        M = np.eye(4)
        M[:3, :3] = self.linear
        M[:3, 3] = self.offset - self.linear @ self.centre
        return M

    @classmethod
    def from_matrix(cls, M: np.ndarray, centre: np.ndarray) -> AxisMap:
        """The nearest map of this form to the affine ``M`` (reference -> suspect): per-axis
        scales the column norms, the rotation the polar factor of what is left."""
        L = M[:3, :3]
        scales = np.linalg.norm(L, axis=0)
        U, _, Vt = np.linalg.svd(L / scales[None, :])
        if np.linalg.det(U @ Vt) < 0:
            U[:, -1] = -U[:, -1]
        return cls(U @ Vt, scales, centre, M[:3, :3] @ centre + M[:3, 3])


def rodrigues(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class Fit:
    """The refined map, and what it explains: ``coverage`` the fraction of the reference's
    points present in the suspect, ``rmse`` the point-to-plane residual of those (reference
    radii), ``present`` (n,) bool which, ``matched`` (n,) the target point each present one
    was paired with (0 where absent)."""

    map: AxisMap
    coverage: float
    rmse: float
    present: np.ndarray
    matched: np.ndarray | None = None


@dataclass(frozen=True)
class Coarse:
    """A start after the first of the ``STAGES`` (:func:`first_stage`): its ``map`` (None when
    too few pairs remained) and the fraction of that stage's points present (``presence``),
    which :func:`refine` continues from."""

    start: AxisMap
    map: AxisMap | None
    presence: float


def first_stage(
    ref_points: np.ndarray,
    ref_normals: np.ndarray,
    tree: cKDTree,
    target_points: np.ndarray,
    target_normals: np.ndarray,
    start: AxisMap,
    voxel: float,
    axes: bool,
) -> Coarse:
    """The first, cheapest stage of :func:`refine` alone: the same map and presence that
    :func:`refine` reaches after it (so several starts can be compared before any is
    continued)."""
    X_all = np.asarray(ref_points, np.float64)
    NX_all = np.asarray(ref_normals, np.float64)
    count, iterations, first, last = STAGES[0]
    rows = _order(len(X_all))[:count]
    X, NX = X_all[rows], NX_all[rows]
    m = _iterate(start, X, NX, tree, target_points, target_normals, voxel,
                 np.geomspace(first, last, iterations), axes)  # fmt: skip
    if m is None:
        return Coarse(start, None, 0.0)
    keep = _pairs(m, X, NX, tree, target_normals, last * voxel)[4]
    return Coarse(start, m, float(np.mean(keep)))


def refine(
    ref_points: np.ndarray,
    ref_normals: np.ndarray,
    tree: cKDTree,
    target_points: np.ndarray,
    target_normals: np.ndarray,
    start: AxisMap,
    voxel: float,
    radius: float,
    axes: bool,
    coarse: Coarse | None = None,
    known: Callable[[AxisMap], bool] | None = None,
) -> Fit:
    """Refine ``start`` (reference -> suspect) by trimmed point-to-plane ICP; ``voxel`` and
    ``radius`` in reference units; ``axes``: per-axis scales (else one scale). ``coarse``:
    ``start``'s :func:`first_stage`, already run (continued from, not repeated). ``known``:
    asked after each stage but the last whether the map reached is an alignment already
    refined and refused (the rest of the refinement would be a start of it); if so the
    refinement stops there, as a start dropped at ``ABORT`` does (infinite residual)."""
    X_all = np.asarray(ref_points, np.float64)
    NX_all = np.asarray(ref_normals, np.float64)
    m = start
    order = _order(len(X_all))
    for stage, (count, iterations, first, last) in enumerate(STAGES):
        rows = order if count is None else order[:count]
        X, NX = X_all[rows], NX_all[rows]
        if stage == 0 and coarse is not None:
            stepped, presence = coarse.map, coarse.presence
        else:
            stepped = _iterate(m, X, NX, tree, target_points, target_normals, voxel,
                               np.geomspace(first, last, iterations), axes)  # fmt: skip
            presence = None
        if stepped is None:
            return Fit(start, 0.0, np.inf, np.zeros(len(X_all), bool))
        m = stepped
        if stage < len(STAGES) - 1:
            if presence is None:
                presence = float(np.mean(_pairs(m, X, NX, tree, target_normals, last * voxel)[4]))
            if presence < ABORT[stage] or (known is not None and known(m)):
                return Fit(m, presence, np.inf, np.zeros(len(X_all), bool))
    X, NX = X_all, NX_all
    y, n, _, _, keep, idx = _pairs(m, X, NX, tree, target_normals, MATCH * voxel)
    r = row_dot(n, y - target_points[idx])
    unit = float(np.cbrt(abs(np.linalg.det(m.linear))))
    rmse = float(np.sqrt(np.mean(r[keep] ** 2))) / unit / radius if np.any(keep) else np.inf
    return Fit(m, float(np.mean(keep)), rmse, keep, idx)


@functools.lru_cache(maxsize=16)
def _order(n: int) -> np.ndarray:
    """``np.random.default_rng(0).permutation(n)``, the order in which the stages take the
    reference's points, made once per reference size (read-only)."""
    out = np.random.default_rng(0).permutation(n)
    out.flags.writeable = False
    return out


def _iterate(
    m: AxisMap, X, NX, tree, target_points, target_normals, voxel, steps, axes
) -> AxisMap | None:
    """Gauss-Newton steps of the trimmed point-to-plane problem, one per trimming distance;
    None if too few pairs remain. The row sums and cross products are written out per
    component (:func:`row_dot`, :func:`_cross_into`): numpy's ``sum(axis=1)`` and ``cross`` on
    (k, 3) rows cost several times the arithmetic, and add in the same order."""
    for tau in steps:
        y, n, x_c, z, keep, idx = _pairs(m, X, NX, tree, target_normals, tau * voxel)
        if np.count_nonzero(keep) < 12:
            return None
        rows = np.flatnonzero(keep)  # one pass over the mask, not one per array
        y, n, x_c, z = y[rows], n[rows], x_c[rows], z[rows]
        r = row_dot(n, y - target_points[idx[rows]])
        J = np.empty((len(r), 9 if axes else 7))
        _cross_into(z, n, J)
        if axes:
            J[:, 3:6] = (n @ m.rotation) * m.scales[None, :] * x_c
            J[:, 6:9] = n
        else:
            J[:, 3] = row_dot(n, z)
            J[:, 4:7] = n
        scale = np.sqrt(np.mean(J**2, axis=0)) + 1e-300
        Js = J / scale
        delta = -np.linalg.solve(Js.T @ Js + 1e-9 * len(r) * np.eye(J.shape[1]), Js.T @ r) / scale
        w = delta[:3]
        if axes:
            d, dt = delta[3:6], delta[6:9]
        else:
            d, dt = np.full(3, delta[3]), delta[4:7]
        m = AxisMap(rodrigues(w) @ m.rotation, m.scales * (1.0 + d), m.centre, m.offset + dt)
    return m


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) row dot products of (k, 3) ``a`` and ``b``: ``np.sum(a * b, axis=1)``, the same
    sum in the same order (x + y, then + z)."""
    p = a * b
    return p[:, 0] + p[:, 1] + p[:, 2]


def _cross_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out[:, :3] = np.cross(a, b)`` for (k, 3) rows: numpy's own formula per component
    (``a1 * b2 - a2 * b1``, ...), so the same values."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0


def _pairs(m: AxisMap, X, NX, tree, TN, tau_ref):
    """Mapped points y, their matched target normals, centred inputs, z = y - offset, which pairs
    count (within ``tau_ref`` reference units, normals agreeing), and the matched indices."""
    L = m.linear
    x_c = X - m.centre
    z = x_c @ L.T
    y = z + m.offset
    unit = float(np.cbrt(abs(np.linalg.det(L))))
    found, idx = nearest(tree, y, tau_ref * unit)
    mapped_normals = NX @ np.linalg.inv(L)
    mapped_normals /= np.maximum(np.sqrt(row_dot(mapped_normals, mapped_normals)), 1e-300)[:, None]
    n = TN[idx]
    keep = found & (row_dot(n, mapped_normals) >= NORMAL_AGREEMENT)
    return y, n, x_c, z, keep, idx


GRID_TREES = 4  # targets whose grids are kept (the suspect's and a reference's: a few at a time)
_GRIDS: dict[int, tuple[cKDTree, dict[int, PointGrid]]] = {}


def nearest(tree: cKDTree, y: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Which rows of ``y`` have a point of ``tree`` within ``bound`` (squared distance below
    ``bound`` squared), and that nearest point's row (0 where none): what
    ``tree.query(y, distance_upper_bound=bound)`` answers, found on a uniform grid of the
    tree's points with cells of one to two ``bound`` (:class:`kernels.PointGrid`, made once
    per tree and cell size). Rows the grid leaves in doubt (a second point or the bound within
    a relative 1e-9 of the nearest distance, where only the tree's search order decides a
    tie) are asked of the tree itself, so the answer is the tree's on every row
    (tests/test_registration_speedups.py; CPU in bench/scan/ICP_AB.md)."""
    level = int(np.floor(np.log2(2.0 * bound))) if bound > 0 and np.isfinite(bound) else None
    if level is None or len(y) == 0:
        dist, idx = tree.query(y, distance_upper_bound=bound)
        found = np.isfinite(dist)
        return found, np.where(found, idx, 0)
    entry = _GRIDS.get(id(tree))
    if entry is None or entry[0] is not tree:
        if len(_GRIDS) >= GRID_TREES:
            del _GRIDS[next(iter(_GRIDS))]
        entry = _GRIDS[id(tree)] = (tree, {})
    grids = entry[1]
    grid = grids.get(level)
    if grid is None:
        grid = grids[level] = _grid(np.asarray(tree.data), level)
    idx, found, doubt = grid.nearest(y, bound)
    if doubt.any():
        rows = np.flatnonzero(doubt)
        dist, j = tree.query(y[rows], distance_upper_bound=bound)
        found[rows] = np.isfinite(dist)
        idx[rows] = np.where(found[rows], j, 0)
    return found, idx


def _grid(points: np.ndarray, level: int) -> PointGrid:
    """A grid of cell ``2**level`` (one to two query bounds), coarser while it would have more
    than eight cells a point (a sparse or far-flung target)."""
    extent = np.ptp(points, axis=0) if len(points) else np.zeros(3)
    while np.prod(np.floor(extent / 2.0**level) + 1) > 8 * len(points) + 4096:
        level += 1
    return PointGrid(points, 2.0**level)
