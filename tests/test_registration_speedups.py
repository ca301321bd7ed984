"""The registration's fast paths give what the plain numpy code they replaced gives
(meshmark.core.registration: compiled RANSAC pieces, FPFH neighbourhoods queried in part)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from meshmark.core.registration import build_reference, descriptors, features, keypoints, ransac
from meshmark.core.registration.icp import rodrigues
from meshmark.core.registration.kernels import local_shape
from meshmark.core.registration.sampling import area_sample, voxel_thin
from meshmark.testing import shapes


def _rotations(rng: np.random.Generator, count: int) -> np.ndarray:
    out = []
    for _ in range(count):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        if np.linalg.det(q) < 0:
            q[:, 0] = -q[:, 0]
        out.append(q)
    return np.array(out)


def _umeyama_numpy(X, Y):
    """The batched numpy similarity fit the compiled one replaced."""
    mx, my = X.mean(axis=1, keepdims=True), Y.mean(axis=1, keepdims=True)
    Xc, Yc = X - mx, Y - my
    cov = np.matmul(np.transpose(Yc, (0, 2, 1)), Xc) / X.shape[1]
    U, S, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    D = np.ones((len(X), 3))
    D[:, 2] = sign
    R = np.matmul(U * D[:, None, :], Vt)
    var = np.mean(np.sum(Xc**2, axis=2), axis=1)
    s = np.sum(S * D, axis=1) / np.maximum(var, 1e-300)
    t = my[:, 0] - s[:, None] * np.matmul(R, mx[:, 0, :, None])[:, :, 0]
    return s, R, t


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_similarity_fit_is_numpys_and_recovers_a_similarity(seed):
    rng = np.random.default_rng(seed)
    T, n = 50, 3 + seed
    X = rng.normal(size=(T, n, 3))
    R0 = _rotations(rng, T)
    s0 = np.exp(rng.uniform(-1.5, 1.5, T))
    t0 = rng.normal(size=(T, 3)) * 10
    Y = s0[:, None, None] * np.matmul(X, np.transpose(R0, (0, 2, 1))) + t0[:, None, :]
    s, R, t = ransac.umeyama(X, Y)
    np.testing.assert_allclose(s, s0, rtol=1e-9)
    np.testing.assert_allclose(R, R0, atol=1e-9)
    np.testing.assert_allclose(t, t0, atol=1e-8)
    noisy = Y + rng.normal(size=Y.shape) * 0.3  # no exact solution: still numpy's fit
    for a, b in zip(ransac.umeyama(X, noisy), _umeyama_numpy(X, noisy), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_compiled_distances_inliers_and_support_are_numpys():
    rng = np.random.default_rng(5)
    m, T = 120, 30
    P = rng.normal(size=(m, 3))
    Q = P + rng.normal(size=(m, 3)) * 0.2
    D = ransac._distances(P)
    assert np.array_equal(D, np.linalg.norm(P[:, None] - P[None], axis=2))
    s = np.exp(rng.uniform(-0.1, 0.1, T))
    R = np.array([rodrigues(w) for w in rng.normal(size=(T, 3)) * 0.1])  # some in, some out
    t = rng.normal(size=(T, 3)) * 0.05
    mapped = s[:, None, None] * np.matmul(P[None], np.transpose(R, (0, 2, 1))) + t[:, None, :]
    plain = np.sum((mapped - Q[None]) ** 2, axis=2) < 0.3**2
    got = ransac._inliers(s, R, t, P, Q, 0.3)
    assert 0 < got.sum() < got.size
    assert np.array_equal(got, plain)
    suspect_index = rng.integers(0, 40, m)
    expected = [len(np.unique(suspect_index[row])) for row in got]
    assert ransac._support(got, suspect_index).tolist() == expected


def _describe_with_every_neighbourhood(points, normals, size, limit):
    """features.describe as it was: every point's k nearest queried at once."""
    h = features.VOXEL * size
    P, N = points[voxel_thin(points, h)], normals[voxel_thin(points, h)]
    k = min(features.DESCRIPTOR_NEIGHBOURS, len(P))
    dist, nbr = cKDTree(P).query(P, k=k)
    near = nbr[:, : keypoints.DETECT_NEIGHBOURS]
    N, curv = local_shape(P, N, near)
    found = keypoints.detect(P, N, near, h, limit, curv)
    desc = descriptors.fpfh(P, N, nbr, dist, features.DESCRIPTOR_RADIUS * size, found.index)
    return P[found.index], desc, found.kind


