"""Reading a copy quantised to a coordinate grid (meshmark.core.robust.quantisation): the grid is
found from the suspect alone, rounding's variance is added to each cell's, and every suspect not
on a grid reads exactly as without it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import informed, quantisation
from meshmark.testing import attacks
from meshmark.testing.shapes import blob, rounded_box

MATCH_THRESHOLD = 1e-6
LEVELS = (1e-1, 1e-2, 1e-3)
MARGIN_QUANTILE = 1 - 1e-4  # as test_calibration: a valid p-value fails with probability < 1e-4
SECRETS = (0, 1, 2)


@pytest.fixture(scope="module")
def boxes():
    """rounded_box(4) (flat axis-aligned faces) marked for alice under three secrets: (the
    original, [(key, alice's codeword, the marked copy)])."""
    mesh = rounded_box(subdivisions=4)
    analysis = api.analyze(mesh)
    out = []
    for s in SECRETS:
        key = api.create_key(analysis, 64, secret=bytes([s + 1]) * 32)
        alice = owner_codeword(key.secret, "alice", 64)
        out.append((key, alice, mesh.with_vertices(api.embed(analysis, key, alice).vertices)))
    return mesh, out


def alice_score(mesh, key, alice, enabled: bool) -> float:
    saved = quantisation.ENABLED
    quantisation.ENABLED = enabled
    try:
        scores = api.detect(api.analyze(mesh), key, {"alice": alice}, n_candidates=1)
        return scores["alice"].log10_false_alarm
    finally:
        quantisation.ENABLED = saved


def test_the_grid_is_found_on_a_quantised_copy_and_nowhere_else(boxes) -> None:
    mesh, copies = boxes
    marked = copies[0][2]
    for bits in (7, 8, 10):
        q = attacks.quantise(marked, bits)
        V = marked.vertices
        step = quantisation.grid_steps(q.vertices)
        assert step is not None
        np.testing.assert_allclose(step, (V.max(0) - V.min(0)) / (2**bits - 1), rtol=1e-9)
        # noised after quantisation: no grid (read as any other copy)
        assert quantisation.grid_steps(attacks.add_noise(q, 0.001, seed=1).vertices) is None
    for other in (marked, attacks.add_noise(mesh, 0.002, seed=2), blob(4)):
        assert quantisation.grid_steps(other.vertices) is None


def test_a_quantised_box_reads_better_with_roundings_variance(boxes) -> None:
    """7-bit quantisation snaps the box's flat faces whole to one grid plane: a cell's rounding
    error does not average out, and read as if it did, those cells outvote the rest."""
    _, copies = boxes
    gains = []
    for key, alice, marked in copies:
        q = attacks.quantise(marked, 7)
        without, with_ = (alice_score(q, key, alice, e) for e in (False, True))
        gains.append(without - with_)  # log10 p: lower is stronger
    assert min(gains) >= 1.0, gains


def test_a_suspect_off_the_grid_reads_bit_for_bit_as_before(boxes) -> None:
    mesh, copies = boxes
    key, alice, marked = copies[0]
    codewords = {"alice": alice, "bob": owner_codeword(key.secret, "bob", 64)}
    for suspect in (marked, attacks.add_noise(marked, 0.003, seed=4), mesh):
        analysis = api.analyze(suspect)
        assert quantisation.analysis_grid(analysis) is None
        on = api.detect(analysis, key, codewords, n_candidates=2)
        quantisation.ENABLED = False
        try:
            off = api.detect(api.analyze(suspect), key, codewords, n_candidates=2)
        finally:
            quantisation.ENABLED = True
        assert on == off


def test_no_extra_variance_is_todays_cell_llr_bit_for_bit(boxes) -> None:
    _, copies = boxes
    key, _, marked = copies[0]
    q = attacks.quantise(marked, 7)
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(q.vertices)
    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import statistics

    faces = c_order(q.faces)
    W, S = statistics(u, faces, sample_area(u, faces), reader.cells)
    usable = float(key.params["reference_cell_area"]) * float(key.params["min_cell_weight"]) <= W
    args = (S, W, reader.offsets, reader.dither, key.params, usable)
    today = informed.trend_llr(*args)[0]
    assert np.array_equal(informed.cell_llr(*args), today)
    assert np.array_equal(informed.cell_llr(*args, None, None), today)
    if informed.stored_bias(key.params) is None:  # nothing else fitted: zero extra is the same
        assert np.array_equal(informed.cell_llr(*args, extra=np.zeros(len(S))), today)


def test_the_evidence_reading_reproduces_the_quantised_score(boxes) -> None:
    _, copies = boxes
    key, alice, marked = copies[1]
    analysis = api.analyze(attacks.quantise(marked, 7))
    assert quantisation.analysis_grid(analysis) is not None
    codewords = {o: owner_codeword(key.secret, o, 64) for o in ("alice", "bob", "carol")}
    scores = api.detect(analysis, key, codewords, n_candidates=3)
    for owner in codewords:
        r = robust.read_cells(analysis, key, codewords, owner, 3)
        assert r is not None and r.score == scores[owner]
    z = np.bincount(r.cell_bits, r.contribution, key.n_bits)
    np.testing.assert_allclose(z, r.soft.z, rtol=1e-9, atol=1e-12)


N_WRONG = 1200
N_UNMARKED = 600


@pytest.fixture(scope="module")
def quantised_innocents(boxes) -> np.ndarray:
    """False-alarm probabilities of innocent draws read with rounding's variance: wrong owners
    on the 7- and 8-bit copies marked for alice, and random codewords on the unmarked original
    quantised to 7 and 8 bits and on a quantised blob (n_candidates = 1 each)."""
    rng = np.random.default_rng(20261225)
    mesh, copies = boxes
    key, _, marked = copies[2]

    def codewords(n: int, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}{i}": rng.random(64) < 0.5 for i in range(n)}

    out = []
    for bits in (7, 8):
        for suspect, n in ((marked, N_WRONG // 2), (mesh, N_UNMARKED // 2),
                           (blob(4, seed=11), N_UNMARKED // 4)):  # fmt: skip
            analysis = api.analyze(attacks.quantise(suspect, bits))
            assert quantisation.analysis_grid(analysis) is not None
            scores = api.detect(analysis, key, codewords(n, f"q{bits}-"), n_candidates=1)
            out.append([s.false_alarm_probability for s in scores.values()])
    return np.concatenate(out)


def test_quantised_innocents_stay_calibrated(quantised_innocents) -> None:
    p = quantised_innocents
    assert len(p) >= 1000 and p.min() > MATCH_THRESHOLD
    assert np.count_nonzero(p < 1.0) >= 100  # draws that read something
    for level in LEVELS:
        count = int(np.count_nonzero(p <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(p), level)), (level, count)


@pytest.mark.parametrize("bits", [7, 8, 11])
def test_dracos_quantisation_is_found(boxes, bits: int) -> None:
    """Draco quantises every axis with one step (the largest side over 2^bits - 1), decoded to
    float32: the grid is found, at that step."""
    DracoPy = pytest.importorskip("DracoPy")
    marked = boxes[1][0][2]
    data = DracoPy.encode(marked.vertices.astype(np.float32), marked.faces.astype(np.uint32),
                          quantization_bits=bits)  # fmt: skip
    V = np.asarray(DracoPy.decode(data).points, np.float64)
    step = quantisation.grid_steps(V)
    assert step is not None
    side = float(np.max(marked.vertices.max(0) - marked.vertices.min(0)))
    np.testing.assert_allclose(step, side / (2**bits - 1), rtol=1e-4)


def test_the_dense_and_sorted_counts_of_cell_variance_agree(boxes, monkeypatch) -> None:
    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import recorded_statistics

    key, _, marked = boxes[1][0]
    q = attacks.quantise(marked, 7)
    grid = quantisation.grid_of(q.vertices)
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(q.vertices)
    faces = c_order(q.faces)
    W, S, layout = recorded_statistics(u, faces, sample_area(u, faces), reader.cells)
    args = (grid, u, faces, reader.cells.normals, layout, len(S))
    dense = quantisation.cell_variance(*args)
    monkeypatch.setattr(quantisation, "DENSE_GROUPS", 0)
    np.testing.assert_allclose(quantisation.cell_variance(*args), dense, rtol=1e-12)
    assert np.all(dense >= 0) and np.any(dense > 0)


def test_a_cell_without_samples_gets_no_rounding_variance_and_no_warning(boxes) -> None:
    """A cropped copy leaves cells empty: their variance is 0, not 0 / 0 (a NaN and a
    RuntimeWarning on the user's stderr), and the others are unchanged."""
    import warnings

    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import recorded_statistics

    key, _, marked = boxes[1][0]
    q = attacks.crop(attacks.quantise(marked, 7), 0.5)
    grid = quantisation.grid_of(q.vertices)
    assert grid is not None
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(q.vertices)
    faces = c_order(q.faces)
    W, S, layout = recorded_statistics(u, faces, sample_area(u, faces), reader.cells)
    empty = np.bincount(layout.cell.astype(np.int64), layout.weight, len(S)) == 0
    assert np.any(empty) and not np.all(empty)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        variance = quantisation.cell_variance(grid, u, faces, reader.cells.normals, layout, len(S))
    assert np.all(np.isfinite(variance)) and np.all(variance[empty] == 0)
    assert np.any(variance[~empty] > 0)
