"""Fast point feature histograms (Rusu et al. 2009): a local descriptor invariant to rotation
and, its neighbourhood being a fixed fraction of the model's size, to scale.

Each point's simplified histogram (SPFH) bins three angles of the Darboux frame between it and
every neighbour (11 bins each); a keypoint's FPFH adds its neighbours' SPFH weighted by inverse
distance. The vector is returned square-rooted and unit-normalised (Hellinger), so that a dot
product compares two of them.
"""

from __future__ import annotations

import numba
import numpy as np

BINS = 11
DIM = 3 * BINS

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _spfh(P, N, nbr, dist, radius, needed, out):  # pragma: no cover - compiled
    n, k = nbr.shape
    for i in range(n):
        if not needed[i]:
            continue
        count = 0
        for jj in range(k):
            j = nbr[i, jj]
            if j >= n or j == i or dist[i, jj] > radius:
                continue
            d0 = P[j, 0] - P[i, 0]
            d1 = P[j, 1] - P[i, 1]
            d2 = P[j, 2] - P[i, 2]
            length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if length <= 0.0:
                continue
            d0 /= length
            d1 /= length
            d2 /= length
            a0, a1, a2 = N[i, 0], N[i, 1], N[i, 2]
            b0, b1, b2 = N[j, 0], N[j, 1], N[j, 2]
            angle1 = a0 * d0 + a1 * d1 + a2 * d2
            angle2 = b0 * d0 + b1 * d1 + b2 * d2
            if abs(angle1) < abs(angle2):  # the source is the point whose normal is nearer d
                a0, a1, a2, b0, b1, b2 = b0, b1, b2, a0, a1, a2
                d0, d1, d2 = -d0, -d1, -d2
                f3 = -angle2
            else:
                f3 = angle1
            v0 = d1 * a2 - d2 * a1
            v1 = d2 * a0 - d0 * a2
            v2 = d0 * a1 - d1 * a0
            vn = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            if vn <= 1e-12:
                continue
            v0 /= vn
            v1 /= vn
            v2 /= vn
            w0 = a1 * v2 - a2 * v1
            w1 = a2 * v0 - a0 * v2
            w2 = a0 * v1 - a1 * v0
            f2 = v0 * b0 + v1 * b1 + v2 * b2
            f1 = np.arctan2(w0 * b0 + w1 * b1 + w2 * b2, a0 * b0 + a1 * b1 + a2 * b2)
            h1 = min(BINS - 1, max(0, int(BINS * (f1 + np.pi) / (2.0 * np.pi))))
            h2 = min(BINS - 1, max(0, int(BINS * (f2 + 1.0) * 0.5)))
            h3 = min(BINS - 1, max(0, int(BINS * (f3 + 1.0) * 0.5)))
            out[i, h1] += 1.0
            out[i, BINS + h2] += 1.0
            out[i, 2 * BINS + h3] += 1.0
            count += 1
        if count > 0:
            for b in range(3 * BINS):
                out[i, b] /= count


@_jit
def _fpfh(S, nbr, dist, radius, centres, out):  # pragma: no cover - compiled
    n, k = nbr.shape
    for c in range(centres.shape[0]):
        i = centres[c]
        total = 0.0
        for jj in range(k):
            j = nbr[i, jj]
            if j >= n or j == i or dist[i, jj] > radius or dist[i, jj] <= 0.0:
                continue
            w = 1.0 / dist[i, jj]
            total += w
            for b in range(3 * BINS):
                out[c, b] += w * S[j, b]
        norm = 0.0
        for b in range(3 * BINS):
            value = S[i, b] + (out[c, b] / total if total > 0 else 0.0)
            value = np.sqrt(value)
            out[c, b] = value
            norm += value * value
        if norm > 0:
            norm = np.sqrt(norm)
            for b in range(3 * BINS):
                out[c, b] /= norm


def fpfh(
    points: np.ndarray,
    normals: np.ndarray,
    nbr: np.ndarray,
    dist: np.ndarray,
    radius: float,
    centres: np.ndarray,
) -> np.ndarray:
    """(len(centres), DIM) float32 descriptors of ``centres`` (indices into ``points``) from the
    k-nearest-neighbour lists ``nbr``/``dist`` (n, k) (a missing neighbour has index n), using the
    neighbours within ``radius``."""
    P = np.ascontiguousarray(points, np.float64)
    N = np.ascontiguousarray(normals, np.float64)
    nbr = np.ascontiguousarray(nbr, np.int64)
    dist = np.ascontiguousarray(dist, np.float64)
    S = np.zeros((len(P), DIM))
    centres = np.ascontiguousarray(centres, np.int64)
    needed = np.zeros(len(P) + 1, np.bool_)  # the centres and their neighbours (n: none)
    needed[nbr[centres].ravel()] = True
    needed[centres] = True
    _spfh(P, N, nbr, dist, float(radius), needed, S)
    out = np.zeros((len(centres), DIM))
    _fpfh(S, nbr, dist, float(radius), centres, out)
    return out.astype(np.float32)
