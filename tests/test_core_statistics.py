"""False-alarm probabilities: exact where claimed, conservative where bounded."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core.hashing import keyed_permutation, owner_codeword, prf_bits
from meshmark.core.statistics import (
    SoftBits,
    log10_weighted_tails,
    score,
    score_many,
)


@pytest.mark.parametrize(("n", "k"), [(64, 32), (64, 50), (256, 200), (1024, 1000)])
def test_equal_weights_give_the_binomial_tail(n, k):
    tails = log10_weighted_tails(np.ones(n, np.int64))
    assert tails[k] == pytest.approx(binom.logsf(k - 1, n, 0.5) / math.log(10.0), rel=1e-9)


def test_weighted_tail_is_exact_against_enumeration():
    rng = np.random.default_rng(5)
    q = rng.integers(0, 7, 12)
    sums = np.array([[(m >> i) & 1 for i in range(12)] for m in range(1 << 12)]) @ q
    tails = log10_weighted_tails(q)
    for a in range(int(q.sum()) + 1):
        assert 10 ** tails[a] == pytest.approx(np.mean(sums >= a), rel=1e-12)


def test_all_bits_agreeing_on_64_confident_bits_is_two_to_the_minus_64():
    soft = SoftBits(z=np.full(64, 5.0), erased=np.zeros(64, bool), carriers=np.ones(64, np.int64))
    s = score(soft, np.ones(64, bool), n_candidates=1)
    assert s.bits_agree == 64
    assert s.log10_false_alarm == pytest.approx(-64 * math.log10(2), abs=1e-9)


def test_confidence_weights_sharpen_the_evidence():
    """The same 40 of 64 agreements: worth more when the agreeing bits were read confidently."""
    agree = np.arange(64) < 40
    z_flat = np.full(64, 1.5)
    z_sharp = np.where(agree, 3.0, 0.5)
    flat = score(SoftBits(z_flat, np.zeros(64, bool), np.ones(64)), agree, 1)
    sharp = score(SoftBits(z_sharp, np.zeros(64, bool), np.ones(64)), agree, 1)
    assert flat.bits_agree == sharp.bits_agree == 40
    assert flat.log10_false_alarm == pytest.approx(binom.logsf(39, 64, 0.5) / math.log(10.0))
    assert sharp.log10_false_alarm < flat.log10_false_alarm - 3


def test_bonferroni_multiplies_by_the_candidates_tried():
    rng = np.random.default_rng(1)
    bits = rng.random(128) < 0.5
    soft = SoftBits(z=np.where(bits, 2.0, -2.0), erased=np.zeros(128, bool), carriers=np.ones(128))
    one = score(soft, bits, 1).log10_false_alarm
    many = score(soft, bits, 1000).log10_false_alarm
    assert many == pytest.approx(one + 3.0)


def test_erased_bits_are_left_out_and_counted():
    soft = SoftBits(z=np.array([1.0, -1.0, 0.0]), erased=np.array([False, False, True]),
                    carriers=np.array([1, 1, 0]))  # fmt: skip
    s = score(soft, np.array([True, False, True]), 1)
    assert (s.bits_total, s.bits_agree, s.erasures) == (2, 2, 1)


@pytest.mark.slow
def test_reported_probability_is_calibrated_on_random_codewords():
    """10,000 independent codewords against one fixed reading: the rate at which the reported
    probability is <= a level stays below the level (plus 3 binomial standard errors)."""
    rng = np.random.default_rng(7)
    z = rng.normal(size=96) * 2.0
    soft = SoftBits(z=z, erased=np.zeros(96, bool), carriers=np.ones(96, np.int64))
    trials = 10_000
    p = np.array(
        [score(soft, rng.random(96) < 0.5, 1).false_alarm_probability for _ in range(trials)]
    )
    for level in (0.1, 0.01, 0.001):
        margin = 3 * math.sqrt(level * (1 - level) / trials)
        assert np.mean(p <= level) <= level + margin
    assert np.all(p > 1e-6)


def test_prf_outputs_are_deterministic_and_distinct():
    secret = b"k" * 32
    assert np.array_equal(owner_codeword(secret, "a", 64), owner_codeword(secret, "a", 64))
    assert not np.array_equal(owner_codeword(secret, "a", 64), owner_codeword(secret, "b", 64))
    assert not np.array_equal(prf_bits(secret, "x", 64), prf_bits(b"j" * 32, "x", 64))
    perm = keyed_permutation(secret, "p", 1000)
    assert sorted(perm.tolist()) == list(range(1000))


@pytest.mark.parametrize("n", [1, 8, 64, 256])
def test_scoring_many_codewords_at_once_gives_each_ones_score(n):
    rng = np.random.default_rng(n)
    z = rng.normal(0.0, 2.0, n)
    erased = rng.random(n) < 0.1
    z[erased] = 0.0
    soft = SoftBits(z=z, erased=erased, carriers=np.ones(n, np.int64))
    expected = rng.random((6, n)) < 0.5
    expected[0] = soft.bits  # one perfect match among random codewords
    for row, many in zip(expected, score_many(soft, expected, n_candidates=37), strict=True):
        one = score(soft, row, n_candidates=37)
        assert (many.bits_total, many.bits_agree, many.erasures) == (
            one.bits_total, one.bits_agree, one.erasures,
        )
        assert many.log10_false_alarm == pytest.approx(one.log10_false_alarm, abs=1e-9)


def test_a_tail_beyond_float_precision_falls_back_to_a_valid_bound():
    """1024 confident agreeing bits: the exact tail 2^-1024 is below what the convolution keeps,
    so Hoeffding's bound (larger, hence still valid) is reported, finite and overwhelming."""
    soft = SoftBits(z=np.full(1024, 5.0), erased=np.zeros(1024, bool), carriers=np.ones(1024))
    s = score(soft, np.ones(1024, bool), n_candidates=1)
    assert np.isfinite(s.log10_false_alarm)
    assert -1024 * math.log10(2) <= s.log10_false_alarm < -200
