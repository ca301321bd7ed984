"""Robust-profile keys of layout 4: read and written as they were issued.

Layout 4 read a cell as the radius of its surface patch where the cell's centre projects onto it
(the weighted mean radius corrected along the patch's in-plane radius gradient) and wrote it by
moving vertices along their radius. Layout 5 replaced that statistic (``meshmark.core.robust``),
but copies delivered under a layout-4 key are in customers' hands: a registry must still name
their owners and issue further copies of those assets under the same key. Everything else (the
lattice, the cell table, the dithers, the poses, the votes) is shared with layout 5. Plain numpy:
slower than layout 5's fused loops, and only ever run for keys issued before it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core import robust
from meshmark.core.canonical import restore_pose
from meshmark.core.keys import AssetKey
from meshmark.core.lattice import Lattice, apply_3x3, locate, sample_points, surface_samples

VERSION = 4


@dataclass(frozen=True)
class _Layout:
    """Cell (index into a table, -1 if none) and window of every surface sample and vertex."""

    sample_cell: np.ndarray
    sample_window: np.ndarray
    vertex_cell: np.ndarray
    vertex_window: np.ndarray


def _layout(u: np.ndarray, faces: np.ndarray, lattice: Lattice, table: np.ndarray) -> _Layout:
    points = sample_points(u, faces)
    sid, swin = lattice.cubes(points)
    vid, vwin = lattice.cubes(u)
    scell, vcell = locate(sid, table), locate(vid, table)
    return _Layout(scell, np.where(scell >= 0, swin, 0.0), vcell, np.where(vcell >= 0, vwin, 0.0))


def _statistics(u, faces, area, layout: _Layout, centres: np.ndarray):
    """Per-cell windowed surface area W (c,) and corrected radius S (c,) of canonical ``u``."""
    points = sample_points(u, faces)
    r = np.linalg.norm(points, axis=1)
    idx = np.maximum(layout.sample_cell, 0)
    ww = area * layout.sample_window
    n = len(centres)
    W = np.bincount(idx, ww, n)
    safe = np.where(W > 0, W, 1.0)
    mean_x = np.column_stack([np.bincount(idx, ww * points[:, d], n) for d in range(3)])
    mean_x /= safe[:, None]
    mean_r = np.bincount(idx, ww * r, n) / safe
    dx = points - mean_x[idx]
    dr = r - mean_r[idx]
    cxx = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cxx[:, a, b] = cxx[:, b, a] = np.bincount(idx, ww * dx[:, a] * dx[:, b], n) / safe
    cxr = np.column_stack([np.bincount(idx, ww * dx[:, d] * dr, n) for d in range(3)])
    cxr /= safe[:, None]
    vals, vecs = np.linalg.eigh(cxx)  # ascending: vecs[:, :, 0] is the patch normal
    normal = vecs[:, :, 0]
    gradient = np.zeros((n, 3))
    for k in (1, 2):  # the in-plane gradient only: the normal direction has no spread
        e = vecs[:, :, k]
        coef = np.sum(e * cxr, axis=1) / np.where(vals[:, k] > 0, vals[:, k], np.inf)
        gradient += coef[:, None] * e
    offset = centres - mean_x
    in_plane = offset - np.sum(offset * normal, axis=1)[:, None] * normal
    return W, mean_r + np.sum(gradient * in_plane, axis=1)


def _radial(u0: np.ndarray, r0: np.ndarray, layout: _Layout, eps: np.ndarray) -> np.ndarray:
    shift = eps[np.maximum(layout.vertex_cell, 0)] * layout.vertex_window
    return u0 * ((r0 + shift) / np.where(r0 > 0, r0, 1.0))[:, None]


def cell_statistics(u: np.ndarray, faces: np.ndarray, key: AssetKey):
    """W (c,) and S (c,) of the key's table cells read from canonical vertices ``u``."""
    table = robust._table(key)[0]
    area = surface_samples(u, faces)[1]
    layout = _layout(u, faces, robust.lattice_of(key), table)
    return _statistics(u, faces, area, layout, robust.cell_centres(key, table))


def embed(analysis, key: AssetKey, bits: np.ndarray) -> np.ndarray:
    """Marked vertices (n, 3) under a layout-4 key: every vertex moves along its radius from the
    stored origin by its cell's shift times its window, as copies under this key always were."""
    pose = robust.stored_pose(key)
    lattice = robust.lattice_of(key)
    table, table_bits, dither = robust._table(key)
    step = float(key.params["qim_step"])
    faces = analysis.mesh.faces
    V = analysis.mesh.vertices
    area = surface_samples(pose.coordinates(V), faces)[1]
    offset = (dither + np.where(np.asarray(bits, bool)[table_bits], 0.5, 0.0)) * step
    centres = robust.cell_centres(key, table)
    target = None
    for _ in range(int(key.params["pose_rounds"])):
        u0 = pose.coordinates(V)
        r0 = np.linalg.norm(u0, axis=1)
        layout = _layout(u0, faces, lattice, table)
        _, S = _statistics(u0, faces, area, layout, centres)
        if target is None:  # fixed once, so rounds cannot flip-flop
            nearest = offset + np.round((S - offset) / step) * step
            target = S + float(key.params.get("compensation", 1.0)) * (nearest - S)
        _, moved = _statistics(_radial(u0, r0, layout, np.full(len(table), step)), faces, area,
                               layout, centres)  # fmt: skip
        gain = (moved - S) / step
        movable = gain > 0.5 * robust.MIN_GAIN
        eps = np.zeros(len(table))
        u = u0
        for _ in range(int(key.params["iterations"])):
            _, S = _statistics(u, faces, area, _layout(u, faces, lattice, table), centres)
            change = np.where(movable, (target - S) / np.where(movable, gain, 1.0), 0.0)
            eps = np.clip(eps + change, -robust.EPS_CLIP * step, robust.EPS_CLIP * step)
            u = _radial(u0, r0, layout, eps)
        V = restore_pose(pose.origin + apply_3x3(u, np.linalg.inv(pose.frame).T),
                         analysis.weights, pose)  # fmt: skip
    return V