@pytest.mark.parametrize(
    ("mesh", "limit"),
    [(shapes.blob(4, seed=3), 300), (shapes.blob(4, seed=3), 40), (shapes.rounded_box(4), 600)],
)
def test_views_equal_those_from_every_neighbourhood(mesh, limit):
    """Both of describe's neighbour queries (in part for few keypoints, all at once for many)
    give the keypoints and descriptors of the full query, bit for bit."""
    sample = area_sample(mesh, 20_000, 0)
    size = float(np.sqrt(np.mean(np.sum((sample.points - sample.points.mean(0)) ** 2, 1))))
    view = features.describe(sample.points, sample.normals, size, limit)
    K, D, kinds = _describe_with_every_neighbourhood(sample.points, sample.normals, size, limit)
    assert len(K) > 10
    assert np.array_equal(view.keypoints, K)
    assert np.array_equal(view.descriptors, D)
    assert np.array_equal(view.kinds, kinds)


def test_reference_is_deterministic():
    mesh = shapes.blob(4, seed=7)
    assert build_reference(mesh, seed=2).to_bytes() == build_reference(mesh, seed=2).to_bytes()


def _scale_peaks_numpy(Ds, Dr, valid, expected, tolerance):
    """ransac.scale_peaks as it was, on the full (m, m) length matrices."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log(Dr[valid] / Ds[valid]) - np.log(expected)
    ratio = ratio[np.abs(ratio) <= np.log(tolerance)]
    if len(ratio) == 0:
        return []
    bins = max(3, int(np.ceil(2 * np.log(tolerance) / ransac.RATIO_BIN)))
    hist, edges = np.histogram(ratio, bins=bins, range=(-np.log(tolerance), np.log(tolerance)))
    smooth = np.convolve(hist, np.ones(3), mode="same")
    level = float(np.median(smooth))
    out: list[float] = []
    for b in np.argsort(-smooth, kind="stable"):
        if smooth[b] < level + ransac.MIN_PEAK or len(out) >= ransac.PEAKS:
            break
        if any(abs(np.log(o / expected) - 0.5 * (edges[b] + edges[b + 1])) < 3 * ransac.RATIO_BIN
               for o in out):  # fmt: skip
            continue
        out.append(float(expected * np.exp(0.5 * (edges[b] + edges[b + 1]))))
    return out


def _correspondences_with_a_true_similarity(seed, m, widened):
    """m correspondences, a third of them mapped by one similarity, the rest at random; with
    ``widened`` each also repeated under two rotations (as symmetric.widen offers them)."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(m, 3))
    scale = float(np.exp(rng.uniform(-0.5, 0.5)))
    R = _rotations(rng, 1)[0]
    Q = scale * P @ R.T + rng.normal(size=3)
    wrong = rng.random(m) > 1 / 3
    Q[wrong] = rng.normal(size=(int(wrong.sum()), 3)) * 2.0
    index = np.arange(m)
    if widened:
        turns = _rotations(rng, 2)
        P = np.tile(P, (3, 1))
        Q = np.concatenate([Q] + [Q @ T.T for T in turns])
        index = np.tile(index, 3)
    return P, Q, index, scale


@pytest.mark.parametrize(
    ("seed", "m", "widened"), [(0, 60, False), (1, 250, False), (2, 200, True)]
)
def test_compiled_scale_peaks_and_compatible_pairs_are_the_matrix_codes(seed, m, widened):
    """The pair passes computed one triangle at a time, lengths on the fly (the suspect side's
    once per base pair when the correspondences are widened), give the peaks and the
    compatible pairs the full (m, m) matrices gave, and RANSAC finds the planted scale."""
    P, Q, index, scale = _correspondences_with_a_true_similarity(seed, m, widened)
    Ds, Dr = ransac._distances(P), ransac._distances(Q)
    min_side = 0.2
    valid = (index[:, None] != index[None]) & (Dr >= min_side) & (Ds > 0)
    expected, tolerance = scale * 1.05, 1.2
    peaks = ransac.scale_peaks(P, Q, index, min_side, expected, tolerance)
    assert peaks == _scale_peaks_numpy(Ds, Dr, valid, expected, tolerance)
    assert peaks and abs(np.log(peaks[0] / scale)) < 2 * ransac.RATIO_BIN
    period = ransac._period(P, index)
    assert period == (m if widened else len(P))
    for peak in peaks:
        plain = valid & (np.abs(Dr - peak * Ds) < 0.05)
        assert plain.any()
        for rows in {period, len(P)}:  # the tiled lengths (shared once per base pair) and not
            compatible, degree = ransac._compatible(P, Q, index, min_side, peak, 0.05, rows)
            assert np.array_equal(compatible, plain)
            assert np.array_equal(degree, plain.sum(axis=1))
    hyps = ransac.ransac(P, Q, index, expected, tolerance, 0.05, min_side, seed=seed)
    assert hyps and abs(hyps[0].scale / scale - 1) < 1e-6


