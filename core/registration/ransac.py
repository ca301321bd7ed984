"""Descriptor correspondences and a geometrically guided RANSAC over similarity transforms.

Correspondences between keypoints that are both right preserve their distances up to the
transform's scale: the scale is found first as the peak of the distance ratios over all pairs of
correspondences (within the range the view stands for), then triples are drawn only among
correspondences consistent with each other at that scale. An unrelated suspect, whose
correspondences agree on nothing, shows no peak and costs a few passes over the pairs.

Those passes (the scale histogram's ratios, the pairs compatible at a peak) are compiled loops
over one triangle of the pairs, lengths computed a row at a time: no (m, m) length matrices
(a symmetric reference's widened correspondences reach m = 1000). They keep exactly the pairs
and values the matrix code kept (tests/test_registration_speedups.py); what it saved:
bench/scan/RESULTS.md, "Crawl CPU".
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

NEAREST = 3  # reference descriptors matched to each suspect keypoint
MAX_PAIRS = 250  # correspondences kept, the most similar descriptors first
TRIALS = 200  # triples drawn per scale peak
SEEDS = 40  # a triple's first correspondence is one of this many most consistent ones
RATIO_BIN = 0.02  # width of the log-scale histogram's bins
PEAKS = 2  # scale peaks tried (a symmetric model can have two)
MIN_PEAK = 6  # pairs of correspondences a scale peak must hold beyond the uniform level
MIN_INLIERS = 6  # distinct suspect keypoints a hypothesis must explain to be refined
MAX_HYPOTHESES = 4  # distinct hypotheses kept per view and scale


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """``scale``, ``rotation`` (3, 3), ``translation`` (3,): ``q = scale * rotation @ p + t`` maps
    the suspect view's points to the reference's; ``support`` the distinct suspect keypoints it
    explains."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    support: int

    @property
    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        M[:3, 3] = self.translation
        return M


def correspondences(
    suspect: np.ndarray, reference: np.ndarray, max_pairs: int = MAX_PAIRS
) -> tuple[np.ndarray, np.ndarray]:
    """(i_suspect, i_reference): each suspect keypoint's ``NEAREST`` reference descriptors and each
    reference keypoint's nearest suspect one (cosine of unit vectors), the most similar
    ``max_pairs`` of their union."""
    if len(suspect) == 0 or len(reference) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    S = suspect.astype(np.float32) @ reference.astype(np.float32).T
    k = min(NEAREST, len(reference))
    near = np.argpartition(-S, k - 1, axis=1)[:, :k]
    i = np.concatenate([np.repeat(np.arange(len(suspect)), k), S.argmax(axis=0)])
    j = np.concatenate([near.ravel(), np.arange(len(reference))])
    code = np.unique(i * len(reference) + j)
    i, j = code // len(reference), code % len(reference)
    order = np.argsort(-S[i, j], kind="stable")[:max_pairs]
    return i[order], j[order]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _umeyama(X, Y, s, R, t):  # pragma: no cover - compiled
    T, n = X.shape[0], X.shape[1]
    for h in range(T):
        mx = np.zeros(3)
        my = np.zeros(3)
        for i in range(n):
            mx += X[h, i]
            my += Y[h, i]
        mx /= n
        my /= n
        cov = np.zeros((3, 3))
        var = 0.0
        for i in range(n):
            xc = X[h, i] - mx
            yc = Y[h, i] - my
            var += xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]
            for a in range(3):
                for b in range(3):
                    cov[a, b] += yc[a] * xc[b]
        cov /= n
        var /= n
        U, S, Vt = np.linalg.svd(cov)
        sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
        D = np.ones(3)
        D[2] = 1.0 if sign == 0 else sign
        for a in range(3):
            for b in range(3):
                R[h, a, b] = (U[a, 0] * D[0] * Vt[0, b] + U[a, 1] * D[1] * Vt[1, b]
                              + U[a, 2] * D[2] * Vt[2, b])  # fmt: skip
        s[h] = (S[0] * D[0] + S[1] * D[1] + S[2] * D[2]) / max(var, 1e-300)
        for a in range(3):
            t[h, a] = my[a] - s[h] * (R[h, a, 0] * mx[0] + R[h, a, 1] * mx[1] + R[h, a, 2] * mx[2])


