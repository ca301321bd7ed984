"""Rotations of the whitened suspect settled onto the whitened reference.

Whitening turns an axis-scaled (affine) copy of the whole original into a rotated one, about
the whitened origin. The rotation search (``align.whitened_starts``) tries a fixed set of
seeded rotations, so the true one can lie far from every seed (a third of a turn), where the
landing distance that ranks them no longer tells it from a wrong one and ICP does not reach it.
Each seed is therefore first settled: rotation-only ICP in the whitened frames (pairs the
reference's probe points with their nearest whitened suspect points, Kabsch without
translation), a handful of cheap iterations on fifty points. Seeds in the basin of the
true rotation settle onto it, or near enough for the refinement to finish; the settled
rotations are then ranked again and the distinct ones kept (bench/leaks/LEAKS_S12.md).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

SETTLE_ITERATIONS = 12
SETTLE_REACH = 1.0  # whitened units (the whitened shape's RMS radius is sqrt(3)): pairs
# farther apart are left out of a step (a seed a third of a turn off has few pairs nearer)
DISTINCT_DEGREES = 10.0  # settled rotations nearer one another than this are one


def settled(tree: cKDTree, white_ref: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(r, 3, 3) each rotation of ``Q`` (whitened suspect -> whitened reference; the
    reference's points land on the suspect as ``white_ref @ q``) moved by
    ``SETTLE_ITERATIONS`` rotation-only ICP steps; a rotation whose landed points have fewer
    than three pairs within ``SETTLE_REACH`` stays where it is."""
    out = np.array(Q, np.float64, copy=True)
    for _ in range(SETTLE_ITERATIONS):
        landed = np.einsum("pi,rij->rpj", white_ref, out)
        d, idx = tree.query(landed.reshape(-1, 3), distance_upper_bound=SETTLE_REACH)
        ok = np.isfinite(d).reshape(len(out), -1)
        paired = tree.data[np.where(ok.ravel(), idx, 0)].reshape(len(out), -1, 3)
        # q minimising |white_ref @ q - paired| over each rotation's pairs (Kabsch, no shift)
        H = np.einsum("pi,rp,rpj->rij", white_ref, ok.astype(np.float64), paired)
        U, _, Vt = np.linalg.svd(H)
        flip = np.sign(np.linalg.det(U @ Vt))
        U[:, :, 2] *= flip[:, None]
        moved = ok.sum(axis=1) >= 3
        out[moved] = (U @ Vt)[moved]
    return out


def distinct(Q: np.ndarray, order: np.ndarray, count: int) -> list[int]:
    """Indices into ``Q``, taken in ``order``, at most ``count``, each more than
    ``DISTINCT_DEGREES`` from every one already taken."""
    limit = np.cos(np.radians(DISTINCT_DEGREES))
    taken: list[int] = []
    for i in order:
        if all((np.trace(Q[i].T @ Q[j]) - 1.0) / 2.0 < limit for j in taken):
            taken.append(int(i))
            if len(taken) >= count:
                break
    return taken
