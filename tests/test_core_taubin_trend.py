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


def _reference_reading():
    """informed's trend_llr and trend_soft_bits as they were before the Taubin reading's cost
    was cut (main at f98e51b): every fit and likelihood made in full, the Taubin reading's
    untrended fit made again, each grid point's likelihood alone. What the cheaper code must
    equal bit for bit (bench/scan/TREND_COST.md)."""
    from meshmark.core.robust import informed as inf

    def terms_of(x, half):
        x2 = x**2
        return 0.5 * (x + half) ** 2, 0.5 * (x - half) ** 2, 0.5 * x2, x2

    def densities(x, half, var, terms=None):
        t0, t1, to = (terms_of(x, half) if terms is None else terms)[:3]
        return (inf._LOG_INLIER - t0 / var, inf._LOG_INLIER - t1 / var,
                inf._LOG_OUTLIER - to / (inf.OUTLIER_WIDTH**2 * var))  # fmt: skip

    def responsibilities(x, half, var, terms=None):
        l0, l1, lo = densities(x, half, var, terms)
        total = np.logaddexp(np.logaddexp(l0, l1) + inf._LOG_HALF, lo)
        p0 = np.exp(l0 + inf._LOG_HALF - total)
        p1 = np.exp(l1 + inf._LOG_HALF - total)
        return p0, p1, p0 + p1

    def log_likelihood(x, half, var, terms=None):
        l0, l1, lo = densities(x, half, var, terms)
        return float(np.sum(np.logaddexp(np.logaddexp(l0, l1) + inf._LOG_HALF, lo)
                            - 0.5 * np.log(2.0 * np.pi * var)))  # fmt: skip

    def profile(x, half, var, terms=None):
        return max(log_likelihood(x, half, var * s, terms) for s in inf.PROFILE_GRID)

    def fit(x, half, area, floor, rounds=inf.SIGMA_ROUNDS, likelihood=True, terms=None):
        terms = terms_of(x, half) if terms is None else terms
        beyond = (terms[3] - half**2) * area
        nearer = (np.abs(x) - np.abs(half)) ** 2 * area
        sigma2 = max(inf.median(beyond) / 0.455, inf.median(nearer) / 0.455, floor)
        for _ in range(rounds):
            resp = responsibilities(x, half, sigma2 / area, terms)[2]
            total = max(float(np.sum(resp)), 1e-12)
            sigma2 = max(float(np.sum(resp * beyond)) / total,
                         float(np.sum(resp * nearer)) / total, floor)  # fmt: skip
        return sigma2, (profile(x, half, sigma2 / area, terms) if likelihood else float("nan"))

    def fit_trend(x, half, area, floor, b):
        weight = area.copy()
        alpha = 0.0
        for _ in range(inf.TREND_START_ROUNDS):
            alpha = float(np.sum(weight * b * x) / max(float(np.sum(weight * b * b)), 1e-300))
            r = x - alpha * b
            scale = 1.4826 * inf.median(np.abs(r - inf.median(r))) + 1e-300
            weight = area * np.clip(1.0 - (r / (4.685 * scale)) ** 2, 0.0, None) ** 2
            if not np.any(weight > 0):
                weight = area.copy()
        r = x - alpha * b
        terms = terms_of(r, half)
        sigma2 = fit(r, half, area, floor, likelihood=False, terms=terms)[0]
        for _ in range(inf.TREND_ROUNDS):
            p0, p1, inlier = responsibilities(r, half, sigma2 / area, terms)
            w = area * (inlier + (1.0 - inlier) / inf.OUTLIER_WIDTH**2)
            m = (p1 - p0) * half
            alpha = float(np.sum(w * b * (x - m)) / max(float(np.sum(w * b * b)), 1e-300))
            r = x - alpha * b
            terms = terms_of(r, half)
            sigma2 = fit(r, half, area, floor, likelihood=False, terms=terms)[0]
        return alpha, sigma2, profile(r, half, sigma2 / area, terms)

    def trend_llr(S, W, S0, dither, params, usable, trend=None, base=None):
        step = float(params["qim_step"])
        t0, t1 = inf.hypotheses(S0, dither, step, float(params.get("compensation", 1.0)),
                                inf.modulation_of(params))  # fmt: skip
        x = (S - 0.5 * (t0 + t1))[usable]
        half = 0.5 * (t1 - t0)[usable]
        reference = float(params["reference_cell_area"])
        area = np.minimum(W[usable], reference) / reference
        out = np.zeros(len(S))
        if len(x) == 0:
            return out, False
        floor = (inf.SIGMA_FLOOR * step) ** 2
        sigma2, loglik = fit(x, half, area, floor)
        bias = inf.stored_bias(params)
        if (bias is not None and sigma2 >= (inf.BIAS_MIN_SIGMA * step) ** 2
                and np.any(bias[usable] != 0)):  # fmt: skip
            alpha, sigma2_b, loglik_b = fit_trend(x, half, area, floor, bias[usable])
            if alpha > 0 and loglik_b - inf.TREND_PENALTY * np.log(len(x)) > loglik:
                x, sigma2, loglik = x - alpha * bias[usable], sigma2_b, loglik_b
        kept = False
        if trend is not None and inf.TREND_GAIN * sigma2 >= floor:
            b = np.asarray(trend(), np.float64)[usable]
            if np.any(b != 0):
                alpha, sigma2_t, loglik_t = fit_trend(x, half, area, floor, b)
                penalty = inf.TREND_PENALTY * np.log(len(x))
                if (alpha > 0 and sigma2_t <= inf.TREND_GAIN * sigma2
                        and loglik_t - penalty > loglik):  # fmt: skip
                    x, sigma2, kept = x - alpha * b, sigma2_t, True
        l0, l1, lo = densities(x, half, sigma2 / area)
        llr = np.logaddexp(l1, lo) - np.logaddexp(l0, lo)
        out[usable] = np.clip(llr, -inf.CELL_CLIP, inf.CELL_CLIP)
        return out, kept

    def trend_soft_bits(S, W, S0, dither, table_bits, params, n_bits, trend, base=None):
        reference = float(params["reference_cell_area"])
        usable = reference * float(params["min_cell_weight"]) <= W
        llr, kept = trend_llr(S, W, S0, dither, params, usable, trend)
        return inf._soft(llr, usable, table_bits, n_bits) if kept else None

    return trend_llr, trend_soft_bits


