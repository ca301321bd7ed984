"""What an evidence report is drawn from: the reader's cells and the statistic's null, both the
same figures the scan reports (robust.read_cells, statistics.null_distribution)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.core.statistics import null_distribution, score
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob", "carol")


@pytest.fixture(scope="module")
def marked():
    """blob(4) marked for bob at 55 dB, its key and every owner's codeword."""
    mesh = blob(4, seed=5)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"e" * 32, target_snr_db=55.0)
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in OWNERS}
    V = api.embed(analysis, key, codewords["bob"], target_snr_db=55.0).vertices
    return Mesh.from_arrays(V, mesh.faces), key, codewords


@pytest.mark.parametrize("attack", ["none", "noise", "reposed"])
def test_read_cells_reads_the_pose_and_score_detect_reports(marked, attack):
    mesh, key, codewords = marked
    if attack == "noise":
        mesh = attacks.add_noise(mesh, 0.002, seed=1)
    elif attack == "reposed":
        rotation, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
        mesh = Mesh.from_arrays(mesh.vertices @ rotation.T * 2.5 + 7.0, mesh.faces)
    analysis = api.analyze(mesh)
    scores = api.detect(analysis, key, codewords, n_candidates=3, stop_below=1e-6)
    for owner in OWNERS:
        reading = robust.read_cells(analysis, key, codewords, owner, 3, stop_below=1e-6)
        assert reading is not None
        assert reading.score == scores[owner]
        again = score(reading.scored, codewords[owner], reading.tries)
        assert replace(again, colluders=scores[owner].colluders) == scores[owner]
    if attack == "reposed":
        assert reading.pose.startswith("own")


def test_cell_votes_sum_to_the_bits_read(marked):
    mesh, key, codewords = marked
    analysis = api.analyze(attacks.add_noise(mesh, 0.002, seed=2))
    r = robust.read_cells(analysis, key, codewords, "bob")
    z = np.bincount(r.cell_bits, r.contribution, key.n_bits)
    np.testing.assert_allclose(z, r.soft.z, rtol=1e-9, atol=1e-12)
    assert np.all(np.abs(r.vote) <= 3.0)


def test_the_owners_cells_agree_and_cover_the_surface(marked):
    mesh, key, codewords = marked
    analysis = api.analyze(mesh)
    own = robust.read_cells(analysis, key, codewords, "bob")
    other = robust.read_cells(analysis, key, codewords, "alice")
    read = own.reliability > 0
    weighted = lambda r: float(np.sum(r.reliability * r.agreement) / np.sum(r.reliability))  # noqa: E731
    assert weighted(own) > 0.8
    assert abs(weighted(other)) < 0.5
    assert np.count_nonzero(own.vertex_cell >= 0) > 0.5 * len(mesh.vertices)
    assert np.all(own.vertex_cell < len(own.centres))
    assert read.sum() > key.n_bits
    # the undistorted coordinates are the copy itself up to a rigid motion
    x = own.coordinates * own.axis_scale
    d = lambda P: np.linalg.norm(P[mesh.faces[:, 0]] - P[mesh.faces[:, 1]], axis=1)  # noqa: E731
    np.testing.assert_allclose(d(x), d(mesh.vertices), rtol=1e-6, atol=1e-9)


def test_an_unrelated_model_reads_nothing_or_disagrees(marked):
    _, key, codewords = marked
    analysis = api.analyze(blob(4, seed=11))
    reading = robust.read_cells(analysis, key, codewords, "bob")
    scores = api.detect(analysis, key, codewords)
    if reading is None:
        assert scores["bob"].bits_total == 0
    else:
        assert reading.score == scores["bob"]
        again = score(reading.scored, codewords["bob"], reading.tries)
        assert replace(again, colluders=scores["bob"].colluders) == scores["bob"]


def test_null_distribution_is_the_one_the_score_comes_from(marked):
    mesh, key, codewords = marked
    analysis = api.analyze(attacks.add_noise(mesh, 0.003, seed=4))
    reading = robust.read_cells(analysis, key, codewords, "bob", 3)
    null = null_distribution(reading.scored, codewords["bob"], reading.tries)
    assert null.score == score(reading.scored, codewords["bob"], reading.tries)
    assert null.pmf.sum() == pytest.approx(1.0, abs=1e-12)
    assert len(null.pmf) == int(null.weights.sum()) + 1
    tail = null.log10_tail()[null.observed] + math.log10(reading.tries)
    assert min(tail, 0.0) == pytest.approx(null.score.log10_false_alarm, abs=1e-9)
    a = null.threshold_agreement(1e-6)
    assert a is not None
    assert null.log10_tail()[a] + math.log10(reading.tries) <= -6
    assert null.log10_tail()[a - 1] + math.log10(reading.tries) > -6
