"""The Taubin-trend reading's lean gate (meshmark.core.robust.reading.trend_leans): on a
generated shape that matches nothing it skips trend readings, the correction still counts them
(every factor and every ordinary reading's score bit for bit as without the gate), a heavily
Taubin-smoothed copy is still named as without it, and the evidence reading gates alike."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import informed, reading
from meshmark.core.robust.analysis import c_order, own
from meshmark.core.robust.cells import reader_of
from meshmark.core.robust.collusion import owner_scores
from meshmark.core.robust.poses import pose_count, pose_hypotheses, samples
from meshmark.core.statistics import score_many
from meshmark.testing import attacks
from meshmark.testing.shapes import blob, rounded_box

OWNERS = ("alice", "bob", "carol", "dave")
LEAN = reading.TREND_LEAN  # the tree's gate


@pytest.fixture(scope="module")
def rounded():
    mesh = rounded_box(5, exponent=6.0)
    key = api.create_key(api.analyze(mesh), 64, secret=b"\x0b" * 32)
    return key, {o: owner_codeword(key.secret, o, 64) for o in OWNERS}


@pytest.fixture(scope="module")
def unrelated():
    """Another rounded box, rescaled: it fills the key's poses and asks for a trend, as the
    crawl's unrelated suspects do (an unrelated box fills none)."""
    mesh = rounded_box(5, exponent=6.0)
    return api.analyze(mesh.with_vertices(mesh.vertices * np.array([1.4, 0.8, 1.1])))


def traced(analysis, key, codewords, lean, monkeypatch, **kw):
    """(detect's scores, [(factor, scores) of every owner_scores call], trend readings read)."""
    calls: list = []
    reads = [0]
    real_scores, real_band = reading.owner_scores, informed.trend_soft_bits

    def scores(soft, expected, owners, tries, colluders, singles=None):
        out = real_scores(soft, expected, owners, tries, colluders, singles)
        calls.append((tries, out))
        return out

    def band(*a, **k):
        reads[0] += 1
        return real_band(*a, **k)

    monkeypatch.setattr(reading, "TREND_LEAN", lean)
    monkeypatch.setattr(reading, "owner_scores", scores)
    monkeypatch.setattr(informed, "trend_soft_bits", band)
    found = robust.detect(analysis, key, codewords, len(codewords), **kw)
    monkeypatch.setattr(reading, "owner_scores", real_scores)
    monkeypatch.setattr(informed, "trend_soft_bits", real_band)
    return found, calls, reads[0]


def test_the_gate_skips_trend_readings_and_keeps_the_count(rounded, unrelated, monkeypatch):
    key, codewords = rounded
    poses = pose_count(own(unrelated))
    ordinary, banded = reading.trend_factors(key, len(codewords) * poses, poses)
    assert banded is not None
    before, calls_before, read_before = traced(unrelated, key, codewords, None, monkeypatch,
                                               stop_below=1e-6)  # fmt: skip
    after, calls_after, read_after = traced(unrelated, key, codewords, LEAN,
                                            monkeypatch, stop_below=1e-6)  # fmt: skip
    assert LEAN is not None
    assert 0 <= read_after < read_before  # trend readings skipped on a shape that matches nothing
    # the planned count: every reading corrected by trend_factors' two factors, gate or not
    assert ordinary in {t for t, _ in calls_after}
    assert {t for t, _ in calls_before} | {t for t, _ in calls_after} <= {ordinary, banded}
    # every ordinary reading read and scored as without the gate, bit for bit
    assert [s for t, s in calls_before if t == ordinary] == [
        s for t, s in calls_after if t == ordinary
    ]
    # and every trend reading the gate read is one read without it, with the same scores
    kept = [s for t, s in calls_after if t == banded]
    assert all(s in [r for t, r in calls_before if t == banded] for s in kept)
    for owner, s in after.items():  # a skipped test has p = 1: no probability falls
        assert s.log10_false_alarm >= before[owner].log10_false_alarm
        if s != before[owner]:
            assert any(r == before[owner] for t, rs in calls_before if t == banded for r in rs)


@pytest.fixture(scope="module")
def smoothed():
    mesh = blob(subdivisions=4, seed=3)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"\x0c" * 32)
    codewords = {o: owner_codeword(key.secret, o, 64) for o in OWNERS}
    copy = mesh.with_vertices(api.embed(analysis, key, codewords["bob"]).vertices)
    return key, codewords, api.analyze(attacks.taubin_smooth(copy, 60))


def test_a_heavily_taubin_smoothed_copy_is_named_as_without_the_gate(smoothed, monkeypatch):
    key, codewords, analysis = smoothed
    for stop in (None, 1e-6):
        before, _, read_before = traced(analysis, key, codewords, None, monkeypatch,
                                        stop_below=stop)  # fmt: skip
        after, _, _ = traced(analysis, key, codewords, LEAN, monkeypatch,
                             stop_below=stop)  # fmt: skip
        assert read_before > 0
        assert after == before
        assert after["bob"].log10_false_alarm <= -6


def test_the_evidence_reading_gates_as_detect(rounded, unrelated, smoothed):
    for analysis, key, codewords in ((unrelated, *rounded), (smoothed[2], *smoothed[:2])):
        for stop in (None, 1e-6):
            found = robust.detect(analysis, key, codewords, len(codewords), stop_below=stop)
            for owner in codewords:
                cells = robust.read_cells(analysis, key, codewords, owner, len(codewords),
                                          stop_below=stop)  # fmt: skip
                assert cells is not None and cells.score == found[owner]


def test_the_gate_reads_no_trend_where_nothing_was_read(rounded):
    key, codewords = rounded
    expected = np.array([codewords[o] for o in OWNERS], bool)
    singles: list = []
    owner_scores(reading._nothing_read(64), expected, list(OWNERS), 48, 4, singles)
    assert len(singles) == len(OWNERS) and reading.trend_leans(singles) is False
    assert reading.trend_leans([]) is False


def test_the_gate_is_the_owners_bonferroni_of_the_best_single_score(rounded, unrelated, smoothed):
    """The lean: best single-owner p x owners <= TREND_LEAN, the same decision as scoring the
    reading against the owners with that count (statistics.score_many); the unrelated shape's
    poses do not lean, the smoothed copy's first pose does."""
    seen = set()
    for analysis, key, codewords in ((unrelated, *rounded), (smoothed[2], *smoothed[:2])):
        expected = np.array([codewords[o] for o in OWNERS], bool)
        mine = own(analysis)
        for _, u, area, signs in pose_hypotheses(mine, key, reader_of(key)):
            su, f, a = samples(mine, key, u, c_order(mine.mesh.faces), area)
            soft = reading.read_pose(su, f, key, None, a, signs)
            singles: list = []
            owner_scores(soft, expected, list(OWNERS), 48, 4, singles)
            direct = min(s.log10_false_alarm for s in score_many(soft, expected, len(OWNERS)))
            assert reading.trend_leans(singles) is bool(direct <= np.log10(LEAN))
            seen.add((analysis is unrelated, reading.trend_leans(singles)))
    assert (True, False) in seen and (False, True) in seen and (True, True) not in seen
