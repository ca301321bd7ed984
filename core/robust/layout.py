"""How the mark's displacement is laid out over a cell's vertices: the key's ``displacement``.

A cell's statistic (:func:`meshmark.core.robust.cells.statistics`) is, to first order, the sum
``S = sum_v a_v (n . u_v)`` over the vertices its samples touch, ``a_v`` the vertex's share of
the cell's window- and area-weighted samples. Against i.i.d. vertex noise in the world the
statistic's evidence per unit of displacement energy is largest for a move shaped as ``a_v``
(a matched filter) along the world normal of the patch (Cauchy-Schwarz); any other move spends
energy the statistic does not collect.

* ``"window"`` (every key issued before this field; schema 3): every vertex moves along
  its cell's canonical normal by the cell's shift times its window at the vertex. The canonical
  frame scales each principal axis to unit variance, so a canonical normal move is not normal in
  the world (it has a tangential part on an elongated model), and the window ignores how much
  surface each vertex carries (on an irregular mesh a small triangle's vertex moves as far as a
  large one's).
* ``"normal"`` (schema 4): the window layout's amplitudes (and its fixed-point rounds), along
  the world normal (below): the tangential part of the window layout's move removed.
* ``"matched"`` (schema 4): every vertex moves by ``a_v / sum a^2`` of the cell it weighs most in
  (vertices just outside a cube whose samples count in it included), along the canonical image of
  the world normal, ``F F^T n / (n . F F^T n)`` (``F`` the pose's frame), scaled so that a unit
  shift moves the statistic by one to first order (the window layout's moves it by about 0.44).

What it buys, and what it costs on the attacks: bench/robustness/ENERGY_LAYOUT.md.
"""

from __future__ import annotations

import numpy as np

from meshmark.core import kernels
from meshmark.core.errors import MeshmarkError

FIELD = "displacement"  # key param
WINDOW = "window"
NORMAL = "normal"
MATCHED = "matched"
LAYOUTS = (WINDOW, NORMAL, MATCHED)
DEFAULT = NORMAL  # what create_key writes unless asked (ENERGY_LAYOUT.md: why this one)
# the largest amplitude of a vertex (a unit shift moves a regular mesh's vertices by at most
# 1.8): a vertex that carries most of its cell alone would move far, where the statistic is no
# longer linear in its move (its samples' windows change) and the move shows as a spike
AMP_CLIP = 3.0
DISPLACEMENT_SCHEMA = 4  # params["schema"] of a key whose displacement is not the window's


def displacement_of(params: dict) -> str:
    """The key's displacement layout (``"window"`` for a key without the field: every key
    issued before it)."""
    return str(params.get(FIELD, WINDOW))


def check(name: str) -> str:
    """``name`` if it is a layout this meshmark writes, else a MeshmarkError a user can act on
    (reading does not depend on the layout: only marking refuses one it does not know)."""
    if name not in LAYOUTS:
        raise MeshmarkError(f"unknown displacement layout {name!r} (this meshmark writes "
                            f"{', '.join(LAYOUTS)}): upgrade meshmark or pick one of them")
    return name


def world_normals(normals: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(c, 3) the canonical move ``F F^T n / (n . F F^T n)`` of each cell: the image of the world
    normal ``F^T n`` (``F`` the pose's frame), scaled to move the statistic by one."""
    G = frame @ frame.T
    direction = normals @ G
    along = np.sum(direction * normals, axis=1)
    return np.ascontiguousarray(direction / np.where(along > 0, along, 1.0)[:, None])


def matched_move(
    faces: np.ndarray,
    samples: kernels.SampleLayout,
    n_vertices: int,
    normals: np.ndarray,
    frame: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell (n,) int64, -1 where none; amplitude (n,); direction (c, 3)) of the matched layout,
    as ``kernels.normal_move`` takes them in place of the window layout's (cell, window,
    normals). ``samples``: the original's recorded samples in the key's pose (cell and weight of
    every sample that counts); ``normals``: the cells' canonical normals; ``frame``: the pose's
    (canonical = frame @ (world - origin))."""
    c = len(normals)
    s = samples.sample.astype(np.int64)
    f, k = s // 3, s % 3
    j = samples.cell.astype(np.int64)
    w = samples.weight
    # a sample 3f+k is (corner k)/2 + centroid/2: 2/3 of it moves with corner k, 1/6 with each
    # other corner
    rows = np.concatenate([j, j, j])
    verts = np.concatenate([faces[f, k], faces[f, (k + 1) % 3], faces[f, (k + 2) % 3]])
    vals = np.concatenate([w * (2.0 / 3.0), w / 6.0, w / 6.0])
    pair = rows * np.int64(n_vertices) + verts.astype(np.int64)
    uniq, inv = np.unique(pair, return_inverse=True)
    h = np.bincount(inv, vals)  # each (cell, vertex) pair's weight in the cell's statistic
    pc, pv = uniq // n_vertices, uniq % n_vertices
    W = np.bincount(j, w, c)
    a = h / np.where(W[pc] > 0, W[pc], 1.0)  # dS_c / d(n . u_v)
    # each vertex moves with the cell it weighs most in (it barely counts in another: windows
    # vanish where cells meet)
    order = np.lexsort((-a, pv))
    first = np.ones(len(order), bool)
    first[1:] = pv[order][1:] != pv[order][:-1]
    best = order[first]
    cell = np.full(n_vertices, -1, np.int64)
    amp = np.zeros(n_vertices)
    cell[pv[best]] = pc[best]
    a2 = np.bincount(pc[best], a[best] ** 2, c)  # the energy of the moved vertices per unit a
    amp[pv[best]] = a[best] / np.where(a2[pc[best]] > 0, a2[pc[best]], 1.0)
    np.minimum(amp, AMP_CLIP, out=amp)
    return cell, amp, world_normals(normals, frame)
