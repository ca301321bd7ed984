"""The blind stage's short cuts change no score: compared with a straightforward recomputation
(bench/scan/BLIND_COST.md)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from meshmark.core.robust import collusion
from meshmark.core.statistics import MatchScore, SoftBits, score_many


def _reference_owner_scores(
    soft: SoftBits, expected: np.ndarray, owners: list[str], tries: int, colluders: int
) -> list[MatchScore]:
    """owner_scores without any short cut: every colluder hypothesis scored."""
    top = collusion.hypotheses_for(len(expected), colluders)
    if top <= 1:
        return score_many(soft, expected, tries)
    single = score_many(soft, expected, 1)
    f1 = collusion.hypothesis_factor(tries, len(expected), colluders, 1)
    best = [collusion._corrected(s, f1) for s in single]
    factor = collusion.hypothesis_factor(tries, len(expected), colluders, 2)
    for k in range(2, top + 1):
        for rows, others in collusion.colluder_groups(single, k):
            scores = score_many(collusion.residual(soft, expected, others), expected[rows], 1)
            names = tuple(owners[i] for i in others)
            for j, s in zip(rows, scores, strict=True):
                s = replace(collusion._corrected(s, factor), colluders=names)
                if s.log10_false_alarm < best[j].log10_false_alarm:
                    best[j] = s
    return best


@pytest.mark.parametrize("n_owners", [1, 2, 3, 5, 9])
@pytest.mark.parametrize("erased_share", [1.0, 0.0, 0.5, 0.97])
def test_owner_scores_same_as_full_recomputation(n_owners: int, erased_share: float) -> None:
    rng = np.random.default_rng(n_owners * 100 + int(erased_share * 100))
    n_bits = 64
    for trial in range(4):
        expected = rng.random((n_owners, n_bits)) < 0.5
        z = rng.normal(size=n_bits) * (0.0 if erased_share == 1.0 else 1.0)
        if trial % 2 and erased_share < 1.0:  # a marked reading: owner 0's codeword, scaled
            z = z + 3.0 * np.where(expected[0], 1.0, -1.0)
        erased = rng.random(n_bits) < erased_share
        soft = SoftBits(z=z, erased=erased, carriers=(~erased).astype(np.int64))
        owners = [f"o{i}" for i in range(n_owners)]
        for colluders in (1, 2, 4):
            got = collusion.owner_scores(soft, expected, owners, 48, colluders)
            want = _reference_owner_scores(soft, expected, owners, 48, colluders)
            assert got == want


def test_filled_twice_is_bitwise_two_filled_calls() -> None:
    from meshmark.core import api
    from meshmark.core.canonical import ambiguous_sign_patterns
    from meshmark.core.robust.analysis import c_order
    from meshmark.core.robust.cells import filled, filled_twice, reader_of
    from meshmark.testing.shapes import blob, rounded_box

    key = api.create_key(api.analyze(rounded_box(4, exponent=6.0)), secret=b"\x07" * 32)
    reader = reader_of(key)
    checked = 0
    for mesh in (rounded_box(4, exponent=5.0), blob(4, seed=3)):
        analysis = api.analyze(mesh)
        u, faces = analysis.own_coordinates, c_order(mesh.faces)
        for signs in ambiguous_sign_patterns(analysis.pose) or [np.ones(3)]:
            cells = reader.cells.flipped(np.asarray(signs, np.float64))
            got = filled_twice(u, faces, cells, analysis.weights, analysis.own_vertex_area)
            want = (filled(u, faces, cells, analysis.weights),
                    filled(u, faces, cells, analysis.own_vertex_area))  # fmt: skip
            assert got == want
            checked += got[0][0] > 0
    assert checked  # some pattern met the table (the comparison is not of zeros alone)


def _reference_score_many(soft: SoftBits, expected: np.ndarray, n_candidates: int) -> list:
    """score_many as it was before the batched tails: the whole log10 tail, indexed."""
    import math

    from meshmark.core import statistics as st

    expected = np.atleast_2d(np.asarray(expected, bool))
    use = ~soft.erased
    n = int(np.count_nonzero(use))
    agree = soft.bits[use][None, :] == expected[:, use]
    k = np.count_nonzero(agree, axis=1)
    q = st.quantised_weights(soft.z[use])
    A = agree.astype(np.int64) @ q
    tails = st.log10_weighted_tails(q)
    log_soft = np.where(10.0 ** tails[A] >= st.TINY_TAIL, tails[A], st.log10_hoeffding(q, A))
    log_p = np.minimum(log_soft + math.log10(max(n_candidates, 1)), 0.0)
    erasures = int(np.count_nonzero(soft.erased))
    return [MatchScore(n, int(ki), erasures, (int(ki) / n) if n else 0.0, 10.0 ** float(lp),
                       float(lp)) for ki, lp in zip(k, log_p, strict=True)]  # fmt: skip


@pytest.mark.parametrize("n_bits", [8, 64, 256, 1024])
def test_batched_scores_bitwise_the_whole_tail(n_bits: int) -> None:
    """score_batch (the tails of several readings in one compiled pass, log10 taken at the
    agreements only) gives score_many's old figures to the bit: weak, strong (the Hoeffding
    branch below TINY_TAIL, 1024 bits) and partly or wholly erased readings, 1-6 rows each."""
    from meshmark.core.statistics import score_batch

    rng = np.random.default_rng(n_bits)
    items = []
    for trial in range(24):
        rows = 1 + trial % 6
        expected = rng.random((rows, n_bits)) < 0.5
        z = rng.normal(size=n_bits) * rng.choice([0.0, 0.3, 1.0, 4.0])
        if trial % 3 == 1:  # marked for row 0: strong agreement, tiny tails
            z = z + rng.choice([1.0, 3.0, 8.0]) * np.where(expected[0], 1.0, -1.0)
        erased = rng.random(n_bits) < (0.0 if trial == 1 else rng.choice([0.0, 0.3, 0.9, 1.0]))
        items.append((SoftBits(z=z, erased=erased, carriers=(~erased).astype(np.int64)),
                      expected))  # fmt: skip
    for n_candidates in (1, 37):
        want = [_reference_score_many(s, e, n_candidates) for s, e in items]
        assert score_batch(items, n_candidates) == want
        assert [score_many(s, e, n_candidates) for s, e in items] == want
    if n_bits >= 1024:  # the Hoeffding branch met (shorter codewords cannot reach it)
        from meshmark.core import statistics as st

        soft, expected = items[1]
        q = st.quantised_weights(soft.z)
        A = (soft.bits[None, :] == expected).astype(np.int64) @ q
        assert np.any(10.0 ** st.log10_weighted_tails(q)[A] < st.TINY_TAIL)


def test_swapping_pmf_is_bitwise_the_in_place_one() -> None:
    from meshmark.core import kernels
    from meshmark.core.statistics import quantised_weights

    rng = np.random.default_rng(5)
    for n in (1, 8, 64, 256, 1024):
        for scale in (0.01, 1.0, 3.0):
            q = quantised_weights(rng.normal(size=n) * scale)
            q[rng.random(n) < 0.1] = 0
            total = int(q.sum())
            got = kernels._pmf_swapping(q, np.zeros(total + 1), np.zeros(total + 1))
            assert np.array_equal(got, kernels.weighted_pmf(q))


def test_scaled_pose_moments_bitwise_the_four_passes() -> None:
    from meshmark.core import kernels
    from meshmark.testing.shapes import blob, rounded_box

    for mesh in (blob(4, seed=2), rounded_box(4, exponent=5.0)):
        V = np.ascontiguousarray(mesh.vertices, np.float64)
        faces = np.ascontiguousarray(mesh.faces)
        for factors in (np.ones(3), np.array([1.3, 0.7, 1.01]), np.array([0.2, 5.0, 1 + 1e-9])):
            scaled = V * factors
            weights = kernels.vertex_areas(faces, kernels.face_areas(scaled, faces), len(V))
            total, centre, C = kernels.pose_moments(scaled, weights)
            got_total, got_centre, got_C = kernels.scaled_pose_moments(V, factors, faces)
            assert got_total == total
            assert np.array_equal(got_centre, centre) and np.array_equal(got_C, C)


def test_informed_median_is_np_median_bitwise() -> None:
    """informed.median against np.median: odd and even sizes, ties, signed zeros (np.median's
    mean turns -0.0 into 0.0), NaN anywhere, values from 1e-10 to 1e10."""
    import warnings

    from meshmark.core.robust.informed import median

    rng = np.random.default_rng(11)
    for n in [*range(1, 30), 250, 251]:
        for t in range(60):
            a = rng.standard_normal(n) * 10 ** rng.uniform(-10, 10)
            if t % 3 == 0:
                a = np.round(a, 1)  # ties, and -0.0 from small negatives
            if t % 4 == 0:
                a[: n // 2] = -0.0
            if t % 5 == 0 and n > 1:
                a[rng.integers(n)] = np.nan
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                want = np.float64(np.median(a))
            got = np.float64(median(a))
            assert np.array_equal(got, want, equal_nan=True), (n, t)
            assert np.signbit(got) == np.signbit(want), (n, t)


def _reference_fits():
    """informed's mixture fits as written before their x-terms were shared (np.median, every
    density from x): the reference the shared-terms code must equal bit for bit."""
    from meshmark.core.robust import informed as inf

    def log_densities(x, half, var):
        l0 = inf._LOG_INLIER - 0.5 * (x + half) ** 2 / var
        l1 = inf._LOG_INLIER - 0.5 * (x - half) ** 2 / var
        lo = inf._LOG_OUTLIER - 0.5 * x**2 / (inf.OUTLIER_WIDTH**2 * var)
        return l0, l1, lo

    def responsibilities(x, half, var):
        l0, l1, lo = log_densities(x, half, var)
        total = np.logaddexp(np.logaddexp(l0, l1) + inf._LOG_HALF, lo)
        p0 = np.exp(l0 + inf._LOG_HALF - total)
        p1 = np.exp(l1 + inf._LOG_HALF - total)
        return p0, p1, p0 + p1

    def log_likelihood(x, half, var):
        l0, l1, lo = log_densities(x, half, var)
        return float(np.sum(np.logaddexp(np.logaddexp(l0, l1) + inf._LOG_HALF, lo)
                            - 0.5 * np.log(2.0 * np.pi * var)))  # fmt: skip

    def profile_log_likelihood(x, half, var):  # the BIC tests' profiled likelihood
        return max(log_likelihood(x, half, var * s) for s in inf.PROFILE_GRID)

    def fit(x, half, area, floor, rounds=inf.SIGMA_ROUNDS, likelihood=True):
        beyond = (x**2 - half**2) * area
        nearer = (np.abs(x) - np.abs(half)) ** 2 * area
        sigma2 = max(float(np.median(beyond)) / 0.455, float(np.median(nearer)) / 0.455, floor)
        for _ in range(rounds):
            resp = responsibilities(x, half, sigma2 / area)[2]
            total = max(float(np.sum(resp)), 1e-12)
            sigma2 = max(float(np.sum(resp * beyond)) / total,
                         float(np.sum(resp * nearer)) / total, floor)  # fmt: skip
        return sigma2, (
            profile_log_likelihood(x, half, sigma2 / area) if likelihood else float("nan")
        )

    def fit_trend(x, half, area, floor, b):
        weight = area.copy()
        alpha = 0.0
        for _ in range(inf.TREND_START_ROUNDS):
            alpha = float(np.sum(weight * b * x) / max(float(np.sum(weight * b * b)), 1e-300))
            r = x - alpha * b
            scale = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-300
            weight = area * np.clip(1.0 - (r / (4.685 * scale)) ** 2, 0.0, None) ** 2
            if not np.any(weight > 0):
                weight = area.copy()
        sigma2 = fit(x - alpha * b, half, area, floor, likelihood=False)[0]
        for _ in range(inf.TREND_ROUNDS):
            p0, p1, inlier = responsibilities(x - alpha * b, half, sigma2 / area)
            w = area * (inlier + (1.0 - inlier) / inf.OUTLIER_WIDTH**2)
            m = (p1 - p0) * half
            alpha = float(np.sum(w * b * (x - m)) / max(float(np.sum(w * b * b)), 1e-300))
            sigma2 = fit(x - alpha * b, half, area, floor, likelihood=False)[0]
        return alpha, sigma2, profile_log_likelihood(x - alpha * b, half, sigma2 / area)

    return fit, fit_trend, log_densities


def test_informed_fits_with_shared_terms_are_the_reference_bitwise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """_fit, _fit_trend and cell_llr (with a smoothing trend that is kept, one that is not, and
    the stored-bias fit) against the reference above: every value the same bits."""
    from meshmark.core.robust import informed as inf

    fit, fit_trend, _ = _reference_fits()
    rng = np.random.default_rng(3)
    step = 0.01
    for n in (5, 64, 257):
        for t in range(6):
            x = rng.normal(0, step * (0.05 + t / 4), n)
            half = np.full(n, step / 4) * rng.choice([-1.0, 1.0], n)
            area = rng.uniform(0.1, 1.0, n)
            b = rng.normal(0, step / 3, n)
            x_t = x + (0.6 if t % 2 else 0.0) * b  # a copy smoothed along the trend, or not
            floor = (inf.SIGMA_FLOOR * step) ** 2
            assert fit(x_t, half, area, floor) == inf._fit(x_t, half, area, floor)
            assert fit_trend(x_t, half, area, floor, b) == inf._fit_trend(
                x_t, half, area, floor, b)  # fmt: skip
    # cell_llr end to end: the module's fits against the reference ones swapped in
    S0 = rng.normal(0, 1, 300)
    dither = rng.uniform(0, 1, 300)
    params = {"qim_step": step, "reference_cell_area": 1.0, "min_cell_weight": 0.1}
    for t in range(4):
        S = S0 + rng.normal(0, step * (0.1 + t / 3), 300)
        W = rng.uniform(0.05, 1.5, 300)
        usable = W >= 0.1
        trend = rng.normal(0, step / 2, 300)
        S_t = S + (0.5 if t % 2 else 0.0) * trend
        got = inf.cell_llr(S_t, W, S0, dither, params, usable, lambda b=trend: b)
        with monkeypatch.context() as m:
            m.setattr(inf, "_fit", fit)
            m.setattr(inf, "_fit_trend", fit_trend)
            want = inf.cell_llr(S_t, W, S0, dither, params, usable, lambda b=trend: b)
        assert np.array_equal(got, want)
