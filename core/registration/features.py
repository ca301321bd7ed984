"""One view of a sample at one size: the voxel-thinned points, their keypoints and descriptors.

Each keypoint is described twice: FPFH at ``DESCRIPTOR_RADIUS`` on the thinned sample, and
"wide" FPFH at ``WIDE`` times that radius on the sample thinned at ``WIDE`` times the voxel (the
same neighbour count then covers the wider support, at the same cost). On shapes made of flat
faces and straight creases the fine descriptor cannot tell points along one crease apart; the
wide one reaches the crease's ends. RANSAC runs on the correspondences of each apart
(:func:`correspondences`), so the fine descriptors' hypotheses are still offered
(bench/leaks/CAD_DESCRIPTORS.md measures both).

Every length is a fixed fraction of ``size`` (the length the reference's RMS radius has in this
view's units, under the hypothesis the view stands for), so a copy at another scale, cropped or
in a scene, is described alike once the right size is tried.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshmark.core.registration import descriptors, keypoints, neighbours, ransac
from meshmark.core.registration.kernels import local_shape
from meshmark.core.registration.sampling import voxel_thin

VOXEL = 0.05  # voxel side of the thinned sample, in sizes
DESCRIPTOR_RADIUS = 0.22  # FPFH neighbourhood radius, in sizes
DESCRIPTOR_NEIGHBOURS = 48  # most neighbours an FPFH histogram reads
MAX_POINTS = 16_000  # most thinned points a view describes (a random subset beyond)
WIDE = 2.0  # the wide descriptor's voxel and radius, in multiples of the fine one's


@dataclass(frozen=True, eq=False)
class View:
    """``size`` the length unit of the view; ``points``/``normals`` (n, 3) the thinned sample;
    ``keypoints`` (k, 3), ``descriptors`` (k, DIM) float32, ``kinds`` (k,) detector of each;
    ``wide`` (k, DIM) float32 the wide descriptors (:func:`wide_fpfh`)."""

    size: float
    points: np.ndarray
    normals: np.ndarray
    keypoints: np.ndarray
    descriptors: np.ndarray
    kinds: np.ndarray
    wide: np.ndarray = field(default_factory=lambda: np.zeros((0, descriptors.DIM), np.float32))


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
        none = np.zeros((0, descriptors.DIM), np.float32)
        return View(size, P, N, empty, none, np.zeros(0, np.int64), none)
    # FPFH reads the neighbourhoods of the keypoints and of their neighbours: with few
    # keypoints for the sample's size, a fraction of it, queried apart; else all of it at once
    # (the grid search of :mod:`.neighbours`: cKDTree's answer, faster on a thinned sample)
    full = limit * k >= 3 * len(P)
    if full:
        dist, nbr = neighbours.nearest(P, None, k, h)
        near = nbr[:, : keypoints.DETECT_NEIGHBOURS]
    else:
        near = neighbours.nearest(P, None, keypoints.DETECT_NEIGHBOURS, h)[1]
    N, curv = local_shape(P, N, near)  # plane-fit normals: face normals tilt under noise
    found = keypoints.detect(P, N, near, h, limit, curv)
    if not full:
        dist, nbr = _descriptor_neighbours(P, found.index, k, h)
    desc = descriptors.fpfh(P, N, nbr, dist, DESCRIPTOR_RADIUS * size, found.index)
    wide = wide_fpfh(P, N, found.index, size)
    return View(size, P, N, P[found.index], desc, found.kind, wide)


def wide_fpfh(P: np.ndarray, N: np.ndarray, centres: np.ndarray, size: float) -> np.ndarray:
    """(len(centres), DIM) float32 FPFH of ``centres`` (indices into ``P``) at ``WIDE`` times the
    descriptor radius, on the sample thinned at ``WIDE`` times the voxel with the centres kept
    in it."""
    if len(centres) == 0:
        return np.zeros((0, descriptors.DIM), np.float32)
    spacing = WIDE * VOXEL * size
    keep = np.union1d(voxel_thin(P, spacing), centres)
    where = np.searchsorted(keep, centres)
    Pc, Nc = P[keep], N[keep]
    k = min(DESCRIPTOR_NEIGHBOURS, len(Pc))
    dist, nbr = _descriptor_neighbours(Pc, where, k, spacing)
    return descriptors.fpfh(Pc, Nc, nbr, dist, WIDE * DESCRIPTOR_RADIUS * size, where)


def correspondences(
    fine: np.ndarray, wide: np.ndarray, ref_fine: np.ndarray, ref_wide: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The sets of (i_suspect, i_reference) RANSAC is run on apart: :func:`ransac.correspondences`
    of the fine descriptors, and of the wide ones when both sides have them (a format-2
    reference has none: the fine set alone, as before). Apart, not united: the wide set's
    hypotheses are added to the fine set's, which stay what they were (united, the extra
    correspondences dilute RANSAC's draws: bench/leaks/CAD_DESCRIPTORS.md)."""
    out = [ransac.correspondences(fine, ref_fine)]
    if len(wide) == len(fine) and len(ref_wide) == len(ref_fine) and len(ref_wide) > 0:
        out.append(ransac.correspondences(wide, ref_wide))
    return out


def _descriptor_neighbours(
    P: np.ndarray, centres: np.ndarray, k: int, spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """(dist, nbr) (n, k): the ``k`` nearest neighbours of the rows FPFH reads (the centres and
    their neighbours), the other rows empty (index n): a fraction of the sample (a third to a
    half), not all of it, is queried at the descriptor's ``k`` (``spacing``: the sample's voxel
    side, for :func:`.neighbours.nearest`)."""
    n = len(P)
    dist = np.full((n, k), np.inf)
    nbr = np.full((n, k), n, np.int64)
    if len(centres) == 0:
        return dist, nbr
    d, j = neighbours.nearest(P, centres, k, spacing)
    dist[centres], nbr[centres] = d, j
    rest = np.zeros(n, bool)
    rest[j.ravel()] = True
    rest[centres] = False
    rows = np.flatnonzero(rest)
    if len(rows):
        dist[rows], nbr[rows] = neighbours.nearest(P, rows, k, spacing)
    return dist, nbr