@pytest.fixture(scope="module")
def suspects(marked):
    """A QIM key on a blob and an antipodal one (its stored noise bias fitted) on a rounded box,
    each with the suspects whose readings differ in kind: a marked copy, 1 % noise (the trends
    fitted, not kept; the bias kept), 60 Taubin steps (the Taubin trend kept), 30 Laplacian steps,
    and an unrelated shape of the key's kind."""
    from meshmark.testing.shapes import rounded_box

    key, codewords, copy = marked
    out = [(key, codewords, [copy, attacks.add_noise(copy, 0.01, seed=1),
                             attacks.taubin_smooth(copy, 60), attacks.laplacian_smooth(copy, 30),
                             blob(subdivisions=4, seed=11)])]  # fmt: skip
    box = rounded_box(4, exponent=6.0)
    analysis = api.analyze(box)
    akey = api.create_key(analysis, 64, secret=b"\x09" * 32, params={"modulation": "antipodal"})
    acodewords = {o: owner_codeword(akey.secret, o, 64) for o in OWNERS}
    acopy = box.with_vertices(api.embed(analysis, akey, acodewords["bob"]).vertices)
    other = rounded_box(4, exponent=4.0)
    other = other.with_vertices(other.vertices * np.array([1.4, 0.8, 1.1]))
    out.append((akey, acodewords, [acopy, attacks.add_noise(acopy, 0.01, seed=1),
                                   attacks.taubin_smooth(acopy, 60), other]))  # fmt: skip
    return out


def test_the_cheaper_trend_reading_is_the_reference_bit_for_bit(suspects, monkeypatch) -> None:
    """Every pose's ordinary and Taubin-trend reading, and detect's every score with and without
    the early stop, against :func:`_reference_reading` swapped in: the same bits (kept trends
    and rejected ones, the bias fitted and not)."""
    from meshmark.core.robust import informed as inf
    from meshmark.core.robust.analysis import c_order
    from meshmark.core.robust.cells import reader_of
    from meshmark.core.robust.poses import pose_hypotheses, samples

    ref_llr, ref_soft = _reference_reading()
    monkeypatch.setattr(reading, "TAUBIN_TREND", True)
    kinds = set()
    read = 0
    for key, codewords, meshes in suspects:
        for mesh in meshes:
            analysis = api.analyze(mesh)
            mine = own(analysis)
            faces = c_order(mine.mesh.faces)
            reader = reader_of(key)
            got, want = [], []
            for out, patched in ((got, False), (want, True)):
                with monkeypatch.context() as m:
                    if patched:
                        m.setattr(inf, "trend_llr", ref_llr)
                        m.setattr(inf, "trend_soft_bits", ref_soft)
                    for _, pose_u, area, signs in pose_hypotheses(mine, key, reader):
                        u, f, a = samples(mine, key, pose_u, faces, area)
                        soft, band = reading.read_pose_hypotheses(u, f, key, reader, a, signs)
                        assert band is not None
                        out.append((soft, band()))
                    for stop in (None, 1e-6):
                        out.append(robust.detect(analysis, key, codewords, 3, stop_below=stop))
            assert len(got) == len(want)
            for g, w in zip(got, want, strict=True):
                if isinstance(g, dict):
                    assert g == w
                    continue
                for a, b in zip(g, w, strict=True):
                    assert (a is None) == (b is None)
                    kinds.add(a is None)
                    read += 1
                    if a is not None:
                        for field in ("z", "erased", "carriers"):
                            assert np.array_equal(getattr(a, field), getattr(b, field))
    assert kinds == {True, False}  # Taubin trends kept and rejected both compared
    assert read > 20
