"""The fused moments loop against a plain re-statement of its sums (same operations, same order:
Python floats round as the loop's do, so the comparison is exact), for every variant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshmark.core import kernels
from meshmark.testing.shapes import blob

_BIAS = 1 << 20


def _pack(b):
    return ((b[0] + _BIAS) << 42) | ((b[1] + _BIAS) << 21) | (b[2] + _BIAS)


def _case(seed):
    """A small mesh, a rotated lattice of about 4 faces a cube, and a table of two thirds of the
    cubes the vertices are in (so faces straddle cubes, and some cubes are absent)."""
    rng = np.random.default_rng(seed)
    mesh = blob(2, seed=seed)
    u, faces = np.ascontiguousarray(mesh.vertices), np.ascontiguousarray(mesh.faces)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    M = np.ascontiguousarray(q / 0.45)
    off = rng.uniform(0, 1, 3)
    cubes = np.unique(np.floor(u @ M + off).astype(np.int64), axis=0)
    keep = cubes[rng.random(len(cubes)) < 0.67]
    table = np.sort(np.array([_pack(b) for b in keep], np.int64))
    centres = rng.normal(size=(len(table), 3))
    area = kernels.face_areas(u, faces) / 3.0
    return u, faces, area, M, off, table, centres


def _reference(u, faces, area, M, off, table, centres, second, u2=None):
    """acc (c, 10), the (sample, cell, weight) records and acc2, as the loop's docstring states
    them: corners' lattice coordinates, one cube for a face inside one, runs of one cell summed
    from 0 and then added to the cell's row."""
    where = {int(t): i for i, t in enumerate(table)}

    def lat(p):
        return [p[0] * M[0, d] + p[1] * M[1, d] + p[2] * M[2, d] + off[d] for d in range(3)]

    def find(e):
        return where.get(_pack([int(x) for x in e]), -1)

    acc = np.zeros((len(centres), 10))
    acc2 = np.zeros((len(centres), 10))
    records, run, run2, jc = [], None, None, -1
    for f, (a, b, c) in enumerate(faces.tolist()):
        x = [lat(u[v].tolist()) for v in (a, b, c)]
        floors = [[math.floor(t) for t in xk] for xk in x]
        inside = floors[0] == floors[1] == floors[2]
        j = find(floors[0]) if inside else -1
        if inside and j < 0:
            continue
        y = [(x[0][d] + x[1][d] + x[2][d]) * (1.0 / 6.0) for d in range(3)]
        h = [(u[a, d] + u[b, d] + u[c, d]) * (1.0 / 6.0) for d in range(3)]
        if u2 is not None:
            h2 = [(u2[a, d] + u2[b, d] + u2[c, d]) * (1.0 / 6.0) for d in range(3)]
        for k, v in enumerate((a, b, c)):
            t = [y[d] + 0.5 * x[k][d] for d in range(3)]
            e = [float(n) for n in floors[0]] if inside else [float(math.floor(s)) for s in t]
            if not inside:
                j = find(e)
                if j < 0:
                    continue
            g = [t[d] - e[d] for d in range(3)]
            win = [4.0 * gd * (1.0 - gd) for gd in g]
            ww = area[f] * (win[0] * win[1] * win[2])
            if ww == 0.0:
                continue
            records.append((3 * f + k, j, ww))
            if j != jc:
                if jc >= 0:
                    acc[jc] += run
                    acc2[jc] += run2
                run, run2, jc = np.zeros(10), np.zeros(10), j
            dd = [h[d] + 0.5 * u[v, d] - centres[j, d] for d in range(3)]
            w = [ww * dx for dx in dd]
            run[0] += ww
            run[1:4] += w
            if second:
                run[4:] += [w[0] * dd[0], w[0] * dd[1], w[0] * dd[2], w[1] * dd[1],
                            w[1] * dd[2], w[2] * dd[2]]  # fmt: skip
            if u2 is not None:
                run2[0] += ww
                run2[1:4] += [ww * (h2[d] + 0.5 * u2[v, d] - centres[j, d]) for d in range(3)]
    if jc >= 0:
        acc[jc] += run
        acc2[jc] += run2
    return acc, records, acc2


