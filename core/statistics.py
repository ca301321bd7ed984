"""Matching statistics: how likely an innocent model agrees with a codeword this well.

The codeword of a candidate (asset, owner) is a keyed PRF output, independent of the suspect model
unless the model was marked for exactly that candidate. Conditioned on whatever the detector read,
an independent uniform codeword agrees with each read bit with probability 1/2, independently. The
statistic is the confidence-weighted agreement (each bit's |z|, clipped and put on a fixed grid)
and its null distribution, a sum of independent two-point variables, is computed exactly by
convolution: the tail is exact, not a bound, for unmarked models and for models marked for
somebody else alike. With equal weights it is the binomial tail of the agreeing bits. It
replaced min(binomial tail, Hoeffding bound) x 2, whose bound is loose exactly on the uncertain
readings where a verdict is decided (bench/payload measures both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from meshmark.core import kernels

SOFT_WEIGHT_CLIP = 3.0


@dataclass(frozen=True)
class SoftBits:
    """What extraction read.

    ``z`` : (n,) float64 signed confidence per bit (a z-score: sign is the bit, magnitude the
    evidence); ``erased`` : (n,) bool, bits with no carrier left (omitted bits);
    ``carriers`` : (n,) int64 carriers that voted per bit.
    """

    z: np.ndarray
    erased: np.ndarray
    carriers: np.ndarray

    @property
    def bits(self) -> np.ndarray:
        return self.z > 0


@dataclass(frozen=True)
class MatchScore:
    """One candidate's evidence, as the public contract names it.

    ``colluders``: the other owners whose codewords' share was taken out of the reading before
    this one was compared (:mod:`meshmark.core.robust.collusion`); empty when the candidate was
    scored as the suspect's only source. The bits and the probability are those of the reading
    compared."""

    bits_total: int
    bits_agree: int
    erasures: int
    bit_accuracy: float
    false_alarm_probability: float
    log10_false_alarm: float
    colluders: tuple[str, ...] = ()


SOFT_GRID = 16384  # weight levels in all: the exact tail costs O(bits x SOFT_GRID)
SOFT_STEPS = 64  # most weight levels one bit can take
WEIGHT_QUANTILE = 0.99  # the grid spans the bits' |z| up to this quantile (or the clip)
TINY_TAIL = 1e-280  # below this the float64 convolution has lost its digits: Hoeffding instead


def quantised_weights(z: np.ndarray) -> np.ndarray:
    """(n,) int64 grid weights of the bits' |z|: the statistic's weights, coarse enough that the
    exact null distribution stays cheap. The grid has ``steps`` = min(SOFT_STEPS, SOFT_GRID / n)
    levels up to ``top`` = min(SOFT_WEIGHT_CLIP, the WEIGHT_QUANTILE quantile of |z|) and bits
    above ``top`` weigh ``steps``. A fixed top at the clip rounded every bit of a noisy long
    codeword (1024 bits: two levels for |z| of a few tenths) to 0 or 1, which threw away most of
    its evidence; the top is a function of |z| alone, so the null stays exact."""
    steps = max(1, min(SOFT_STEPS, SOFT_GRID // max(len(z), 1)))
    a = np.abs(np.asarray(z, np.float64))
    if len(a) == 0:
        return np.zeros(0, np.int64)
    rank = int(WEIGHT_QUANTILE * (len(a) - 1))  # the quantile's lower order statistic
    top = min(SOFT_WEIGHT_CLIP, float(np.partition(a, rank)[rank]))
    if not top > 1e-12:  # most bits read (next to) nothing: the grid of the clip
        top = SOFT_WEIGHT_CLIP
    return np.rint(np.minimum(a, top) * (steps / top)).astype(np.int64)


def log10_weighted_tails(q: np.ndarray) -> np.ndarray:
    """(sum q + 1,) log10 P(A >= a), a = 0..sum q, for A = sum_i q_i B_i, B_i ~ Bernoulli(1/2)
    independent: one shift-and-add per weight (all terms positive: no cancellation)."""
    pmf = kernels.weighted_pmf(q)
    tail = np.cumsum(pmf[::-1])[::-1]
    with np.errstate(divide="ignore"):
        return np.log10(np.minimum(tail, 1.0))


def log10_hoeffding(q: np.ndarray, A: np.ndarray) -> np.ndarray:
    """log10 of Hoeffding's bound on P(sum q_i B_i >= A): exp(-2 (A - E)^2 / sum q^2)."""
    excess = A - 0.5 * float(q.sum())
    denom = float(np.sum(q.astype(np.float64) ** 2))
    if denom <= 0:
        return np.zeros(len(A))
    return np.where(excess > 0, -2.0 * excess**2 / denom / math.log(10.0), 0.0)


def score(soft: SoftBits, expected: np.ndarray, n_candidates: int = 1) -> MatchScore:
    """Compare extracted bits with one candidate codeword (see :func:`score_many`)."""
    return score_many(soft, np.asarray(expected, bool)[None, :], n_candidates)[0]


