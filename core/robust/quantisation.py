"""Coordinate quantisation seen from the suspect alone: the grid its vertices sit on, and what
rounding to it adds to each cell's offset variance.

A quantised copy's vertices lie on a per-axis grid ``lo_a + k q_a``. Rounding moves a vertex by
a uniform error of variance ``q_a^2 / 12`` on each axis, and a flat patch whose vertices all
round to one grid plane moves by one such error as a whole: the error is shared by every sample
of the patch and does not average over the cell's surface as the reader's ``sigma^2 / area``
assumes (bench/robustness/RESULTS_S11.md, "Rounded_box, 7-bit quantisation"). So each cell gets
the variance rounding adds to its offset, with the samples of one grid plane sharing one error
and different planes independent:

    v_c = sum_a g_ca^2 (q_a^2 / 12) sum_k (w_cka / W_c)^2

``g_c`` the cell's normal as a world covector (the offset is read along the normal in the pose's
coordinates, an affine image of the world's), ``w_cka`` the weight of the cell's samples whose
vertex lies on plane ``k`` of axis ``a``, ``W_c`` the cell's total
(:func:`meshmark.core.robust.informed.cell_llr` reads with ``sigma^2 / area + v_c``). No
codeword enters, so the false-alarm tail is unchanged; a suspect not on a grid (every marked
copy, every copy noised after quantisation) has no grid, and its reading is the one without.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core import kernels

ENABLED = True  # False: read every suspect as if on no grid (the A/B of QUANT_VARIANCE.md)
# A coordinate is on the grid when within this fraction of a step of a grid plane, plus what
# storing coordinates in float32 (as PLY, glTF and Draco's decoder do) can move it from the
# lowest: FLOAT32_ULPS units of the largest coordinate's last place
TOLERANCE = 1e-3
FLOAT32_ULPS = 2.0
MAX_LEVELS = 1 << 16  # finer grids are not looked for (nothing they add would show)
DENSE_GROUPS = 1 << 20  # cells x planes up to which cell_variance counts them in one array


@dataclass(frozen=True)
class Grid:
    """The grid a suspect's ``n`` world vertices sit on: ``step`` (3,) ``q_a``; ``level`` (n, 3)
    each vertex's plane index on each axis; ``vertices`` (n, 3) the world vertices (a pose's
    linear map is recovered from them)."""

    step: np.ndarray
    level: np.ndarray
    vertices: np.ndarray


def grid_steps(V: np.ndarray) -> np.ndarray | None:
    """(3,) the per-axis step of a grid every vertex of ``V`` (n, 3) sits on, or None. On each
    axis the smallest gap between distinct coordinates gives the number of steps the span holds
    (``N = round(span / gap)``, at most ``MAX_LEVELS``), the step is ``span / N``, and every
    coordinate must lie within ``TOLERANCE`` steps (plus float32's storage) of ``lo + k step``
    (Wang et al.'s quantisation and Draco's both put each axis on such a grid)."""
    V = np.asarray(V, np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 2:
        return None
    out = np.empty(3)
    for a in range(3):
        vals = np.unique(V[:, a])
        if len(vals) < 2:
            return None
        gap = float(np.diff(vals).min())
        span = float(vals[-1] - vals[0])
        if not gap > 0 or span > MAX_LEVELS * gap:
            return None
        q = span / round(span / gap)
        k = (vals - vals[0]) / q
        stored = FLOAT32_ULPS * float(np.finfo(np.float32).eps) * float(np.max(np.abs(vals))) / q
        if float(np.max(np.abs(k - np.round(k)))) > TOLERANCE + stored:
            return None
        out[a] = q
    return out


def grid_of(V: np.ndarray) -> Grid | None:
    """The :class:`Grid` of world vertices ``V``, or None (not on a grid, or ``ENABLED`` off)."""
    if not ENABLED:
        return None
    q = grid_steps(V)
    if q is None:
        return None
    V = np.ascontiguousarray(V, np.float64)
    level = np.round((V - V.min(axis=0)) / q).astype(np.int64)  # each vertex's plane
    return Grid(step=q, level=level, vertices=V)


def analysis_grid(analysis) -> Grid | None:
    """:func:`grid_of` the analysis's world vertices (``analysis.mesh.vertices``), made once per
    analysis: every key and pose a scan reads of the suspect reads the same grid."""
    cache = analysis.__dict__
    if "_grid" not in cache or cache["_grid"][0] is not ENABLED:
        cache["_grid"] = (ENABLED, grid_of(analysis.mesh.vertices))
    return cache["_grid"][1]


def cell_variance(
    grid: Grid, u: np.ndarray, faces: np.ndarray, normals: np.ndarray,
    layout: kernels.SampleLayout, n_cells: int,
) -> np.ndarray | None:
    """(c,) ``v_c`` (module docstring) of the pose ``u`` (n, 3) of the grid's vertices, read on
    ``faces`` with the cells' ``normals`` (c, 3, as the cells apply them to ``u``) and the
    samples' ``layout`` (:func:`.cells.recorded_statistics`); None when ``u`` is not an affine
    image of the grid's vertices (faces split for a coarse suspect: other vertices)."""
    V = grid.vertices
    if len(u) != len(V):
        return None
    ones = np.hstack([V, np.ones((len(V), 1))])
    coef = np.linalg.lstsq(ones, u, rcond=None)[0]
    scale = max(float(np.max(np.abs(u))), 1e-300)
    if float(np.max(np.abs(ones @ coef - u))) > 1e-6 * scale:
        return None
    g = np.asarray(normals, np.float64) @ coef[:3].T  # (c, 3): u = V A + b, so n . du = (A n) . dV
    verts = np.asarray(faces).reshape(-1)[layout.sample]
    cell = layout.cell.astype(np.int64)
    total = np.bincount(cell, layout.weight, n_cells)
    out = np.zeros(n_cells)
    for a in range(3):
        span = int(grid.level[:, a].max()) + 1
        group = cell * span + grid.level[verts, a]  # (cell, plane) of every sample
        if n_cells * span <= DENSE_GROUPS:  # every (cell, plane) pair counted directly
            weight = np.bincount(group, layout.weight, n_cells * span).reshape(n_cells, span)
            share = np.einsum("ij,ij->i", weight, weight)
        else:
            groups, inverse = np.unique(group, return_inverse=True)
            weight = np.bincount(inverse, layout.weight, len(groups))
            share = np.bincount(groups // span, weight**2, n_cells)
        out += g[:, a] ** 2 * (grid.step[a] ** 2 / 12.0) * share
    # an empty cell (no sample: never usable, so never read) gets 0, not 0 / 0
    return np.divide(out, total**2, out=np.zeros(n_cells), where=total > 0)
