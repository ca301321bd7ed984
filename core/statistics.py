"""Matching statistics: how likely an innocent model agrees with a codeword this well.

The codeword of a candidate (asset, owner) is a keyed PRF output, independent of the suspect model
unless the model was marked for exactly that candidate. Conditioned on whatever bits the detector
read, the agreements with an independent uniform codeword are then Binomial(n, 1/2): the tail
below is exact, not an approximation, for unmarked models and for models marked for somebody
else alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import binom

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
    """One candidate's evidence, as the public contract names it."""

    bits_total: int
    bits_agree: int
    erasures: int
    bit_accuracy: float
    false_alarm_probability: float
    log10_false_alarm: float


def log10_binomial_tail(n: int, k: int) -> float:
    """log10 P(X >= k) for X ~ Binomial(n, 1/2)."""
    if k <= 0 or n == 0:
        return 0.0
    return float(_binomial_tails(n)[min(k, n)])


@lru_cache(maxsize=64)
def _binomial_tails(n: int) -> np.ndarray:
    """(n + 1,) log10 P(X >= k) for k = 0..n: one scipy call per payload length instead of one
    per candidate and pose (a scan scores hundreds)."""
    tails = binom.logsf(np.arange(n + 1) - 1, n, 0.5) / math.log(10.0)
    tails[0] = 0.0
    tails.flags.writeable = False
    return tails


def log10_soft_tail(weights: np.ndarray, agree: np.ndarray) -> float:
    """log10 of Hoeffding's bound on P(sum w_i s_i >= observed) for independent fair signs s_i.

    Conditioned on the weights (the detector's confidences), an independent uniform codeword makes
    each signed term a fair +-w_i, so exp(-S^2 / (2 sum w^2)) bounds the tail whatever the weights.
    """
    s = float(np.sum(np.where(agree, weights, -weights)))
    denom = float(np.sum(weights**2))
    if s <= 0 or denom <= 0:
        return 0.0
    return -(s * s) / (2.0 * denom) / math.log(10.0)


def score(soft: SoftBits, expected: np.ndarray, n_candidates: int = 1) -> MatchScore:
    """Compare extracted bits with one candidate codeword.

    The reported probability is the smaller of the exact binomial tail (hard bits) and the soft
    Hoeffding bound (bits weighted by confidence), doubled for having looked at both, and multiplied
    by ``n_candidates`` (Bonferroni) for every candidate the scan tried. Capped at 1.
    """
    use = ~soft.erased
    n = int(np.count_nonzero(use))
    agree = soft.bits[use] == expected[use].astype(bool)
    k = int(np.count_nonzero(agree))
    hard = log10_binomial_tail(n, k)
    weights = np.minimum(np.abs(soft.z[use]), SOFT_WEIGHT_CLIP)
    soft_bound = log10_soft_tail(weights, agree)
    log_p = min(hard, soft_bound) + math.log10(2.0) + math.log10(max(n_candidates, 1))
    log_p = min(log_p, 0.0)
    return MatchScore(
        bits_total=n,
        bits_agree=k,
        erasures=int(np.count_nonzero(soft.erased)),
        bit_accuracy=(k / n) if n else 0.0,
        false_alarm_probability=10.0**log_p,
        log10_false_alarm=log_p,
    )


def score_many(soft: SoftBits, expected: np.ndarray, n_candidates: int = 1) -> list[MatchScore]:
    """:func:`score` of every row of ``expected`` (o, n) at once (a scan scores every owner of
    an asset under every pose): the same numbers, one pass of array arithmetic."""
    expected = np.atleast_2d(np.asarray(expected, bool))
    use = ~soft.erased
    n = int(np.count_nonzero(use))
    agree = soft.bits[use][None, :] == expected[:, use]  # (o, n)
    k = np.count_nonzero(agree, axis=1)
    hard = _binomial_tails(n)[k] if n else np.zeros(len(expected))
    weights = np.minimum(np.abs(soft.z[use]), SOFT_WEIGHT_CLIP)
    s = np.where(agree, weights, -weights).sum(axis=1)
    denom = float(np.sum(weights**2))
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where((s > 0) & (denom > 0), -(s * s) / (2.0 * denom) / math.log(10.0), 0.0)
    log_p = np.minimum(hard, bound) + math.log10(2.0) + math.log10(max(n_candidates, 1))
    log_p = np.minimum(log_p, 0.0)
    erasures = int(np.count_nonzero(soft.erased))
    return [
        MatchScore(
            bits_total=n,
            bits_agree=int(ki),
            erasures=erasures,
            bit_accuracy=(int(ki) / n) if n else 0.0,
            false_alarm_probability=10.0 ** float(lp),
            log10_false_alarm=float(lp),
        )
        for ki, lp in zip(k, log_p, strict=True)
    ]
