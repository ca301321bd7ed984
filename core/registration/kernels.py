"""Compiled loops of the keypoint detectors.

The paper's edge strength (docs/PAPER.md eqs. 1-21) on fixed-size sample neighbourhoods, in
one compiled pass: the formulas of :mod:`meshmark.core.paper.moments` and
:mod:`meshmark.core.paper.edges` (local frame, moment-preserving two-point fit, two planes, ES),
which build every neighbourhood's arrays in numpy and cost several times more on a sample; the
frame's first axis comes from a closed-form 2 x 2 eigenvector in the tangent plane instead of a
3 x 3 eigensolver (tests/test_core_registration.py checks the two agree)."""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _edge_strength(P, N, nbr, spacing, es, valid):  # pragma: no cover - compiled
    n, k = nbr.shape
    for i in range(n):
        z = np.zeros(3)
        c = np.zeros(3)
        for a in range(k):
            j = nbr[i, a]
            for d in range(3):
                z[d] += N[j, d]
                c[d] += P[j, d]
        zn = np.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
        valid[i] = False
        es[i] = 0.0
        if zn <= 0:
            continue
        z /= zn
        c /= k
        # the tangent direction in which the normals vary most: the top eigenvector of their
        # tangential covariance, which lies in the tangent plane (closed form in a basis of it)
        h = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        dot = h[0] * z[0] + h[1] * z[1] + h[2] * z[2]
        e1 = h - dot * z
        e1 /= np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        e2 = np.array([z[1] * e1[2] - z[2] * e1[1], z[2] * e1[0] - z[0] * e1[2],
                       z[0] * e1[1] - z[1] * e1[0]])  # fmt: skip
        caa = cab = cbb = 0.0
        for a in range(k):
            j = nbr[i, a]
            ta = N[j, 0] * e1[0] + N[j, 1] * e1[1] + N[j, 2] * e1[2]
            tb = N[j, 0] * e2[0] + N[j, 1] * e2[1] + N[j, 2] * e2[2]
            caa += ta * ta
            cab += ta * tb
            cbb += tb * tb
        if caa + cbb > 0:
            theta = 0.5 * np.arctan2(2.0 * cab, caa - cbb)
            x = np.cos(theta) * e1 + np.sin(theta) * e2
        else:  # flat: no preferred direction, any tangent (the paper profile's helper)
            x = e1
        skew = 0.0
        for a in range(k):
            j = nbr[i, a]
            s = (P[j, 0] - c[0]) * x[0] + (P[j, 1] - c[1]) * x[1] + (P[j, 2] - c[2]) * x[2]
            skew += s * s * s
        if skew < 0:
            x = -x
        y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2],
                      z[0] * x[1] - z[1] * x[0]])  # fmt: skip
        m_xy = m_yz = m_zx = m_xyz = scale = 0.0
        positive = negative = 0.0
        for a in range(k):
            j = nbr[i, a]
            r0, r1, r2 = P[j, 0] - c[0], P[j, 1] - c[1], P[j, 2] - c[2]
            lx = r0 * x[0] + r1 * x[1] + r2 * x[2]
            ly = r0 * y[0] + r1 * y[1] + r2 * y[2]
            lz = r0 * z[0] + r1 * z[1] + r2 * z[2]
            m_xy += lx * ly
            m_yz += ly * lz
            m_zx += lz * lx
            m_xyz += lx * ly * lz
            scale += lx * lx + ly * ly + lz * lz
            positive += (lx > 0) + (ly > 0) + (lz > 0)
            negative += (lx < 0) + (ly < 0) + (lz < 0)
        m_xy /= k
        m_yz /= k
        m_zx /= k
        m_xyz /= k
        scale /= k
        prod = m_xy * m_yz * m_zx
        if not abs(prod) > 1e-12 * max(scale, 1e-300) ** 3:
            continue
        cc = m_xyz * m_xyz / prod + 2.0  # eq. (13)
        disc = cc * cc - 4.0
        if not disc > 0:
            continue
        root = np.sqrt(disc)
        kk = (cc + root) / 2.0 if positive >= negative else (cc - root) / 2.0  # eqs. (14)-(16)
        if not (kk > 0 and abs(1.0 - kk) > 1e-6):
            continue
        v1 = np.array([m_xyz / (m_yz * (1.0 - kk)), m_xyz / (m_zx * (1.0 - kk)),
                       m_xyz / (m_xy * (1.0 - kk))])  # eq. (12)  # fmt: skip
        if not (np.isfinite(v1[0]) and np.isfinite(v1[1]) and np.isfinite(v1[2])):
            continue
        w1 = c + v1[0] * x + v1[1] * y + v1[2] * z  # world
        w2 = c - kk * (v1[0] * x + v1[1] * y + v1[2] * z)  # eq. (9)
        s1 = np.zeros(3)
        s2 = np.zeros(3)
        c1 = 0
        for a in range(k):  # eq. (17): the nearer representative point
            j = nbr[i, a]
            d1 = d2 = 0.0
            for d in range(3):
                d1 += (P[j, d] - w1[d]) ** 2
                d2 += (P[j, d] - w2[d]) ** 2
            if d1 <= d2:
                s1 += N[j]
                c1 += 1
            else:
                s2 += N[j]
        if c1 == 0 or c1 == k:
            continue
        l1 = np.sqrt(s1[0] ** 2 + s1[1] ** 2 + s1[2] ** 2)
        l2 = np.sqrt(s2[0] ** 2 + s2[1] ** 2 + s2[2] ** 2)
        if not (l1 > 0 and l2 > 0):
            continue
        n1 = s1 / l1  # eq. (18)
        n2 = s2 / l2
        h1 = (n1[0] * (P[i, 0] - w1[0]) + n1[1] * (P[i, 1] - w1[1])
              + n1[2] * (P[i, 2] - w1[2])) / spacing  # eqs. (19), (20)  # fmt: skip
        h2 = (n2[0] * (P[i, 0] - w2[0]) + n2[1] * (P[i, 1] - w2[1])
              + n2[2] * (P[i, 2] - w2[2])) / spacing  # fmt: skip
        a1, a2 = abs(h1), abs(h2)
        es[i] = 0.5 * (a1 + a2) * np.exp(-abs(a1 - a2))  # eq. (21)
        valid[i] = True


