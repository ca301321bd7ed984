"""Descriptor correspondences and RANSAC over similarity transforms, vectorised over trials.

Three correspondences fix a similarity; trials whose triangles are not similar (side ratios that
disagree), too small, or of a scale the view does not stand for are dropped before any fit, so
an unrelated suspect, whose correspondences agree on nothing, costs a few array passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_PAIRS = 300  # correspondences kept, the most similar descriptors first
TRIALS = 4000  # random triples drawn per view
SIDE_AGREEMENT = 1.15  # largest ratio between a triangle's three side scales
MIN_INLIERS = 6  # correspondences a hypothesis must explain to be refined
MAX_HYPOTHESES = 4  # distinct hypotheses kept per view


@dataclass(frozen=True)
class Hypothesis:
    """``scale``, ``rotation`` (3, 3), ``translation`` (3,): ``q = scale * rotation @ p + t`` maps
    the suspect view's points to the reference's; ``inliers`` the correspondences it explains."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        M[:3, 3] = self.translation
        return M


def correspondences(suspect: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i_suspect, i_reference) of each side's nearest descriptor in the other (cosine of unit
    vectors), the most similar ``MAX_PAIRS`` of their union."""
    if len(suspect) == 0 or len(reference) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    S = suspect.astype(np.float32) @ reference.astype(np.float32).T
    a = np.arange(len(suspect))
    b = np.arange(len(reference))
    i = np.concatenate([a, S.argmax(axis=0)])
    j = np.concatenate([S.argmax(axis=1), b])
    pairs = np.unique(np.column_stack([i, j]), axis=0)
    sim = S[pairs[:, 0], pairs[:, 1]]
    order = np.argsort(-sim, kind="stable")[:MAX_PAIRS]
    return pairs[order, 0], pairs[order, 1]


def umeyama(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched least-squares similarity ``Y ~ s R X + t`` for (T, n, 3) point sets: (s (T,),
    R (T, 3, 3), t (T, 3))."""
    mx, my = X.mean(axis=1, keepdims=True), Y.mean(axis=1, keepdims=True)
    Xc, Yc = X - mx, Y - my
    cov = np.einsum("tni,tnj->tij", Yc, Xc) / X.shape[1]
    U, S, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    D = np.ones((len(X), 3))
    D[:, 2] = sign
    R = np.einsum("tij,tj,tjk->tik", U, D, Vt)
    var = np.mean(np.sum(Xc**2, axis=2), axis=1)
    s = np.sum(S * D, axis=1) / np.maximum(var, 1e-300)
    t = my[:, 0] - s[:, None] * np.einsum("tij,tj->ti", R, mx[:, 0])
    return s, R, t


def _count(s, R, t, P, Q, eps):
    mapped = s[:, None, None] * np.einsum("tij,nj->tni", R, P) + t[:, None, :]
    return np.sum((mapped - Q[None]) ** 2, axis=2) < eps * eps


def ransac(
    P: np.ndarray,
    Q: np.ndarray,
    expected_scale: float,
    scale_tolerance: float,
    eps: float,
    min_side: float,
    seed: int = 0,
) -> list[Hypothesis]:
    """Distinct similarity hypotheses mapping ``P`` (m, 3) onto their correspondents ``Q``,
    best first, each explaining at least ``MIN_INLIERS`` pairs within ``eps`` (reference
    units); scales within ``scale_tolerance`` (a factor) of ``expected_scale``; triangles with a
    reference side shorter than ``min_side`` are not tried."""
    m = len(P)
    if m < max(3, MIN_INLIERS):
        return []
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, m, (TRIALS, 3))
    A, B = P[idx], Q[idx]
    sides_p = np.linalg.norm(A - np.roll(A, 1, axis=1), axis=2)
    sides_q = np.linalg.norm(B - np.roll(B, 1, axis=1), axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = sides_q / sides_p  # reference length per suspect length: the scale
        ok = (sides_q.min(axis=1) >= min_side) & (sides_p.min(axis=1) > 0)
        ok &= ratio.max(axis=1) <= SIDE_AGREEMENT * ratio.min(axis=1)
        mean = ratio.mean(axis=1)
        ok &= np.abs(np.log(mean / expected_scale)) <= np.log(scale_tolerance)
    if not np.any(ok):
        return []
    s, R, t = umeyama(A[ok], B[ok])
    inlier = _count(s, R, t, P, Q, eps)
    count = inlier.sum(axis=1)
    out: list[Hypothesis] = []
    taken = np.zeros(m, bool)
    for trial in np.argsort(-count, kind="stable"):
        if count[trial] < MIN_INLIERS or len(out) >= MAX_HYPOTHESES:
            break
        members = inlier[trial]
        if np.count_nonzero(members & taken) > 0.5 * np.count_nonzero(members):
            continue  # mostly the same correspondences as a better hypothesis
        hyp = _refit(P, Q, members, eps)
        if hyp is None or abs(np.log(hyp.scale / expected_scale)) > np.log(scale_tolerance):
            continue
        taken |= hyp.inliers
        out.append(hyp)
    return out


def _refit(P, Q, members, eps) -> Hypothesis | None:
    """Least squares on the inliers, recounted twice."""
    for _ in range(2):
        if np.count_nonzero(members) < MIN_INLIERS:
            return None
        s, R, t = umeyama(P[members][None], Q[members][None])
        members = _count(s, R, t, P, Q, eps)[0]
    if np.count_nonzero(members) < MIN_INLIERS:
        return None
    return Hypothesis(float(s[0]), R[0], t[0], members)
