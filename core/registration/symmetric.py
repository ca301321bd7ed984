"""Descriptor correspondences widened by a symmetric original's rotations onto itself.

On a box or a CAD part every corner and crease looks like its symmetric images, so a suspect
keypoint's most similar reference keypoints are as often a symmetric image of the right one as
the right one: the correct correspondences split into one group per symmetry, each too small
for RANSAC's minimum support (why and what it bought: bench/leaks/BOX.md). Each
correspondence (p, q) is therefore also offered as (p, S q) for every rotation S of the
reference onto itself; the groups then agree on one pose (the true one composed with a
symmetry, which the scan reads in every symmetric pose anyway).

A suspect that is only a part of an asymmetric original may itself be nearly symmetric (the
L-bracket's plate, an L whose arms a crop left about equal): it then fits the original turned
over as well as in its true pose, and RANSAC may propose only the turned one. :func:`part_turns`
gives each accepted alignment's part turned onto itself, for the scan to refine and read too.
"""

from __future__ import annotations

import numpy as np

from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import Reference
from meshmark.core.registration.symmetry import candidate_rotations, signed_permutations

MAX_WIDENED = 1000  # most correspondences after widening (RANSAC's pair matrices are m x m)


def rigid_rotations(symmetries: np.ndarray | None) -> np.ndarray:
    """(r, 4, 4) the rotations among a reference's self-maps (its axis maps left out)."""
    if symmetries is None or len(symmetries) == 0:
        return np.zeros((0, 4, 4))
    S = np.asarray(symmetries, np.float64).reshape(-1, 4, 4)
    L = S[:, :3, :3]
    rigid = np.max(np.abs(L @ np.transpose(L, (0, 2, 1)) - np.eye(3)), axis=(1, 2)) < 0.02
    return S[rigid]


def widen(
    i_s: np.ndarray, targets: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(suspect indices, target points) of the correspondences ``i_s`` -> ``targets`` (m, 3),
    most similar first, each repeated under every rotation in ``rotations`` (r, 4, 4); the most
    similar ``MAX_WIDENED // (r + 1)`` kept when there are more."""
    if len(rotations) == 0:
        return i_s, targets
    keep = max(1, MAX_WIDENED // (len(rotations) + 1))
    i_s, targets = i_s[:keep], targets[:keep]
    images = [targets] + [targets @ S[:3, :3].T + S[:3, 3] for S in rotations]
    return np.tile(i_s, len(images)), np.concatenate(images)


MIN_PART_POINTS = 100  # suspect points on the reference, for a part's turns to be tried
PART_POINTS = 4000  # of the suspect's sample, at most, for the part's principal axes


def part_turns(
    reference: Reference, points: np.ndarray, matrix: np.ndarray, normals: np.ndarray | None = None
) -> list[np.ndarray]:
    """(suspect -> reference matrices) the alignment ``matrix`` (4, 4) composed with each turn
    of the suspect's registered part onto itself: a part that is nearly symmetric (a plate cut
    off an L-bracket, an L with its arms cut about equal) registers as well turned over as in
    the true pose, the true one may be the turned one, and only one holds the key's cells.
    The part: the suspect's sample ``points`` (n, 3) that ``matrix`` lays on the reference.
    Its turns: the half-turns about its principal axes (and their permutations where moments
    are equal, :func:`meshmark.core.registration.symmetry.candidate_rotations`) about its
    centroid; and, with ``normals`` (n, 3), the same about the axes of its normals' second
    moments (a crop cuts a CAD part's faces, it does not tilt them) and the centre of its
    bounding box in those axes (a crop moves the centroid, seldom every extent).
    [] when fewer than ``MIN_PART_POINTS`` lie on the reference. Starts, to be refined and
    gated like any other (bench/leaks/SYMMETRIC_PARTS.md)."""
    P = np.asarray(points, np.float64)
    N = None if normals is None else np.asarray(normals, np.float64)
    if len(P) > PART_POINTS:
        rows = np.random.default_rng(0).choice(len(P), PART_POINTS, replace=False)
        P = P[rows]
        N = None if N is None else N[rows]
    A = np.asarray(matrix, np.float64)
    Y = P @ A[:3, :3].T + A[:3, 3]
    on = np.isfinite(reference.tree.query(
        Y, distance_upper_bound=2.0 * VOXEL * reference.radius)[0])  # fmt: skip
    Y = Y[on]
    if len(Y) < MIN_PART_POINTS:
        return []
    centre, rotations = candidate_rotations(Y)
    frames = [(centre, rotations)]
    if N is not None:
        L = A[:3, :3] / np.cbrt(abs(np.linalg.det(A[:3, :3])))
        M = N[on] @ L.T
        vals, vecs = np.linalg.eigh(M.T @ M / len(M))
        U = Y @ vecs
        middle = 0.5 * (U.min(axis=0) + U.max(axis=0)) @ vecs.T
        frames.append((middle, signed_permutations(vals, vecs)))
    out = []
    for c, turns in frames:
        for R in turns:
            Q = np.eye(4)
            Q[:3, :3] = R
            Q[:3, 3] = c - R @ c
            out.append(Q @ A)
    return out
