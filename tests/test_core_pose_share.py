"""The most confident pose's share of the budget (meshmark.core.robust.reading.pose_factors): the
weights stay a Bonferroni bound, the lead is chosen without any codeword, a copy read in place
pays less than an even share, and innocent owners stay calibrated."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import reading
from meshmark.core.robust.analysis import own
from meshmark.core.statistics import SoftBits
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob", "carol")
N_WRONG = 1200
LEVELS = (0.1, 0.01, 0.001)
MARGIN_QUANTILE = 1 - 1e-4  # as tests/test_calibration.py


def soft(values) -> SoftBits:
    z = np.asarray(values, np.float64)
    return SoftBits(z, np.zeros(len(z), bool), np.ones(len(z), np.int64))


@pytest.fixture(scope="module")
def marked():
    mesh = blob(subdivisions=4, seed=5)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"\x0b" * 32)
    codewords = {o: owner_codeword(key.secret, o, 64) for o in OWNERS}
    copy = mesh.with_vertices(api.embed(analysis, key, codewords["alice"]).vertices)
    return key, codewords, copy


def test_the_shares_are_a_bonferroni_bound(marked, monkeypatch) -> None:
    """Lead, every other ordinary reading and every trend reading: at most the candidate's
    whole budget, with or without the Taubin trend; the lead pays less than an even share."""
    key = marked[0]
    for trend in (True, False):
        monkeypatch.setattr(reading, "TAUBIN_TREND", trend)
        for poses in (1, 3, 7, 11):
            for candidates in (1, 4, 21):
                readings = [soft([0.1 * (i + 1)] * 8) for i in range(poses)]
                factors, banded = reading.pose_factors(key, candidates, poses, readings)
                assert all(isinstance(f, int) for f in factors)
                total = sum(Fraction(1, f) for f in factors)
                if banded is not None:
                    total += Fraction(poses, banded)
                assert total <= Fraction(1, candidates)
                even = reading.trend_factors(key, candidates * poses, poses)[0]
                lead = factors.index(min(factors))
                assert lead == poses - 1  # the most confident (largest mean |z|)
                assert factors[lead] <= even  # rounded up: equal at 1 pose and 1 candidate
                assert factors[lead] < even or poses == 1


def test_the_lead_is_the_most_confident_reading_first_of_equals() -> None:
    assert reading.lead_of([]) is None
    assert reading.lead_of([soft([0.5, -0.5]), soft([1.0, 0.1]), soft([-1.0, 0.1])]) == 1
    assert reading.lead_of([soft([0.0, 0.0])]) == 0


def test_a_copy_read_in_place_pays_the_lead_share(marked, monkeypatch) -> None:
    """Where the in-place reading wins, the owner's score is the even-share score times the
    lead's factor over the even one, exactly."""
    key, codewords, copy = marked
    analysis = api.analyze(attacks.add_noise(copy, 0.004, seed=2))
    poses = robust.pose_count(own(analysis))
    monkeypatch.setattr(reading, "LEAD_SHARE", 0)
    even = robust.detect(analysis, key, codewords, 3)["alice"].log10_false_alarm
    monkeypatch.setattr(reading, "LEAD_SHARE", Fraction(1, 2))
    lead = robust.detect(analysis, key, codewords, 3)["alice"].log10_false_alarm
    assert even < -6
    ordinary = reading.trend_factors(key, 3 * poses, poses)[0]
    first = math.ceil(Fraction(3) / (Fraction(1, 2) + Fraction(1, 2 * (poses + 1))))
    assert lead == pytest.approx(even - math.log10(ordinary / first))
    cells = robust.read_cells(analysis, key, codewords, "alice", 3)
    assert cells is not None and cells.lead and cells.pose_factor == first
    assert cells.score.log10_false_alarm == lead


def test_innocent_owners_stay_calibrated_with_the_lead_share(marked) -> None:
    """Wrong owners' codewords on the 2 % noisy copy, where the lead share is paid: at each level
    the rate stays within the binomial margin, and none reaches a match."""
    key, codewords, copy = marked
    rng = np.random.default_rng(20261225)
    analysis = api.analyze(attacks.add_noise(copy, 0.02, seed=7))
    wrong = {f"w{i}": rng.integers(0, 2, 64).astype(bool) for i in range(N_WRONG)}
    scores = robust.detect(analysis, key, wrong, n_candidates=1)
    p = np.array([s.false_alarm_probability for s in scores.values()])
    assert p.min() > 1e-6
    for level in LEVELS:
        count = int(np.count_nonzero(p <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(p), level)), (level, count)