def score_many(soft: SoftBits, expected: np.ndarray, n_candidates: int = 1) -> list[MatchScore]:
    """Compare the extracted bits with every row of ``expected`` (o, n) (a scan scores every
    owner of an asset under every pose: the null distribution is computed once per reading).

    The reported probability is the exact tail of the weighted agreement, multiplied by
    ``n_candidates`` (Bonferroni) for every candidate the scan tried; capped at 1.
    """
    return score_batch([(soft, expected)], n_candidates)[0]


@dataclass(frozen=True)
class RowScores:
    """:func:`score_many`'s figures for the rows of one reading, before they are made
    :class:`MatchScore` objects: ``n`` bits compared, ``agree`` (o,) bits agreeing per row,
    ``erasures``, ``log_p`` (o,) corrected log10 probabilities."""

    n: int
    agree: np.ndarray
    erasures: int
    log_p: np.ndarray

    def score(self, row: int, log_p: float | None = None,
              colluders: tuple[str, ...] = ()) -> MatchScore:  # fmt: skip
        """Row ``row`` as :func:`score_many` gives it, or with ``log_p`` instead of its own."""
        ki = int(self.agree[row])
        lp = float(self.log_p[row]) if log_p is None else log_p
        return MatchScore(
            bits_total=self.n,
            bits_agree=ki,
            erasures=self.erasures,
            bit_accuracy=(ki / self.n) if self.n else 0.0,
            false_alarm_probability=10.0**lp,
            log10_false_alarm=lp,
            colluders=colluders,
        )


def row_scores(
    items: list[tuple[SoftBits, np.ndarray]], n_candidates: int = 1
) -> list[RowScores]:
    """:func:`score_many` of every (reading, expected rows) pair, the exact tails of all taken
    in one compiled pass (a colluder hypothesis scores a pose's reading less each of several
    owner sets: :func:`meshmark.core.robust.collusion.owner_scores`); bitwise the same figures
    as one :func:`score_many` call per pair."""
    parts = []
    for soft, expected in items:
        expected = np.atleast_2d(np.asarray(expected, bool))
        use = ~soft.erased
        agree = soft.bits[use][None, :] == expected[:, use]  # (o, n)
        q = quantised_weights(soft.z[use])
        parts.append((int(np.count_nonzero(use)), np.count_nonzero(agree, axis=1), q,
                      agree.astype(np.int64) @ q, int(np.count_nonzero(soft.erased))))  # fmt: skip
    tails = kernels.tails_at([p[2] for p in parts], [p[3] for p in parts])
    out = []
    for (n, k, q, A, erasures), tail in zip(parts, tails, strict=True):
        with np.errstate(divide="ignore"):
            at_A = np.log10(np.minimum(tail, 1.0))  # log10_weighted_tails(q)[A]
        exact = 10.0**at_A >= TINY_TAIL
        log_soft = at_A if exact.all() else np.where(exact, at_A, log10_hoeffding(q, A))
        log_p = np.minimum(log_soft + math.log10(max(n_candidates, 1)), 0.0)
        out.append(RowScores(n, k, erasures, log_p))
    return out


def score_batch(
    items: list[tuple[SoftBits, np.ndarray]], n_candidates: int = 1
) -> list[list[MatchScore]]:
    """:func:`score_many` of every (reading, expected rows) pair (:func:`row_scores`)."""
    return [[r.score(i) for i in range(len(r.log_p))] for r in row_scores(items, n_candidates)]


@dataclass(frozen=True)
class NullDistribution:
    """The distribution :func:`score_many` takes a candidate's probability from, for a plot.

    ``weights`` : (n,) int64 grid weights of the compared (not erased) bits;
    ``pmf`` : (sum weights + 1,) P(A = a) of the weighted agreement A of an independent uniform
    codeword (an innocent model, or one marked for somebody else); ``observed`` : the candidate's
    A; ``score`` : the candidate's :class:`MatchScore`, computed by :func:`score` itself (so the
    figure a report prints is the scan's); ``n_candidates`` : its Bonferroni factor.
    """

    weights: np.ndarray
    pmf: np.ndarray
    observed: int
    score: MatchScore
    n_candidates: int

    def log10_tail(self) -> np.ndarray:
        """(sum weights + 1,) log10 P(A >= a), uncorrected (one test)."""
        return log10_weighted_tails(self.weights)

    def threshold_agreement(self, threshold: float) -> int | None:
        """The least A whose corrected probability is at most ``threshold`` (None: no A is)."""
        corrected = self.log10_tail() + math.log10(max(self.n_candidates, 1))
        reach = np.flatnonzero(corrected <= math.log10(threshold))
        return int(reach[0]) if len(reach) else None


def null_distribution(
    soft: SoftBits, expected: np.ndarray, n_candidates: int = 1
) -> NullDistribution:
    """The null distribution of the confidence-weighted agreement between ``soft`` and any
    codeword, the agreement of ``expected`` (n,) bool, and its :func:`score`."""
    expected = np.asarray(expected, bool)
    use = ~soft.erased
    q = quantised_weights(soft.z[use])
    agree = soft.bits[use] == expected[use]
    return NullDistribution(
        weights=q,
        pmf=kernels.weighted_pmf(q),
        observed=int(agree.astype(np.int64) @ q),
        score=score(soft, expected, n_candidates),
        n_candidates=int(n_candidates),
    )
