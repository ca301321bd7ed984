"""The grid neighbour search answers as cKDTree does, bit for bit (core/registration/neighbours.py),
and describing a suspect with it gives the same features as with cKDTree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from meshmark.core.registration import features, neighbours, suspect
from meshmark.core.registration.sampling import area_sample, rms_radius, voxel_thin
from meshmark.testing.shapes import blob, box, rounded_box


def _thinned(mesh, seed: int, voxel: float) -> tuple[np.ndarray, float]:
    s = area_sample(mesh, 12_000, seed)
    _, R = rms_radius(s.points)
    return s.points[voxel_thin(s.points, voxel * R)], voxel * R


SHAPES = [
    blob(4, seed=3),
    rounded_box(4, exponent=6.0).with_vertices(
        rounded_box(4, exponent=6.0).vertices * np.array([1.4, 0.7, 1.0])
    ),
    box(20, size=(2.0, 0.5, 1.2)),
]


@pytest.mark.parametrize("shape", range(len(SHAPES)))
@pytest.mark.parametrize("voxel", [0.05, 0.1])
@pytest.mark.parametrize("k", [1, 16, 48])
def test_nearest_is_ckdtree_bitwise(shape: int, voxel: float, k: int) -> None:
    P, h = _thinned(SHAPES[shape], shape, voxel)
    want_d, want_i = cKDTree(P).query(P, k=k)
    got_d, got_i = neighbours.nearest(P, None, k, h)
    assert np.array_equal(got_i, want_i.reshape(len(P), k))
    assert np.array_equal(got_d, want_d.reshape(len(P), k))  # the same bits, not just close
    rows = np.random.default_rng(shape).choice(len(P), len(P) // 3, replace=False)
    got_d, got_i = neighbours.nearest(P, rows, k, h)
    assert np.array_equal(got_i, want_i.reshape(len(P), k)[rows])
    assert np.array_equal(got_d, want_d.reshape(len(P), k)[rows])


@pytest.mark.parametrize("spacing", [1e-3, 0.3, 5.0])
def test_any_spacing_gives_the_same_answer(spacing: float) -> None:
    """The spacing sets the speed, not the answer (a cell far smaller or larger than the
    sample's voxel); the far-off offset checks the cells' bounds at large coordinates."""
    P, _ = _thinned(blob(3, seed=9), 1, 0.08)
    P = P + np.array([1e5, -3e4, 7.0])
    want_d, want_i = cKDTree(P).query(P, k=24)
    got_d, got_i = neighbours.nearest(P, None, 24, spacing)
    assert np.array_equal(got_i, want_i) and np.array_equal(got_d, want_d)


def test_cases_outside_the_grid_are_ckdtree_answers() -> None:
    P, h = _thinned(blob(3, seed=2), 0, 0.08)
    tree = cKDTree(P)
    far = np.vstack([P, [[1e9, 0.0, 0.0]]])  # a grid of too many cells
    d, i = neighbours.nearest(far, None, 8, h)
    want_d, want_i = cKDTree(far).query(far, k=8)
    assert np.array_equal(i, want_i) and np.array_equal(d, want_d)
    d, i = neighbours.nearest(P[:5], None, 5, h)  # k = n
    assert np.array_equal(i, cKDTree(P[:5]).query(P[:5], k=5)[1])
    d, i = neighbours.nearest(P, np.zeros(0, np.int64), 8, h, tree)
    assert d.shape == (0, 8) and i.shape == (0, 8)
    bad = P.copy()
    bad[3] = np.nan  # non-finite: cKDTree's refusal, as before, not a wild grid index
    with pytest.raises(ValueError, match="finite"):
        neighbours.nearest(bad, np.array([0, 1]), 4, h)


def test_describe_is_the_ckdtree_description(monkeypatch: pytest.MonkeyPatch) -> None:
    """describe_suspect with the grid and with cKDTree in its place: every array the same."""

    def with_tree(points, rows, k, spacing, tree=None):
        P = np.ascontiguousarray(points, np.float64)
        rows = np.arange(len(P)) if rows is None else rows
        d, j = cKDTree(P).query(P[rows], k=k)
        return d.reshape(len(rows), k), j.reshape(len(rows), k)

    mesh = rounded_box(4, exponent=5.0)
    mesh = mesh.with_vertices(mesh.vertices * np.array([1.3, 0.8, 1.0]))
    got = suspect.describe_suspect(mesh)
    monkeypatch.setattr(features.neighbours, "nearest", with_tree)
    want = suspect.describe_suspect(mesh)
    for a, b in zip(list(got.views) + [got.affine], list(want.views) + [want.affine],
                    strict=True):  # fmt: skip
        for name in ("points", "normals", "keypoints", "descriptors", "kinds", "wide"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert len(a.keypoints) > 0
