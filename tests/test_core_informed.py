"""Informed reading (meshmark.core.robust.informed): keys of schema 3 carry the original's cell
offsets, and the reader decides per cell between the two values the mark could have put there."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import bit_accuracy
from meshmark.core.robust import informed
from meshmark.core.robust.analysis import sample_area
from meshmark.core.robust.cells import statistics
from meshmark.core.robust.embedding import embedding_plan
from meshmark.core.robust.layout import DISPLACEMENT_SCHEMA
from meshmark.testing import attacks
from meshmark.testing.shapes import blob


def as_schema_2(key: AssetKey) -> AssetKey:
    """The key as meshmark wrote it before informed reading (no offsets, schema 2)."""
    params = {k: v for k, v in key.params.items() if k != informed.OFFSETS_FIELD}
    return AssetKey(key.secret, key.profile, key.n_bits, {**params, "schema": 2})


@pytest.fixture(scope="module")
def marked():
    mesh = blob(subdivisions=4)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=bytes(range(32)), params={"modulation": "qim"})
    bits = owner_codeword(key.secret, "alice", 64)
    V = api.embed(analysis, key, bits).vertices
    return mesh, analysis, key, bits, mesh.with_vertices(V)


def test_new_keys_carry_the_original_offsets(marked) -> None:
    _, analysis, key, _, _ = marked
    assert key.params["schema"] == DISPLACEMENT_SCHEMA  # schema 3's fields and a layout
    S0 = informed.original_offsets(key.params)
    plan = embedding_plan(analysis, key)
    assert S0 is not None and S0.shape == plan.S0.shape
    np.testing.assert_allclose(S0, plan.S0, rtol=0, atol=1e-6)  # float32 of what the plan reads
    assert AssetKey.from_bytes(key.to_bytes()) == key


def test_an_older_key_reads_blind(marked) -> None:
    key = marked[2]
    old = robust.read_key(as_schema_2(key))
    assert old.params["schema"] == robust.SCHEMA and old.params["cell_offsets"] is None
    assert robust.reader_of(old).offsets is None
    assert robust.reader_of(key).offsets is not None


def test_an_unattacked_copy_sits_on_its_bits_hypothesis(marked) -> None:
    _, analysis, key, bits, copy = marked
    plan = embedding_plan(analysis, key)
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(copy.vertices)
    _, S = statistics(u, plan.faces, sample_area(u, plan.faces), reader.cells)
    step = float(key.params["qim_step"])
    t0, t1 = informed.hypotheses(reader.offsets, reader.dither, step, key.params["compensation"])
    t = np.where(bits[reader.table_bits], t1, t0)
    assert np.median(np.abs(S - t)) < 0.05 * step
    np.testing.assert_allclose(np.abs(t1 - t0), key.params["compensation"] * step / 2)


def test_unattacked_reads_every_bit_informed_and_blind(marked) -> None:
    _, _, key, bits, copy = marked
    a = api.analyze(copy)
    for k in (key, as_schema_2(key)):
        soft = api.extract(a, k)
        assert bit_accuracy(bits, soft.bits, soft.erased) == 1.0


def test_informed_reading_outreads_blind_under_noise(marked) -> None:
    _, _, key, bits, copy = marked
    blind_key = as_schema_2(key)
    gain = []
    for seed in range(3):
        a = api.analyze(attacks.add_noise(copy, 0.01, seed=seed))
        acc = [bit_accuracy(bits, s.bits, s.erased)
               for s in (api.extract(a, key), api.extract(a, blind_key))]  # fmt: skip
        gain.append(acc[0] - acc[1])
    assert np.mean(gain) > 0.1


def test_a_far_cell_counts_for_little() -> None:
    """The mixture: a cell far from both hypotheses gets a log-likelihood ratio near zero, one on
    a hypothesis a confident one."""
    rng = np.random.default_rng(3)
    c = 400
    S0 = rng.uniform(0, 1, c)
    dither = rng.uniform(0, 1, c)
    params = {"qim_step": 0.1, "compensation": 0.75, "reference_cell_area": 1.0}
    t0, t1 = informed.hypotheses(S0, dither, 0.1, 0.75)
    S = np.where(np.arange(c) % 2 == 0, t1, t0) + rng.normal(0, 0.01, c)
    S[:10] += 5.0  # ten cells moved 50 steps away
    llr = informed.cell_llr(S, np.ones(c), S0, dither, params, np.ones(c, bool))
    assert np.all(np.abs(llr[:10]) < 0.5)
    assert np.mean(np.sign(llr[10:]) == np.where(np.arange(10, c) % 2 == 0, 1, -1)) > 0.95


def test_innocent_codewords_on_attacked_informed_readings_are_calibrated(marked) -> None:
    """Wrong owners on noisy copies and on two owners' averaged copy: the informed reading's
    p-values stay valid (tests/test_calibration.py covers the unattacked and unmarked draws, with
    keys that now read informed)."""
    mesh, analysis, key, bits, copy = marked
    bob = api.embed(analysis, key, owner_codeword(key.secret, "bob", 64)).vertices
    suspects = [
        attacks.add_noise(copy, 0.01, seed=11),
        attacks.add_noise(copy, 0.02, seed=12),
        mesh.with_vertices(0.5 * (copy.vertices + bob)),
    ]
    rng = np.random.default_rng(7)
    p = []
    for suspect in suspects:
        codewords = {f"w{i}": rng.random(64) < 0.5 for i in range(400)}
        scores = api.detect(api.analyze(suspect), key, codewords, n_candidates=1)
        p.extend(s.false_alarm_probability for s in scores.values())
    p = np.array(p)
    assert p.min() > 1e-6
    for level in (0.1, 0.01):
        assert np.count_nonzero(p <= level) <= binom.ppf(1 - 1e-4, len(p), level)


@pytest.fixture()
def no_trend(monkeypatch):
    """Read as before the smoothing trend: ``TREND_GAIN`` 0 never fits one."""

    def use(off: bool) -> None:
        monkeypatch.setattr(informed, "TREND_GAIN", 0.0 if off else 0.5)

    return use


@pytest.mark.parametrize("shape", ["blob", "rounded_box"])
def test_heavy_smoothing_is_read_through_the_smoothing_trend(no_trend, shape) -> None:
    from meshmark.testing import shapes

    mesh = getattr(shapes, shape)(4)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=bytes(range(32)))
    bits = owner_codeword(key.secret, "alice", 64)
    copy = mesh.with_vertices(api.embed(analysis, key, bits).vertices)
    # heavy enough that the reading without the trend fails (blob's key since the calibration's
    # prediction-led search, a 5 % larger step, read 50 iterations without it)
    smoothed = api.analyze(attacks.laplacian_smooth(copy, 80))
    p = {}
    for off in (True, False):
        no_trend(off)
        p[off] = api.detect(smoothed, key, {"alice": bits}, 1)["alice"].false_alarm_probability
    assert p[True] > 1e-6  # what the reading without the trend gets: the case is a real one
    assert p[False] <= 1e-9


def test_the_trend_leaves_unsmoothed_copies_as_they_read(marked, no_trend) -> None:
    _, _, key, _, copy = marked
    for suspect in (copy, attacks.add_noise(copy, 0.005, seed=3), attacks.add_noise(copy, 0.01)):
        analysis = api.analyze(suspect)
        z = {}
        for off in (True, False):
            no_trend(off)
            z[off] = api.extract(analysis, key).z
        np.testing.assert_array_equal(z[True], z[False])


def test_the_trend_is_how_smoothing_moves_the_cells(marked) -> None:
    """Half the umbrella steps move the cells by about half as much: the trend is the
    direction a smoothing attack moves each cell in."""
    from meshmark.core.robust.reading import smoothing_trend

    _, analysis, key, _, copy = marked
    reader = robust.reader_of(key)
    faces = np.ascontiguousarray(copy.faces)
    u = robust.stored_pose(key).coordinates(copy.vertices)
    trend = smoothing_trend(u, faces, reader.cells)
    smoothed = robust.stored_pose(key).coordinates(attacks.laplacian_smooth(copy, 30).vertices)
    moved = (statistics(smoothed, faces, sample_area(smoothed, faces), reader.cells)[1]
             - statistics(u, faces, sample_area(u, faces), reader.cells)[1])  # fmt: skip
    use = statistics(u, faces, sample_area(u, faces), reader.cells)[0] > 0
    assert np.corrcoef(trend[use], moved[use])[0, 1] > 0.95
