"""MSDM (Lavoué et al. 2006, "Perceptually driven 3D distance metrics with application to
watermarking") of a marked copy against its original, on their shared connectivity.

What a perceptual metric adds to SNR: at equal SNR a mark spread over smaller cells moves the
surface at a higher frequency, which curvature sees and RMS does not. Per vertex: mean curvature
magnitude (cotangent Laplacian over a third of the incident face area); per vertex of the
original, Gaussian-weighted statistics (sigma = h / 2, cut at h) of both copies' curvatures over
the original's vertices within ``h`` (Euclidean, a fraction of the bbox diagonal);
L = (0.4 Lc^3 + 0.4 Lcontrast^3 + 0.2 Lstructure^3)^(1/3), MSDM = mean(L^3)^(1/3) in [0, 1].
Single scale; the copies share vertices and faces (a marked copy does), so no projection.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

EPS = 1e-12


def mean_curvature(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """|H| per vertex: half the cotangent Laplacian's norm over a third of the incident area."""
    n = len(V)
    rows, cols, vals = [], [], []
    area = np.zeros(n)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        a, b, c = V[F[:, i]], V[F[:, j]], V[F[:, k]]
        u, w = a - c, b - c  # the angle at c faces edge (a, b)
        cross = np.linalg.norm(np.cross(u, w), axis=1)
        cot = np.einsum("ij,ij->i", u, w) / np.maximum(cross, EPS)
        rows += [F[:, i], F[:, j]]
        cols += [F[:, j], F[:, i]]
        vals += [0.5 * cot, 0.5 * cot]
        area += np.bincount(F[:, i], cross / 6.0, n)  # each corner takes a third of the face
    W = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(n, n))  # fmt: skip
    L = sparse.diags(np.asarray(W.sum(axis=1)).ravel()) - W
    return 0.5 * np.linalg.norm(L @ V, axis=1) / np.maximum(area, EPS)


def msdm(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, radius: float = 0.005) -> float:
    """MSDM of ``V1`` against ``V0`` (same faces ``F``); ``radius`` a fraction of the diagonal."""
    h = radius * float(np.linalg.norm(np.ptp(V0, axis=0)))
    k0, k1 = mean_curvature(V0, F), mean_curvature(V1, F)
    D = cKDTree(V0).sparse_distance_matrix(cKDTree(V0), h, output_type="coo_matrix")
    keep = D.data > 0
    r = np.concatenate([D.row[keep], np.arange(len(V0))])
    c = np.concatenate([D.col[keep], np.arange(len(V0))])
    d = np.concatenate([D.data[keep], np.zeros(len(V0))])
    W = sparse.csr_matrix((np.exp(-(d**2) / (2 * (h / 2) ** 2)), (r, c)), shape=(len(V0),) * 2)
    s = np.asarray(W.sum(axis=1)).ravel()
    mu0, mu1 = (W @ k0) / s, (W @ k1) / s
    var0 = np.maximum((W @ k0**2) / s - mu0**2, 0.0)
    var1 = np.maximum((W @ k1**2) / s - mu1**2, 0.0)
    cov = (W @ (k0 * k1)) / s - mu0 * mu1
    sd0, sd1 = np.sqrt(var0), np.sqrt(var1)
    lc = np.abs(mu0 - mu1) / np.maximum(np.maximum(mu0, mu1), EPS)
    lcon = np.abs(sd0 - sd1) / np.maximum(np.maximum(sd0, sd1), EPS)
    lstr = np.abs(sd0 * sd1 - cov) / np.maximum(sd0 * sd1, EPS)
    local = (0.4 * lc**3 + 0.4 * lcon**3 + 0.2 * lstr**3) ** (1 / 3)
    return float(np.mean(local**3) ** (1 / 3))
