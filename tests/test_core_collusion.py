"""Colluder hypotheses (core.robust.collusion): the grouped residuals are the per-owner definition,
the budget adds up, and an averaged copy is read back as the report draws it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.core.robust import collusion
from meshmark.core.robust.reading import trend_factors
from meshmark.core.statistics import SoftBits, score, score_many
from meshmark.testing.shapes import blob


def _reading(rng: np.random.Generator, expected: np.ndarray, k: int) -> SoftBits:
    n = expected.shape[1]
    z = 2.0 * np.mean(np.where(expected[:k], 1.0, -1.0), axis=0) + rng.normal(size=n)
    erased = rng.random(n) < 0.1
    return SoftBits(np.where(erased, 0.0, z), erased, np.ones(n, np.int64))


def test_grouped_residuals_are_each_owners_own_definition() -> None:
    """Every owner is scored on the reading less the k - 1 *other* owners with the best single
    scores (what keeps an innocent's tail exact); the groups compute that with k residuals."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        expected = rng.random((int(rng.integers(2, 12)), 64)) < 0.5
        soft = _reading(rng, expected, int(rng.integers(1, 5)))
        single = score_many(soft, expected, 1)
        order = sorted(range(len(single)), key=lambda i: (single[i].log10_false_alarm, i))
        for k in (2, 3, 4):
            seen = []
            for owners, others in collusion.colluder_groups(single, k):
                for j in owners:
                    assert others == [i for i in order if i != j][: k - 1]
                    seen.append(j)
            assert sorted(seen) == list(range(len(expected)))


def test_the_hypotheses_share_one_budget() -> None:
    for owners in (2, 3, 4, 10, 100):
        top = collusion.hypotheses_for(owners, collusion.DEFAULT_COLLUDERS)
        shares = [1.0 / collusion.hypothesis_factor(1.0, owners, 4, k) for k in range(1, top + 1)]
        assert sum(shares) == pytest.approx(1.0)
    assert collusion.hypothesis_factor(7.0, 1, 4, 1) == 7.0  # one owner: nobody to collude with


def test_one_owner_or_one_hypothesis_is_the_single_owner_score() -> None:
    rng = np.random.default_rng(3)
    expected = rng.random((5, 64)) < 0.5
    soft = _reading(rng, expected, 1)
    assert collusion.owner_scores(soft, expected[:1], ["a"], 9) == score_many(
        soft, expected[:1], 9
    )
    names = [str(i) for i in range(5)]
    assert collusion.owner_scores(soft, expected, names, 9, 1) == score_many(soft, expected, 9)


@pytest.fixture(scope="module")
def averaged():
    """blob(5) marked for four customers at the default SNR; the average of three copies."""
    mesh = blob(5, seed=21)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"c" * 32)
    owners = ("alice", "bob", "carol", "dave")
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    copies = [api.embed(analysis, key, codewords[o]).vertices for o in owners[:3]]
    return api.analyze(Mesh.from_arrays(np.mean(copies, axis=0), mesh.faces)), key, codewords


def test_an_average_of_three_names_colluders_and_read_cells_shows_why(averaged) -> None:
    analysis, key, codewords = averaged
    scores = api.detect(analysis, key, codewords, n_candidates=4, stop_below=1e-6)
    assert min(scores[o].false_alarm_probability for o in ("alice", "bob", "carol")) <= 1e-6
    assert scores["dave"].false_alarm_probability > 1e-6
    best = min(scores, key=lambda o: scores[o].log10_false_alarm)
    assert scores[best].colluders and best not in scores[best].colluders
    assert set(scores[best].colluders) <= {"alice", "bob", "carol"}
    reading = robust.read_cells(analysis, key, codewords, best, 4, stop_below=1e-6)
    assert reading is not None and reading.score == scores[best]
    again = score(reading.scored, codewords[best], reading.tries)
    assert replace(again, colluders=scores[best].colluders) == scores[best]
    k = len(scores[best].colluders) + 1
    poses = robust.pose_count(analysis)
    ordinary = trend_factors(key, 4 * poses, poses)[0]  # an ordinary reading's share of them
    assert reading.tries == round(collusion.hypothesis_factor(
        ordinary, 4, collusion.DEFAULT_COLLUDERS, k))  # fmt: skip
    assert not np.allclose(reading.scored.z, reading.soft.z)
    assert math.isfinite(reading.score.log10_false_alarm)
