"""One view of a sample at one size: the voxel-thinned points, their keypoints and descriptors.

Every length is a fixed fraction of ``size`` (the length the reference's RMS radius has in this
view's units, under the hypothesis the view stands for), so a copy at another scale, cropped or
in a scene, is described alike once the right size is tried.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.registration import descriptors, keypoints
from meshmark.core.registration.kernels import local_shape
from meshmark.core.registration.sampling import voxel_thin

VOXEL = 0.05  # voxel side of the thinned sample, in sizes
DESCRIPTOR_RADIUS = 0.22  # FPFH neighbourhood radius, in sizes
DESCRIPTOR_NEIGHBOURS = 48  # most neighbours an FPFH histogram reads
MAX_POINTS = 16_000  # most thinned points a view describes (a random subset beyond)


@dataclass(frozen=True, eq=False)
class View:
    """``size`` the length unit of the view; ``points``/``normals`` (n, 3) the thinned sample;
    ``keypoints`` (k, 3), ``descriptors`` (k, DIM) float32, ``kinds`` (k,) detector of each."""

    size: float
    points: np.ndarray
    normals: np.ndarray
    keypoints: np.ndarray
    descriptors: np.ndarray
    kinds: np.ndarray


def describe(
    points: np.ndarray, normals: np.ndarray, size: float, limit: int, seed: int = 0
) -> View:
    """The view of a sample (``points``, ``normals``) at ``size``, with at most ``limit``
    keypoints."""
    h = VOXEL * size
    keep = voxel_thin(points, h)
    if len(keep) > MAX_POINTS:
        keep = np.sort(np.random.default_rng(seed).choice(keep, MAX_POINTS, replace=False))
    P, N = points[keep], normals[keep]
    k = min(DESCRIPTOR_NEIGHBOURS, len(P))
    if len(P) < 2 * keypoints.DETECT_NEIGHBOURS:
        empty = np.zeros((0, 3))
        return View(size, P, N, empty, np.zeros((0, descriptors.DIM), np.float32),
                    np.zeros(0, np.int64))  # fmt: skip
    tree = cKDTree(P)
    # FPFH reads the neighbourhoods of the keypoints and of their neighbours: with few
    # keypoints for the sample's size, a fraction of it, queried apart; else all of it at once
    full = limit * k >= 3 * len(P)
    if full:
        dist, nbr = tree.query(P, k=k)
        near = nbr[:, : keypoints.DETECT_NEIGHBOURS]
    else:
        near = tree.query(P, k=keypoints.DETECT_NEIGHBOURS)[1]
    N, curv = local_shape(P, N, near)  # plane-fit normals: face normals tilt under noise
    found = keypoints.detect(P, N, near, h, limit, curv)
    if not full:
        dist, nbr = _descriptor_neighbours(tree, P, found.index, k)
    desc = descriptors.fpfh(P, N, nbr, dist, DESCRIPTOR_RADIUS * size, found.index)
    return View(size, P, N, P[found.index], desc, found.kind)


def _descriptor_neighbours(
    tree: cKDTree, P: np.ndarray, centres: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(dist, nbr) (n, k): the ``k`` nearest neighbours of the rows FPFH reads (the centres and
    their neighbours), the other rows empty (index n): a fraction of the sample (a third to a
    half), not all of it, is queried at the descriptor's ``k``."""
    n = len(P)
    dist = np.full((n, k), np.inf)
    nbr = np.full((n, k), n, np.int64)
    if len(centres) == 0:
        return dist, nbr
    d, j = tree.query(P[centres], k=k)
    dist[centres], nbr[centres] = d, j
    rest = np.zeros(n, bool)
    rest[j.ravel()] = True
    rest[centres] = False
    rows = np.flatnonzero(rest)
    if len(rows):
        dist[rows], nbr[rows] = tree.query(P[rows], k=k)
    return dist, nbr