def edge_strength(
    points: np.ndarray, normals: np.ndarray, nbr: np.ndarray, spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """(n,) ES of every point over its neighbourhood ``nbr`` (n, k) (itself included), plane
    distances in units of ``spacing``; (n,) whether the fit is valid."""
    n = len(points)
    es = np.zeros(n)
    valid = np.zeros(n, np.bool_)
    _edge_strength(np.ascontiguousarray(points, np.float64),
                   np.ascontiguousarray(normals, np.float64),
                   np.ascontiguousarray(nbr, np.int64), float(spacing), es, valid)  # fmt: skip
    return es, valid


@_jit
def _local_shape(P, N, nbr, normals, variation):  # pragma: no cover - compiled
    n, k = nbr.shape
    for i in range(n):
        c = np.zeros(3)
        o = np.zeros(3)
        for a in range(k):
            c += P[nbr[i, a]]
            o += N[nbr[i, a]]
        c /= k
        C = np.zeros((3, 3))
        for a in range(k):
            d = P[nbr[i, a]] - c
            for r in range(3):
                for s in range(3):
                    C[r, s] += d[r] * d[s]
        trace = C[0, 0] + C[1, 1] + C[2, 2]
        normals[i] = N[i]
        variation[i] = 0.0
        if not trace > 0:
            continue
        # smallest eigenvalue of a symmetric 3 x 3 matrix, trigonometric closed form
        q = trace / 3.0
        p1 = C[0, 1] ** 2 + C[0, 2] ** 2 + C[1, 2] ** 2
        p2 = (C[0, 0] - q) ** 2 + (C[1, 1] - q) ** 2 + (C[2, 2] - q) ** 2 + 2.0 * p1
        p = np.sqrt(p2 / 6.0)
        if p <= 1e-12 * q:
            variation[i] = 1.0 / 3.0
            continue
        B = (C - q * np.eye(3)) / p
        det = (B[0, 0] * (B[1, 1] * B[2, 2] - B[1, 2] * B[2, 1])
               - B[0, 1] * (B[1, 0] * B[2, 2] - B[1, 2] * B[2, 0])
               + B[0, 2] * (B[1, 0] * B[2, 1] - B[1, 1] * B[2, 0]))  # fmt: skip
        half_det = min(1.0, max(-1.0, det / 2.0))
        phi = np.arccos(half_det) / 3.0
        smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        variation[i] = max(smallest, 0.0) / trace
        # its eigenvector: the largest cross product of two rows of C - smallest I
        A = C - smallest * np.eye(3)
        best = 0.0
        v = np.zeros(3)
        for r1, r2 in ((0, 1), (0, 2), (1, 2)):
            x = np.array([A[r1, 1] * A[r2, 2] - A[r1, 2] * A[r2, 1],
                          A[r1, 2] * A[r2, 0] - A[r1, 0] * A[r2, 2],
                          A[r1, 0] * A[r2, 1] - A[r1, 1] * A[r2, 0]])  # fmt: skip
            size = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
            if size > best:
                best = size
                v = x
        if best > 0:
            v /= np.sqrt(best)
            if v[0] * o[0] + v[1] * o[1] + v[2] * o[2] < 0:  # outward, as the faces are wound
                v = -v
            normals[i] = v


def local_shape(
    points: np.ndarray, normals: np.ndarray, nbr: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per neighbourhood ``nbr`` (n, k): the plane-fit normal (the covariance's smallest
    eigenvector, oriented as the face normals ``normals`` around it: noise that tilts single
    faces barely moves it) and the surface variation (smallest eigenvalue over their sum: 0 on
    a plane, 1/3 at most)."""
    n = len(points)
    out_n = np.zeros((n, 3))
    out_v = np.zeros(n)
    _local_shape(np.ascontiguousarray(points, np.float64),
                 np.ascontiguousarray(normals, np.float64),
                 np.ascontiguousarray(nbr, np.int64), out_n, out_v)  # fmt: skip
    return out_n, out_v


@_jit
def _box_gap2(v, lo, cell, ix, iy, iz):  # pragma: no cover - compiled
    """Squared distance from ``v`` to cell (ix, iy, iz) (0 inside)."""
    s = 0.0
    for d, i in ((0, ix), (1, iy), (2, iz)):
        low = lo[d] + i * cell
        e = low - v[d] if v[d] < low else v[d] - (low + cell)
        if e > 0:
            s += e * e
    return s


@_jit
def _grid_nearest(
    Y, P, order, starts, lo, cell, dims, bound2, reach, margin, idx, found, doubt
):  # pragma: no cover - compiled
    nx, ny, nz = dims[0], dims[1], dims[2]
    span = np.empty(6, np.int64)
    for i in range(Y.shape[0]):
        idx[i] = 0
        found[i] = False
        doubt[i] = False
        v = Y[i]
        if not (np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])):
            doubt[i] = True
            continue
        for d, c in ((0, nx), (1, ny), (2, nz)):
            f = np.floor((v[d] - reach - lo[d]) / cell)
            g = np.floor((v[d] + reach - lo[d]) / cell)
            span[2 * d] = 0 if f < 0 else (c if f >= c else int(f))
            span[2 * d + 1] = -1 if g < 0 else (c - 1 if g >= c - 1 else int(g))
        # the cells nearest first: the query's own (clamped), then the rest of the block,
        # each skipped when even its nearest corner is farther than the best so far
        best = bound2 + margin
        second = np.inf
        at = -1
        for sweep in range(2):
            for ix in range(span[0], span[1] + 1):
                for iy in range(span[2], span[3] + 1):
                    for iz in range(span[4], span[5] + 1):
                        gap = _box_gap2(v, lo, cell, ix, iy, iz)
                        if (gap == 0.0) != (sweep == 0):
                            continue
                        if gap > best + margin:
                            continue
                        c = (ix * ny + iy) * nz + iz
                        for k in range(starts[c], starts[c + 1]):
                            e = v[0] - P[k, 0]
                            s = e * e
                            e = v[1] - P[k, 1]
                            s += e * e
                            e = v[2] - P[k, 2]
                            s += e * e
                            if s < best:
                                second = best
                                best = s
                                at = k
                            elif s < second:
                                second = s
        if at >= 0 and best < bound2:
            found[i] = True
            idx[i] = order[at]
        if at >= 0 and (abs(best - bound2) <= margin or second - best <= margin):
            doubt[i] = True


class PointGrid:
    """A uniform grid of a point set for the exact nearest point within a bound: cells of side
    ``cell``, the points sorted by cell (``order`` their original rows, ``starts`` every cell's
    first row in that order, cells in x, y, z row-major order)."""

    def __init__(self, points: np.ndarray, cell: float) -> None:
        P = np.ascontiguousarray(points, np.float64)
        self.lo = P.min(axis=0)
        self.cell = float(cell)
        self.dims = np.floor((P.max(axis=0) - self.lo) / self.cell).astype(np.int64) + 1
        ijk = np.minimum(np.floor((P - self.lo) / self.cell).astype(np.int64), self.dims - 1)
        key = (ijk[:, 0] * self.dims[1] + ijk[:, 1]) * self.dims[2] + ijk[:, 2]
        self.order = np.argsort(key, kind="stable")
        self.points = np.ascontiguousarray(P[self.order])
        self.starts = np.searchsorted(key[self.order], np.arange(int(np.prod(self.dims)) + 1))
        self.scale = float(np.max(np.abs(P))) if len(P) else 0.0

    def nearest(self, Y: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each row of ``Y`` (q, 3): the row of the nearest point whose squared distance
        (summed over x, y, z in that order, as scipy's cKDTree sums it) is below ``bound``
        squared (0 where none, the second array False), and ``doubt``: rows where a second
        point or the bound lies within a relative 1e-9 of that distance (a near tie, which only
        the tree's own search order settles, see icp.nearest)."""
        Y = np.ascontiguousarray(Y, np.float64)
        n = len(Y)
        idx = np.zeros(n, np.int64)
        found = np.zeros(n, np.bool_)
        doubt = np.zeros(n, np.bool_)
        bound2 = float(bound) * float(bound)
        reach = float(bound) * (1.0 + 1e-6) + 1e-12 * self.scale
        margin = 1e-9 * bound2 + 1e-12 * self.scale * float(bound)
        _grid_nearest(Y, self.points, self.order, self.starts, self.lo, self.cell, self.dims,
                      bound2, reach, margin, idx, found, doubt)  # fmt: skip
        return idx, found, doubt