def umeyama(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched least-squares similarity ``Y ~ s R X + t`` for (T, n, 3) point sets: (s (T,),
    R (T, 3, 3), t (T, 3)), in one compiled pass (numpy's batched SVD costs more in calls
    than in arithmetic on 3 x 3 matrices)."""
    T = len(X)
    s, R, t = np.zeros(T), np.zeros((T, 3, 3)), np.zeros((T, 3))
    _umeyama(np.ascontiguousarray(X, np.float64), np.ascontiguousarray(Y, np.float64), s, R, t)
    return s, R, t


_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _distances(P):  # pragma: no cover - compiled
    """(m, m) Euclidean distances, with numpy's arithmetic (``norm(P[:, None] - P[None])``): the
    full matrix the row passes below compute a row at a time (the tests compare them)."""
    m = P.shape[0]
    D = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            d0 = P[i, 0] - P[j, 0]
            d1 = P[i, 1] - P[j, 1]
            d2 = P[i, 2] - P[j, 2]
            D[i, j] = D[j, i] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return D


@_jit
def _inliers_kernel(s, R, t, P, Q, eps2):  # pragma: no cover - compiled
    T, m = s.shape[0], P.shape[0]
    out = np.zeros((T, m), np.bool_)
    for h in range(T):
        for i in range(m):
            total = 0.0
            for c in range(3):
                y = s[h] * (P[i, 0] * R[h, c, 0] + P[i, 1] * R[h, c, 1] + P[i, 2] * R[h, c, 2])
                d = y + t[h, c] - Q[i, c]
                total += d * d
            out[h, i] = total < eps2
    return out


def _inliers(s, R, t, P, Q, eps):
    """(T, m) whether each correspondence maps within ``eps`` under each hypothesis."""
    return _inliers_kernel(np.ascontiguousarray(s, np.float64),
                           np.ascontiguousarray(R, np.float64),
                           np.ascontiguousarray(t, np.float64),
                           np.ascontiguousarray(P, np.float64),
                           np.ascontiguousarray(Q, np.float64), float(eps) ** 2)  # fmt: skip


@_jit
def _support_kernel(members, suspect_index, size):  # pragma: no cover - compiled
    T, m = members.shape
    out = np.zeros(T, np.int64)
    seen = np.full(size, -1, np.int64)
    for row in range(T):
        for i in range(m):
            if members[row, i] and seen[suspect_index[i]] != row:
                seen[suspect_index[i]] = row
                out[row] += 1
    return out


def _support(members: np.ndarray, suspect_index: np.ndarray) -> np.ndarray:
    """Distinct suspect keypoints among each row's inliers (T,)."""
    index = np.ascontiguousarray(suspect_index, np.int64)
    size = int(index.max()) + 1 if len(index) else 1
    return _support_kernel(np.ascontiguousarray(members), index, size)


@_jit
def _row_lengths(PT, i, out):  # pragma: no cover - compiled
    """out[j] = |P[i] - P[j]| for j > i (``PT`` = P.T, contiguous), with :func:`_distances`'
    arithmetic (a branch-free loop the compiler vectorises)."""
    m = PT.shape[1]
    x, y, z = PT[0, i], PT[1, i], PT[2, i]
    for j in range(i + 1, m):
        d0 = x - PT[0, j]
        d1 = y - PT[1, j]
        d2 = z - PT[2, j]
        out[j] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@_jit
def _base_lengths(PT, period):  # pragma: no cover - compiled
    """(period, period) the lengths between the first ``period`` rows of ``PT`` (= P.T), with
    :func:`_row_lengths`' arithmetic: a pair's length in a tiled ``P`` (rows repeating every
    ``period``) is its base rows' one, bit for bit (a - b and b - a differ only in sign)."""
    D = np.zeros((period, period))
    row = np.empty(PT.shape[1])
    for i in range(period):
        _row_lengths(PT[:, :period], i, row)
        for j in range(i + 1, period):
            D[i, j] = row[j]
            D[j, i] = row[j]
    return D


@_jit
def _tiled_row(base, i, period, out):  # pragma: no cover - compiled
    """out[j] = |P[i] - P[j]| for j > i from the base lengths of a ``P`` tiled every
    ``period`` rows (:func:`_base_lengths`)."""
    m = out.shape[0]
    b = base[i % period]
    j = i + 1
    while j < m:
        start = j % period
        stop = min(period, start + m - j)
        out[j : j + stop - start] = b[start:stop]
        j += stop - start


@_jit
def _suspect_row(PT, base, i, period, out):  # pragma: no cover - compiled
    """Row ``i`` of the suspect side's pair lengths: from the shared tiles (:func:`_tiled_row`)
    when the set is widened (``period`` < m), else computed (:func:`_row_lengths`)."""
    if period < PT.shape[1]:
        _tiled_row(base, i, period, out)
    else:
        _row_lengths(PT, i, out)


@_jit
def _ratios_within(P, Q, suspect_index, min_side, lo, hi, period):  # pragma: no cover - compiled
    """Dr / Ds (Ds, Dr: the pair's lengths in ``P`` and ``Q``) of the valid pairs (distinct
    suspect keypoints, Dr >= min_side, Ds > 0) whose ratio lies in [lo, hi] (tested as
    lo * Ds <= Dr <= hi * Ds: the caller's margin covers the rounding), each pair once (the
    full (m, m) matrices hold it twice); one triangle, a row at a time, no matrix kept. The
    test is branch-free (every pair written, the count advanced only for those that pass)."""
    m = P.shape[0]
    PT, QT = np.ascontiguousarray(P.T), np.ascontiguousarray(Q.T)
    out = np.empty(m * (m - 1) // 2 + 1)
    ds = np.empty(m)
    dr = np.empty(m)
    n = 0
    base = _base_lengths(PT, period if period < m else 1)
    for i in range(m):
        _row_lengths(QT, i, dr)
        _suspect_row(PT, base, i, period, ds)
        k = suspect_index[i]
        for j in range(i + 1, m):
            s = ds[j]
            r = dr[j]
            ok = (r >= min_side) & (s > 0) & (lo * s <= r) & (r <= hi * s) & (suspect_index[j] != k)
            out[n] = r / s if s > 0 else 0.0
            n += ok
    return out[:n]


@_jit
def _compatible(P, Q, suspect_index, min_side, scale, eps, period):  # pragma: no cover - compiled
    """(m, m) the valid pairs whose lengths agree at ``scale`` within ``eps``
    (``|Dr - scale * Ds| < eps``), and each row's count; one triangle, a row at a time, the
    test branch-free."""
    m = P.shape[0]
    out = np.zeros((m, m), np.bool_)
    degree = np.zeros(m, np.int64)
    PT, QT = np.ascontiguousarray(P.T), np.ascontiguousarray(Q.T)
    ds = np.empty(m)
    dr = np.empty(m)
    base = _base_lengths(PT, period if period < m else 1)
    for i in range(m):
        _row_lengths(QT, i, dr)
        _suspect_row(PT, base, i, period, ds)
        k = suspect_index[i]
        row = 0
        for j in range(i + 1, m):
            s = ds[j]
            r = dr[j]
            ok = ((r >= min_side) & (s > 0) & (np.abs(r - scale * s) < eps)
                  & (suspect_index[j] != k))  # fmt: skip
            out[i, j] = ok
            row += ok
        degree[i] += row
        for j in range(i + 1, m):
            if out[i, j]:
                out[j, i] = True
                degree[j] += 1
    return out, degree


@_jit
def _draw_pairs(compatible, a, draws_b, draws_c):  # pragma: no cover - compiled
    """Per trial t: b = argmax(draws_b[t] * compatible[a[t]]), c = argmax(draws_c[t] *
    (compatible[a[t]] & compatible[b])) (numpy's argmax: the first maximum), and whether the
    triple is mutually compatible; the products' values without making them."""
    T, m = draws_b.shape
    b = np.zeros(T, np.int64)
    c = np.zeros(T, np.int64)
    ok = np.zeros(T, np.bool_)
    for t in range(T):
        ra = compatible[a[t]]
        best = draws_b[t, 0] * ra[0]
        at = 0
        for j in range(1, m):
            v = draws_b[t, j] * ra[j]
            if v > best:
                best = v
                at = j
        b[t] = at
        rb = compatible[at]
        best = draws_c[t, 0] * (ra[0] & rb[0])
        at2 = 0
        for j in range(1, m):
            v = draws_c[t, j] * (ra[j] & rb[j])
            if v > best:
                best = v
                at2 = j
        c[t] = at2
        ok[t] = ra[at] & ra[at2] & rb[at2]
    return b, c, ok


def _period(P: np.ndarray, index: np.ndarray) -> int:
    """The least number of rows after which ``P`` and ``index`` repeat exactly (the widened
    correspondences of a symmetric reference, :func:`symmetric.widen`, repeat their suspect
    side once per rotation); ``len(P)`` when they do not."""
    m = len(P)
    for k in np.flatnonzero(index[1:] == index[0]) + 1 if m else ():
        if m % k == 0 and np.array_equal(index[k:], index[:-k]) and np.array_equal(P[k:], P[:-k]):
            return int(k)
    return m


def scale_peaks(
    P: np.ndarray,
    Q: np.ndarray,
    suspect_index: np.ndarray,
    min_side: float,
    expected: float,
    tolerance: float,
) -> list[float]:
    """Up to ``PEAKS`` scales (reference length per suspect length) at which pairs of
    correspondences ``P`` (m, 3) -> ``Q`` (m, 3) agree far more than chance would have them; the
    pairs are those of distinct suspect keypoints (``suspect_index``) with reference length at
    least ``min_side``."""
    # Only ratios near the tolerance window are taken to the log (a margin wider than rounding:
    # the window itself is applied to the logs, as before, so the histogram is the same).
    lo = expected / tolerance * (1.0 - 1e-9)
    hi = expected * tolerance * (1.0 + 1e-9)
    index = np.ascontiguousarray(suspect_index, np.int64)
    near = _ratios_within(P, Q, index, float(min_side), lo, hi, _period(P, index))
    ratio = np.log(near) - np.log(expected)
    ratio = ratio[np.abs(ratio) <= np.log(tolerance)]
    if len(ratio) == 0:
        return []
    bins = max(3, int(np.ceil(2 * np.log(tolerance) / RATIO_BIN)))
    hist, edges = np.histogram(ratio, bins=bins, range=(-np.log(tolerance), np.log(tolerance)))
    hist *= 2  # each pair counted twice, as in the (m, m) matrices
    smooth = np.convolve(hist, np.ones(3), mode="same")
    level = float(np.median(smooth))
    out: list[float] = []
    for b in np.argsort(-smooth, kind="stable"):
        if smooth[b] < level + MIN_PEAK or len(out) >= PEAKS:
            break
        if any(abs(np.log(o / expected) - 0.5 * (edges[b] + edges[b + 1])) < 3 * RATIO_BIN
               for o in out):  # fmt: skip
            continue
        out.append(float(expected * np.exp(0.5 * (edges[b] + edges[b + 1]))))
    return out


def ransac(
    P: np.ndarray,
    Q: np.ndarray,
    suspect_index: np.ndarray,
    expected_scale: float,
    scale_tolerance: float,
    eps: float,
    min_side: float,
    seed: int = 0,
    trials: int = TRIALS,
) -> list[Hypothesis]:
    """Distinct similarity hypotheses mapping ``P`` (m, 3) onto their correspondents ``Q``,
    best first, each explaining at least ``MIN_INLIERS`` suspect keypoints
    (``suspect_index`` (m,): which keypoint each correspondence starts from) within ``eps``
    (reference units), with a scale within ``scale_tolerance`` (a factor) of
    ``expected_scale``; pairs closer than ``min_side`` (reference units) do not vote."""
    m = len(P)
    if m < MIN_INLIERS:
        return []
    P = np.ascontiguousarray(P, np.float64)
    Q = np.ascontiguousarray(Q, np.float64)
    index = np.ascontiguousarray(suspect_index, np.int64)
    rng = np.random.default_rng(seed)
    out: list[Hypothesis] = []
    period = _period(P, index)
    for scale in scale_peaks(P, Q, index, min_side, expected_scale, scale_tolerance):
        compatible, degree = _compatible(P, Q, index, float(min_side), float(scale), float(eps),
                                         period)  # fmt: skip
        seeds = np.argsort(-degree, kind="stable")[:SEEDS]
        seeds = seeds[degree[seeds] >= 2]
        if len(seeds) == 0:
            continue
        a = rng.choice(seeds, trials)
        draws_b = rng.random((trials, m))
        draws_c = rng.random((trials, m))
        b, c, ok = _draw_pairs(compatible, a, draws_b, draws_c)
        if not np.any(ok):
            continue
        idx = _unique_triples(a[ok], b[ok], c[ok], m)
        s, R, t = umeyama(P[idx], Q[idx])
        members = _inliers(s, R, t, P, Q, eps)
        count = members.sum(axis=1)
        top = np.argsort(-count, kind="stable")[: 8 * MAX_HYPOTHESES]
        support = _support(members[top], suspect_index)
        taken = np.zeros(m, bool)
        found = 0
        for row in np.argsort(-support, kind="stable"):
            if support[row] < MIN_INLIERS or found >= MAX_HYPOTHESES:
                break
            inl = members[top[row]]
            if np.count_nonzero(inl & taken) > 0.5 * np.count_nonzero(inl):
                continue  # mostly the same correspondences as a better hypothesis
            hyp = _refit(P, Q, inl, suspect_index, eps)
            if hyp is None or abs(np.log(hyp.scale / expected_scale)) > np.log(scale_tolerance):
                continue
            taken |= inl
            found += 1
            out.append(hyp)
    out.sort(key=lambda h: -h.support)
    return out


def _unique_triples(a: np.ndarray, b: np.ndarray, c: np.ndarray, m: int) -> np.ndarray:
    """(k, 3) the distinct rows (a, b, c), each in [0, m), in lexicographic order: what
    ``np.unique(np.column_stack([a, b, c]), axis=0)`` gives, from one integer code per row
    (numpy's unique over rows sorts a structured view, several times slower)."""
    code = np.unique((a.astype(np.int64) * m + b) * m + c)
    return np.column_stack([code // (m * m), code // m % m, code % m])


def _refit(P, Q, members, suspect_index, eps) -> Hypothesis | None:
    """Least squares on the inliers, recounted twice."""
    for _ in range(2):
        if np.count_nonzero(members) < MIN_INLIERS:
            return None
        s, R, t = umeyama(P[members][None], Q[members][None])
        members = _inliers(s, R, t, P, Q, eps)[0]
    support = int(_support(members[None], suspect_index)[0])
    if support < MIN_INLIERS:
        return None
    return Hypothesis(float(s[0]), R[0], t[0], support)