def _query_tree(tree, y, bound):
    dist, idx = tree.query(y, distance_upper_bound=bound)
    found = np.isfinite(dist)
    return found, np.where(found, idx, 0)


@pytest.mark.parametrize(
    "mesh", [shapes.blob(4, seed=3), shapes.rounded_box(4, 5.0), shapes.box(30, (1.7, 1.1, 0.6))]
)
def test_grid_nearest_point_is_the_trees(mesh):
    """ICP's nearest-point query (icp.nearest, a grid) answers what the cKDTree answers on every
    row: queries near the sample, on its points, far from it, between duplicated points (exact
    ties, which the tree's search order breaks), at several bounds, and after the tree's grids
    were evicted by other trees'."""
    from meshmark.core.registration import icp
    from meshmark.core.registration.kernels import PointGrid

    rng = np.random.default_rng(7)
    points = area_sample(mesh, 6000, 7).points
    points = np.concatenate([points, points[rng.integers(0, len(points), 300)]])  # exact ties
    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points[:500], k=3)[0][:, 2]))
    near = points[rng.integers(0, len(points), 1500)] + rng.normal(scale=spacing, size=(1500, 3))
    far = rng.normal(scale=10 * np.ptp(points), size=(200, 3))
    y = np.concatenate([near, points[rng.integers(0, len(points), 500)], far])
    doubted = 0
    for bound in spacing * np.array([0.3, 0.75, 1.0, 3.0, 20.0]):
        for _ in range(2):  # the grid made on the first call, reused on the second
            found, idx = icp.nearest(tree, y, bound)
            want_found, want_idx = _query_tree(tree, y, bound)
            assert np.array_equal(found, want_found)
            assert np.array_equal(idx, want_idx)
        _, _, doubt = PointGrid(points, bound).nearest(y, bound)
        doubted += int(doubt.sum())
    assert doubted > 0  # the duplicated points are ties the grid leaves to the tree
    for other in range(icp.GRID_TREES + 1):  # evicts the first tree's grids
        icp.nearest(cKDTree(points + other), y, spacing)
    assert np.array_equal(icp.nearest(tree, y, spacing)[1], _query_tree(tree, y, spacing)[1])


def _iterate_numpy(m, X, NX, tree, target_points, target_normals, voxel, steps, axes):
    """ICP's Gauss-Newton steps as numpy's ``sum(axis=1)``, ``cross`` and ``hstack`` wrote
    them (the code the per-component rows replaced)."""
    from meshmark.core.registration import icp

    for tau in steps:
        y, n, x_c, z, keep, idx = _pairs_numpy(m, X, NX, tree, target_normals, tau * voxel)
        if np.count_nonzero(keep) < 12:
            return None
        y, n, x_c, z = y[keep], n[keep], x_c[keep], z[keep]
        r = np.sum(n * (y - target_points[idx[keep]]), axis=1)
        cols = [np.cross(z, n)]
        if axes:
            cols.append((n @ m.rotation) * m.scales[None, :] * x_c)
        else:
            cols.append(np.sum(n * z, axis=1, keepdims=True))
        cols.append(n)
        J = np.hstack(cols)
        scale = np.sqrt(np.mean(J**2, axis=0)) + 1e-300
        Js = J / scale
        delta = -np.linalg.solve(Js.T @ Js + 1e-9 * len(r) * np.eye(J.shape[1]), Js.T @ r) / scale
        w = delta[:3]
        d, dt = (delta[3:6], delta[6:9]) if axes else (np.full(3, delta[3]), delta[4:7])
        m = icp.AxisMap(icp.rodrigues(w) @ m.rotation, m.scales * (1.0 + d), m.centre,
                        m.offset + dt)  # fmt: skip
    return m


def _pairs_numpy(m, X, NX, tree, TN, tau_ref):
    from meshmark.core.registration import icp

    x_c = X - m.centre
    z = x_c @ m.linear.T
    y = z + m.offset
    unit = float(np.cbrt(abs(np.linalg.det(m.linear))))
    found, idx = icp.nearest(tree, y, tau_ref * unit)
    mapped_normals = NX @ np.linalg.inv(m.linear)
    mapped_normals /= np.maximum(np.linalg.norm(mapped_normals, axis=1, keepdims=True), 1e-300)
    n = TN[idx]
    keep = found & (np.sum(n * mapped_normals, axis=1) >= icp.NORMAL_AGREEMENT)
    return y, n, x_c, z, keep, idx