def _indices(table):
    grid = kernels.cell_index(table)
    search = kernels.CellIndex(grid.table, grid.grid[:0], grid.lo, grid.dims)
    assert grid.search is None and search.search is not None
    return {"grid": grid, "search": search}


@pytest.fixture(params=[0, 1])
def vertex_table(request, monkeypatch):
    """Both ways of reading the corners: the per-vertex table and the direct computation."""
    if request.param:
        monkeypatch.setattr(kernels, "VERTEX_TABLE_LIMIT", 0)
    return request.param


@pytest.mark.parametrize("seed", [3, 11])
@pytest.mark.parametrize("second", [False, True])
@pytest.mark.parametrize("index", ["grid", "search"])
@pytest.mark.slow
def test_cell_moments_equal_the_plain_sums(seed, second, index, vertex_table):
    u, faces, area, M, off, table, centres = _case(seed)
    ref, records, _ = _reference(u, faces, area, M, off, table, centres, second)
    cube = np.floor(u @ M + off)[faces]
    straddling = ~np.all(cube == cube[:, :1], axis=(1, 2))
    assert 0 < len(records) < 3 * len(faces) and straddling.sum() > 10  # the case tests something
    cells = _indices(table)[index]
    acc, none = kernels.cell_moments(u, faces, area, M, off, cells, centres, False, second)
    assert none is None and np.array_equal(acc, ref)
    acc, layout = kernels.cell_moments(u, faces, area, M, off, cells, centres, True, second)
    assert np.array_equal(acc, ref)
    got = list(zip(layout.sample.tolist(), layout.cell.tolist(), layout.weight.tolist(),
                   strict=True))  # fmt: skip
    assert got == records
    if not second:
        assert not acc[:, 4:].any()


@pytest.mark.parametrize("index", ["grid", "search"])
@pytest.mark.slow
def test_cell_moments_pair_equal_the_plain_sums(index, vertex_table):
    u, faces, area, M, off, table, centres = _case(5)
    u2 = u + np.random.default_rng(0).normal(scale=1e-3, size=u.shape)
    ref, _, ref2 = _reference(u, faces, area, M, off, table, centres, False, u2)
    acc, acc2 = kernels.cell_moments_pair(u, u2, faces, area, M, off, _indices(table)[index],
                                          centres)  # fmt: skip
    assert np.array_equal(acc, ref) and np.array_equal(acc2, ref2)
    _, layout = kernels.cell_moments(u, faces, area, M, off, _indices(table)[index], centres, True)
    assert np.array_equal(acc2, kernels.cell_moments_at(u2, faces, layout, centres, second=False))


def test_cell_moments_weights_are_the_windowed_areas():
    """An independent statement of W: every sample's area times its cube's window, summed per
    table cube (to rounding: the sums run in another order)."""
    u, faces, area, M, off, table, centres = _case(7)
    acc, _ = kernels.cell_moments(u, faces, area, M, off, kernels.cell_index(table), centres)
    points = np.concatenate([(u[faces].sum(axis=1) / 6.0 + 0.5 * u[faces[:, k]])[:, None]
                             for k in range(3)], axis=1).reshape(-1, 3)  # fmt: skip
    x = points @ M + off
    g = x - np.floor(x)
    window = np.prod(4.0 * g * (1.0 - g), axis=1) * np.repeat(area, 3)
    ids = np.array([_pack(b) for b in np.floor(x).astype(np.int64)])
    pos = np.clip(np.searchsorted(table, ids), 0, len(table) - 1)
    hit = table[pos] == ids
    W = np.bincount(pos[hit], window[hit], len(table))
    np.testing.assert_allclose(acc[:, 0], W, rtol=1e-9, atol=1e-15)


def test_umbrella_smoothing_is_the_uniform_laplacian_on_a_closed_mesh() -> None:
    from meshmark.testing import attacks
    from meshmark.testing.shapes import blob

    mesh = blob(3)
    out = kernels.umbrella_smooth(mesh.vertices, mesh.faces, 7, 0.03)
    expected = attacks.laplacian_smooth(mesh, 7, lam=0.03).vertices
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert not np.allclose(out, mesh.vertices)
