"""The Taubin-trend reading hypothesis (meshmark.core.robust.reading.read_pose_hypotheses): a
heavily Taubin-smoothed copy is named through it, its count shares the budget, it is read only
when the ordinary reading names nobody, and the evidence reading reproduces it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.robust import reading
from meshmark.core.robust.analysis import own
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob", "carol")


@pytest.fixture(scope="module")
def marked():
    mesh = blob(subdivisions=4, seed=3)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"\x07" * 32)
    codewords = {o: owner_codeword(key.secret, o, 64) for o in OWNERS}
    copy = mesh.with_vertices(api.embed(analysis, key, codewords["alice"]).vertices)
    return key, codewords, copy


@pytest.fixture(scope="module")
def taubin60(marked):
    """60 of MeshLab's Taubin steps: the ordinary reading's trend (a Laplacian's shrinkage)
    does not model the band-pass, and the mark is not named without the Taubin trend."""
    key, codewords, copy = marked
    return api.analyze(attacks.taubin_smooth(copy, 60))


def scores(analysis, key, codewords, flag: bool, monkeypatch, **kw) -> dict[str, float]:
    monkeypatch.setattr(reading, "TAUBIN_TREND", flag)
    found = robust.detect(analysis, key, codewords, len(codewords), **kw)
    return {o: s.log10_false_alarm for o, s in found.items()}


def test_heavy_taubin_smoothing_is_named_through_the_taubin_trend(marked, taubin60, monkeypatch):
    key, codewords, _ = marked
    before = scores(taubin60, key, codewords, False, monkeypatch)
    after = scores(taubin60, key, codewords, True, monkeypatch)
    assert before["alice"] > -6 >= after["alice"]
    assert min(after[o] for o in ("bob", "carol")) > -2


def test_the_two_readings_share_each_candidate_budget(marked, monkeypatch) -> None:
    key, _, _ = marked
    for poses in (1, 3, 7):
        for candidates in (1, 4):
            ordinary, banded = reading.trend_factors(key, candidates * poses, poses)
            assert isinstance(ordinary, int) and isinstance(banded, int)
            # poses ordinary readings and poses trend readings: the candidate's whole budget
            assert math.isclose(poses / ordinary + poses / banded, 1.0 / candidates)
    monkeypatch.setattr(reading, "TAUBIN_TREND", False)
    assert reading.trend_factors(key, 12, 3) == (12, None)
    monkeypatch.setattr(reading, "TAUBIN_TREND", True)
    params = {k: v for k, v in key.params.items() if k != "cell_offsets"}
    blind = AssetKey(key.secret, key.profile, key.n_bits, params)
    assert reading.trend_factors(blind, 12, 3) == (12, None)  # no informed reading: no trend


def test_an_ordinary_score_pays_one_more_pose_of_the_count(marked, monkeypatch) -> None:
    """Where the ordinary reading wins, its score is the one before the hypothesis times
    (poses + 1) / poses, exactly."""
    key, codewords, copy = marked
    analysis = api.analyze(attacks.add_noise(copy, 0.004, seed=2))
    poses = robust.pose_count(own(analysis))
    before = scores(analysis, key, codewords, False, monkeypatch)
    after = scores(analysis, key, codewords, True, monkeypatch)
    assert before["alice"] < -6
    assert after["alice"] == pytest.approx(before["alice"] + math.log10((poses + 1) / poses))


def test_the_trend_reading_is_read_only_while_nobody_is_named(marked, taubin60, monkeypatch):
    key, codewords, copy = marked
    calls = []
    made = reading.taubin_smooth
    monkeypatch.setattr(reading, "taubin_smooth", lambda *a: calls.append(1) or made(*a))
    light = api.analyze(attacks.taubin_smooth(copy, 10))
    assert scores(light, key, codewords, True, monkeypatch, stop_below=1e-6)["alice"] < -6
    assert calls == []  # named by the ordinary reading of the first pose: not read
    assert scores(taubin60, key, codewords, True, monkeypatch, stop_below=1e-6)["alice"] < -6
    assert calls  # the ordinary reading named nobody: read


def test_read_cells_reproduces_the_taubin_reading(marked, taubin60, monkeypatch) -> None:
    key, codewords, _ = marked
    monkeypatch.setattr(reading, "TAUBIN_TREND", True)
    found = robust.detect(taubin60, key, codewords, 3, stop_below=1e-6)
    cells = robust.read_cells(taubin60, key, codewords, "alice", 3, stop_below=1e-6)
    assert cells is not None and cells.taubin
    assert cells.score == found["alice"]
    poses = robust.pose_count(own(taubin60))
    assert cells.tries % (3 * poses * (poses + 1)) == 0  # the trend reading's factor
    z = np.bincount(cells.cell_bits, cells.contribution, key.n_bits)
    np.testing.assert_allclose(z, cells.soft.z, atol=1e-9)
