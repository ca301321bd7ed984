"""An axis-scaled fit that a similarity fit dominates does not push it out of the alignments
kept (core/registration/align.py, ``_kept`` and ``_dominated``; bench/leaks/LEAKS_S14.md: half a
box stretched over three quarters of the box outranked, by coverage, the similarity fit that
explained the whole crop)."""

from __future__ import annotations

import numpy as np

from meshmark.core.registration import align, build_reference, describe_suspect, icp
from meshmark.testing import shapes


def _a(model: str, overlap: float, rmse: float, coverage: float = 0.5) -> align.Alignment:
    return align.Alignment(np.eye(4), overlap, rmse, coverage, model)


def test_dominated_needs_a_similarity_fit_explaining_as_much_as_well():
    axes = _a("axes", 0.85, 0.0010, 0.84)
    assert align._dominated(axes, [axes, _a("similarity", 1.00, 0.0008)])
    assert align._dominated(axes, [_a("similarity", 0.85, 0.0010)])  # ties dominate
    assert not align._dominated(axes, [_a("similarity", 0.80, 0.0008)])  # explains less
    assert not align._dominated(axes, [_a("similarity", 1.00, 0.0012)])  # fits worse
    assert not align._dominated(axes, [_a("axes", 1.00, 0.0008)])  # only the simpler model
    sim = _a("similarity", 0.5, 0.002)
    assert not align._dominated(sim, [_a("similarity", 1.0, 0.0001)])  # similarity: coverage


def test_kept_puts_a_dominated_stretched_fit_after_the_similarity_fit(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))
    r = reference.radius

    def fit(shift: float, coverage: float) -> icp.Fit:  # distinct maps: far apart
        m = np.eye(4)
        m[:3, 3] = (shift * r, 0.0, 0.0)
        present = np.ones(len(reference.points), bool)
        return icp.Fit(icp.AxisMap.from_matrix(m, reference.centre), coverage, 0.001, present)

    stretched, other, similar = fit(0.0, 0.84), fit(5.0, 0.81), fit(10.0, 0.50)
    measured = {id(stretched): (0.85, 0.0010), id(other): (1.00, 0.0005),
                id(similar): (1.00, 0.0008)}  # fmt: skip

    def alignment(reference_, suspect_, f, axes):
        overlap, rmse = measured[id(f)]
        return align.Alignment(np.eye(4), overlap, rmse, f.coverage,
                               "axes" if axes else "similarity")  # fmt: skip

    monkeypatch.setattr(align, "_alignment", alignment)
    fits = [(stretched, True), (other, True), (similar, False)]
    kept = align._kept(reference, list(fits), 2, suspect)
    # the undominated stretched fit (it explains more, and better) keeps its rank; the
    # dominated one goes after the similarity fit, here out of the two kept
    assert [(a.coverage, a.model) for a in kept] == [(0.81, "axes"), (0.50, "similarity")]
    kept = align._kept(reference, [fits[0], fits[2]], 3, suspect)
    assert [a.coverage for a in kept] == [0.50, 0.84]  # still kept when there is room


def test_a_per_axis_start_is_also_refined_as_its_nearest_similarity(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    start = icp.AxisMap(q, np.array([0.5, 1.0, 4.0]), reference.centre, np.array([0.3, -0.2, 0.1]))
    m = np.linalg.inv(start.matrix())  # suspect -> reference: a turn, unequal scales, a shift
    s = align._as_similarity(m, reference)
    L = np.linalg.inv(s)[:3, :3]  # reference -> suspect: the rotation times one scale, 2^(1/3)
    assert np.allclose(L @ L.T, np.eye(3) * np.cbrt(2.0) ** 2)
    back = icp.AxisMap.from_matrix(np.linalg.inv(m), reference.centre)  # the same rotation
    assert np.allclose(icp.AxisMap.from_matrix(np.linalg.inv(s), reference.centre).rotation,
                       back.rotation)  # fmt: skip
    # the reference's centre lands where the per-axis start put it
    c = np.append(reference.centre, 1.0)
    assert np.allclose(np.linalg.inv(s) @ c, np.linalg.inv(m) @ c)
    seen = []
    monkeypatch.setattr(align, "_candidates", lambda *a, **k: [(9, m, True), (6, np.eye(4), False)])
    monkeypatch.setattr(align, "_refine_all",
                        lambda ref, sus, starts, *a, **k: seen.append(list(starts)))  # fmt: skip
    align.register(reference, describe_suspect(shapes.blob(4, seed=2)))
    first = seen[0]
    assert [axes for _, axes in first] == [True, False, False]  # the similarity of it last
    assert np.allclose(first[2][0], s)


def test_runners_up_as_supported_as_the_least_supported_best_are_refined(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    r = reference.radius

    def moved(x: float) -> np.ndarray:
        m = np.eye(4)
        m[:3, 3] = (x * r, 0.0, 0.0)
        return m

    def candidates(ref, sus, others):
        others += [(7, moved(3.0)), (6, moved(6.0)), (5, moved(9.0))]  # far from the best
        return [(9, moved(0.0), False), (6, moved(-3.0), False)]

    seen = []
    monkeypatch.setattr(align, "_candidates", candidates)
    monkeypatch.setattr(align, "_refine_all",
                        lambda ref, sus, starts, *a, **k: seen.append(list(starts)))  # fmt: skip
    assert align.runners_up(reference, describe_suspect(shapes.blob(4, seed=2))) == []
    # support 7 and 6 (the least supported best hypothesis had 6), not 5; the fixed
    # RUNNER_UP_SUPPORT (12) of register's own fallback would have taken none
    assert [round(m[0, 3] / r, 6) for m, _ in seen[0]] == [3.0, 6.0]