def test_row_sums_and_cross_products_are_numpys():
    """ICP's per-component row dot products and cross products give numpy's values bit for
    bit, at magnitudes from 1e-3 to 1e3 and on strided (gathered) rows."""
    from meshmark.core.registration import icp

    rng = np.random.default_rng(11)
    for k, size in [(1, 1.0), (13, 1e-3), (2500, 1e3), (7001, 1.0)]:
        a = rng.normal(size=(2 * k, 3))[::2] * size
        b = rng.normal(size=(k, 3)) * rng.uniform(0.1, 10.0)
        assert np.array_equal(icp.row_dot(a, b), np.sum(a * b, axis=1))
        out = np.full((k, 7), np.nan)
        icp._cross_into(a, b, out)
        assert np.array_equal(out[:, :3], np.cross(a, b))
        assert np.isnan(out[:, 3:]).all()
        mapped = a.copy()
        mapped /= np.maximum(np.sqrt(icp.row_dot(a, a)), 1e-300)[:, None]
        assert np.array_equal(mapped, a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True),
                                                     1e-300))  # fmt: skip


def test_unique_triples_are_numpys():
    rng = np.random.default_rng(5)
    for m, k in [(6, 50), (250, 400), (1000, 200)]:
        a, b, c = (rng.integers(0, m, k) for _ in range(3))
        want = np.unique(np.column_stack([a, b, c]), axis=0)
        assert np.array_equal(ransac._unique_triples(a, b, c, m), want)


@pytest.mark.parametrize(
    ("asset", "suspect"),
    [
        (shapes.blob(4, seed=1), shapes.blob(4, seed=2)),  # matches nothing
        (shapes.blob(4, seed=1), shapes.blob(4, seed=1)),  # the asset itself
        (shapes.rounded_box(4, 5.0), shapes.box(30, (1.7, 1.1, 0.6))),
    ],
)
def test_icp_refinements_are_the_numpy_loops(monkeypatch, asset, suspect):
    """Every ICP refinement and first stage the registration runs (RANSAC's, the whitened
    search's and the in-place starts, similarity and per-axis models) gives, with the
    per-component rows, the map, coverage, residual, present and matched arrays that numpy's
    ``sum``/``cross``/``hstack`` loop gave, bit for bit; and so the same alignments."""
    from meshmark.core.registration import align, describe_suspect, icp

    reference = build_reference(asset, seed=0)
    features_ = describe_suspect(suspect)
    calls = []
    real_refine, real_first = icp.refine, icp.first_stage

    def refine(*args, **kwargs):
        args = list(args)
        answers: list[bool] = []
        asked = args[10] if len(args) > 10 else None
        if asked is not None:  # ``known``: its answers recorded, and replayed below
            args[10] = lambda m: answers.append(asked(m)) or answers[-1]
        fit = real_refine(*args, **kwargs)
        if asked is not None:
            args[10] = lambda m, it=iter(answers): next(it)
        calls.append(("refine", tuple(args), kwargs, fit))
        return fit

    def first_stage(*args, **kwargs):
        coarse = real_first(*args, **kwargs)
        calls.append(("first", args, kwargs, coarse))
        return coarse

    monkeypatch.setattr(icp, "refine", refine)
    monkeypatch.setattr(icp, "first_stage", first_stage)
    found = align.register(reference, features_) + align.register_in_place(reference, features_)
    found += align.refined(reference, features_,
                           [(a.matrix, a.model == "axes") for a in found])  # fmt: skip
    monkeypatch.setattr(icp, "refine", real_refine)
    monkeypatch.setattr(icp, "first_stage", real_first)
    assert sum(kind == "refine" for kind, *_ in calls) >= 3
    axes_seen = set()
    monkeypatch.setattr(icp, "_iterate", _iterate_numpy)
    monkeypatch.setattr(icp, "_pairs", _pairs_numpy)
    for kind, args, kwargs, got in calls:
        want = (icp.refine if kind == "refine" else icp.first_stage)(*args, **kwargs)
        axes_seen.add(bool(args[8] if kind == "refine" else args[7]))
        a, b = (got.map, want.map)
        if a is None or b is None:
            assert a is b
        else:
            for field in ("rotation", "scales", "centre", "offset"):
                assert np.array_equal(getattr(a, field), getattr(b, field))
        if kind == "refine":
            assert (got.coverage, got.rmse) == (want.coverage, want.rmse) or (
                np.isinf(got.rmse) and np.isinf(want.rmse) and got.coverage == want.coverage)
            assert np.array_equal(got.present, want.present)
            assert (got.matched is None and want.matched is None) or np.array_equal(
                got.matched, want.matched)
        else:
            assert got.presence == want.presence
    assert axes_seen == {True, False}
