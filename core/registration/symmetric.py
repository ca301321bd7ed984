"""Descriptor correspondences widened by a symmetric original's rotations onto itself.

On a box or a CAD part every corner and crease looks like its symmetric images, so a suspect
keypoint's most similar reference keypoints are as often a symmetric image of the right one as
the right one: the correct correspondences split into one group per symmetry, each too small
for RANSAC's minimum support (why and what it bought: bench/leaks/BOX.md). Each
correspondence (p, q) is therefore also offered as (p, S q) for every rotation S of the
reference onto itself; the groups then agree on one pose (the true one composed with a
symmetry, which the scan reads in every symmetric pose anyway).
"""

from __future__ import annotations

import numpy as np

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
