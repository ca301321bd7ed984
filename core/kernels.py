"""Fused loops (numba) behind the robust profile's hot paths: one pass over the surface samples
instead of a dozen numpy temporaries.

Each function computes what the numpy code in :mod:`meshmark.core.lattice`,
:mod:`meshmark.core.canonical` and :mod:`meshmark.core.robust` write out, with the same formulas
in the same order where that keeps the result bitwise equal (lattice coordinates, windows, cube
areas, vertex weights), and to floating-point noise where one pass replaces several (a cell's
moments are taken about its centre, whose distance to any of its points is below a cell's
diagonal, so the one-pass covariance loses no digits that matter). Variants a caller does not
need (a record of the layout, second moments, a binary search instead of a grid) are arguments
that are None, which numba compiles out. Single-threaded by design: the pipeline's parallelism
is processes, and threads here would compete with them. Pure functions over numpy arrays;
compiled on first use and cached beside the module (``cache=True``; a first run on a machine
compiles for several seconds: bench/speed/RESULTS.md).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numba
import numpy as np

_BIAS = 1 << 20  # as lattice.pack
GRID_LIMIT = 1 << 24  # largest dense cell index (entries; int32) before falling back to a search
_N_MOMENTS = 10  # W, 3 x sum w dx, 6 x sum w dx dx (dx: a sample's offset from its cell's centre)
# most vertices for which _moments reads a per-vertex lattice table: it pays while the table
# stays in cache (docs/DESIGN.md, "Speed")
VERTEX_TABLE_LIMIT = 1 << 15
_SIXTH = 1.0 / 6.0  # (a + b + c) / 6 as a product: a division costs a dozen products
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@dataclass(frozen=True)
class CellIndex:
    """Where a lattice cube sits in a sorted table of packed ids: a dense grid over the table's
    bounding box (``grid`` int32, -1 where absent), or, for a box too large, the table itself
    (``grid`` empty: binary search)."""

    table: np.ndarray  # (c,) int64 sorted packed ids
    grid: np.ndarray  # (prod(dims),) int32, or (0,)
    lo: np.ndarray  # (3,) int64 smallest lattice coordinate of the box
    dims: np.ndarray  # (3,) int64 box size

    @property
    def search(self) -> np.ndarray | None:
        """The table, for the loops to search, when there is no grid; None (a type the loops'
        compilation prunes on) when there is, which is faster than a run-time test."""
        return self.table if self.grid.size == 0 else None


def _ro(a):
    """``a`` as a read-only C-contiguous view: the loops see one array type whatever the caller's
    flags (each type is a compilation of its own, which a first run would otherwise pay twice)."""
    a = np.ascontiguousarray(a)
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def _view_ro(a):
    """``a`` as a read-only view, in whatever memory order it has (no copy)."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


_SECOND = _ro(np.zeros(0))  # passed for "accumulate the second moments" (None: compiled out)


# --- vertex locality -------------------------------------------------------------------------
# The face loops read three vertices per face. A welded mesh's vertices are sorted by position,
# so consecutive faces read rows far apart and most reads miss the cache (3x slower on a 556k
# welded mesh than on the same mesh in file order: bench/speed/RESULTS.md, "Key creation"). On
# a large mesh the loops read a copy of the vertices relabelled in the order the faces first use
# them: the same values summed in the same face order, so the same results to the bit.
LOCAL_MIN_VERTICES = VERTEX_TABLE_LIMIT  # fewer: the vertices stay in cache anyway


@_jit
def first_use(faces, n):
    """Each vertex's rank in the order ``faces`` first use them (n,; -1 if unused), how many are
    used, and ``faces`` relabelled by rank."""
    rank = np.full(n, -1, np.int64)
    local = np.empty(faces.shape, np.int64)
    k = 0
    for f in range(faces.shape[0]):
        for c in range(3):
            v = faces[f, c]
            if rank[v] < 0:
                rank[v] = k
                k += 1
            local[f, c] = rank[v]
    return rank, k, local


@_jit
def _relabelled(u, rank, k):
    """(k, 3) the rows of ``u`` at their ranks (a scatter: the reads stream, the writes land in
    cache lines the faces read together; a gather by rank was 2-4x slower)."""
    out = np.empty((k, 3), u.dtype)
    for i in range(rank.shape[0]):
        r = rank[i]
        if r >= 0:
            out[r, 0] = u[i, 0]
            out[r, 1] = u[i, 1]
            out[r, 2] = u[i, 2]
    return out


# id(faces) -> (weak reference, (vertex ranks, how many are used), relabelled faces)
_ORDERS: dict[int, tuple[weakref.ref, tuple[np.ndarray, int], np.ndarray]] = {}


def _face_order(faces: np.ndarray) -> tuple[tuple[np.ndarray, int], np.ndarray] | None:
    """``first_use`` of a read-only faces array that owns its data (a Mesh's: it cannot change
    under the cache), once per array; None for any other array (not relabelled)."""
    if faces.flags.writeable or faces.base is not None or faces.ndim != 2 or len(faces) == 0:
        return None
    hit = _ORDERS.get(id(faces))
    if hit is not None and hit[0]() is faces:
        return hit[1], hit[2]
    rank, k, local = first_use(_ro(faces), int(faces.max()) + 1)
    for a in (rank, local):
        a.setflags(write=False)
    weakref.finalize(faces, _ORDERS.pop, id(faces), None)
    _ORDERS[id(faces)] = (weakref.ref(faces), (rank, int(k)), local)
    return (rank, int(k)), local


def remember_face_order(faces: np.ndarray, rank: np.ndarray, k: int, local: np.ndarray) -> None:
    """Keep ``first_use(faces, len(rank))`` = (``rank``, ``k``, ``local``), computed elsewhere
    (the weld's manifold test), as ``_face_order``'s for ``faces``, so no loop computes it
    again; only for faces that use every vertex (``k == len(rank)``: then ``len(rank)`` is the
    ``faces.max() + 1`` that ``_face_order`` passes) and that it would cache."""
    if faces.flags.writeable or faces.base is not None or faces.ndim != 2 or len(faces) == 0:
        return
    if k != len(rank) or local.shape != faces.shape or id(faces) in _ORDERS:
        return
    for a in (rank, local):
        a.setflags(write=False)
    weakref.finalize(faces, _ORDERS.pop, id(faces), None)
    _ORDERS[id(faces)] = (weakref.ref(faces), (rank, int(k)), local)


def _local(faces, *vertices):
    """``faces`` and each of ``vertices`` (n, 3) relabelled for the face loops (see above), or as
    they are for a small mesh or faces that may change."""
    if len(vertices[0]) <= LOCAL_MIN_VERTICES:
        return (faces, *vertices)
    found = _face_order(faces)
    if found is None:
        return (faces, *vertices)
    (rank, k), local = found
    return (local, *(_relabelled_once(v, faces, rank, k) for v in vertices))


# id(vertices) -> (weak reference, weak reference to the faces, relabelled copy)
_RELABELLED: dict[int, tuple[weakref.ref, weakref.ref, np.ndarray]] = {}


def _relabelled_once(v, faces, rank, k):
    """``_relabelled(v)``: once per read-only vertex array that owns its data (an analysis's own
    coordinates, which a key's passes read several times: it cannot change under the cache),
    anew for any other."""
    if v.flags.writeable or v.base is not None:
        return _relabelled(_ro(v), rank, k)
    hit = _RELABELLED.get(id(v))
    if hit is not None and hit[0]() is v and hit[1]() is faces:
        return hit[2]
    out = _relabelled(_ro(v), rank, k)
    out.setflags(write=False)
    if hit is None or hit[0]() is not v:
        weakref.finalize(v, _RELABELLED.pop, id(v), None)
    _RELABELLED[id(v)] = (weakref.ref(v), weakref.ref(faces), out)
    return out


def for_face_loops(faces: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(faces, vertices) for a face loop elsewhere (read-only): relabelled in the order the faces
    first use the vertices for a large mesh whose faces cannot change (a Mesh's), else as they
    are. A loop summing per face in face order gets the same values from either."""
    faces, vertices = _local(faces, vertices)
    return _ro(faces), _ro(vertices)


def cell_index(table: np.ndarray) -> CellIndex:
    table = np.ascontiguousarray(table, np.int64)
    if len(table) == 0:
        return CellIndex(_ro(table), _ro(np.zeros(0, np.int32)), _ro(np.zeros(3, np.int64)),
                         _ro(np.zeros(3, np.int64)))  # fmt: skip
    mask = (1 << 21) - 1
    rows = np.column_stack([(table >> 42) & mask, (table >> 21) & mask, table & mask]) - _BIAS
    lo = rows.min(axis=0)
    dims = rows.max(axis=0) - lo + 1
    if int(np.prod(dims)) > GRID_LIMIT:
        return CellIndex(_ro(table), _ro(np.zeros(0, np.int32)), _ro(lo), _ro(dims))
    grid = np.full(int(np.prod(dims)), -1, np.int32)
    r = rows - lo
    grid[(r[:, 0] * dims[1] + r[:, 1]) * dims[2] + r[:, 2]] = np.arange(len(table), dtype=np.int32)
    return CellIndex(_ro(table), _ro(grid), _ro(lo.astype(np.int64)), _ro(dims.astype(np.int64)))


@_jit
def _find(b0, b1, b2, grid, lo, dims, table):
    """Index in the table of the cube with lattice coordinates (b0, b1, b2), -1 if absent."""
    i0 = b0 - lo[0]
    i1 = b1 - lo[1]
    i2 = b2 - lo[2]
    if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= dims[0] or i1 >= dims[1] or i2 >= dims[2]:
        return -1  # outside the table's box (tested first: most lookups end here)
    if table is not None:  # no dense grid: binary search (pruned when compiled for a grid)
        key = ((b0 + _BIAS) << 42) | ((b1 + _BIAS) << 21) | (b2 + _BIAS)
        first, last = 0, table.size
        while first < last:
            mid = (first + last) >> 1
            if table[mid] < key:
                first = mid + 1
            else:
                last = mid
        return first if first < table.size and table[first] == key else -1
    return grid[(i0 * dims[1] + i1) * dims[2] + i2]


@_jit
def _cube(p0, p1, p2, M, off):
    """Lattice coordinates (floored) and window of one canonical point, as Lattice.cubes."""
    x0 = p0 * M[0, 0] + p1 * M[1, 0] + p2 * M[2, 0] + off[0]
    x1 = p0 * M[0, 1] + p1 * M[1, 1] + p2 * M[2, 1] + off[1]
    x2 = p0 * M[0, 2] + p1 * M[1, 2] + p2 * M[2, 2] + off[2]
    return _cube_axes(x0, x1, x2)


@_jit
def _lattice(u, i, M, off):
    """Lattice coordinates of vertex ``i``, as Lattice.cubes computes them."""
    p0, p1, p2 = u[i, 0], u[i, 1], u[i, 2]
    return (
        p0 * M[0, 0] + p1 * M[1, 0] + p2 * M[2, 0] + off[0],
        p0 * M[0, 1] + p1 * M[1, 1] + p2 * M[2, 1] + off[1],
        p0 * M[0, 2] + p1 * M[1, 2] + p2 * M[2, 2] + off[2],
    )


@_jit
def _index(i):
    """``i`` as an unsigned index, for which numba emits no wrap-around test (a face's vertex
    indices are never negative)."""
    return np.uint64(i)


@_jit
def _vertex_lattice(u, M, off, grid, lo, dims, table):
    """(n, 4): every vertex's lattice coordinates (``_lattice``'s values) and the table index of
    its cube (-1 if none; exact as a float), once per vertex rather than once per face corner (a
    vertex is a corner of about six faces). A row of 32 bytes, one cache line: a per-call
    temporary of 32 bytes a vertex, made only for a mesh it keeps in cache (VERTEX_TABLE_LIMIT)."""
    L = np.empty((u.shape[0], 4))
    for i in range(u.shape[0]):
        x0, x1, x2 = _lattice(u, i, M, off)
        L[i, 0], L[i, 1], L[i, 2] = x0, x1, x2
        L[i, 3] = _find(np.int64(np.floor(x0)), np.int64(np.floor(x1)), np.int64(np.floor(x2)),
                        grid, lo, dims, table)  # fmt: skip
    return L


@_jit
def _corners(u, L, a, b, c, M, off, grid, lo, dims, table):
    """Lattice coordinates of the corners ``a, b, c`` (from the vertex table ``L``, or computed
    when it is None) and the table index of the cube all three are in: -1 if that cube is not in
    the table, -2 if they are not in one cube. With ``L``, corners with one index >= 0 share that
    cube (an index names one cube), and only corners all outside the table compare floors."""
    if L is None:
        xa, xb, xc = _lattice(u, a, M, off), _lattice(u, b, M, off), _lattice(u, c, M, off)
    else:
        xa = (L[a, 0], L[a, 1], L[a, 2])
        xb = (L[b, 0], L[b, 1], L[b, 2])
        xc = (L[c, 0], L[c, 1], L[c, 2])
        ja = L[a, 3]
        if ja != L[b, 3] or ja != L[c, 3]:
            return xa, xb, xc, -2
        if ja >= 0.0:
            return xa, xb, xc, np.int64(ja)
    e0, e1, e2 = np.floor(xa[0]), np.floor(xa[1]), np.floor(xa[2])
    if not (
        e0 == np.floor(xb[0]) and e1 == np.floor(xb[1]) and e2 == np.floor(xb[2])
        and e0 == np.floor(xc[0]) and e1 == np.floor(xc[1]) and e2 == np.floor(xc[2])
    ):  # fmt: skip
        return xa, xb, xc, -2
    if L is not None:
        return xa, xb, xc, -1
    return xa, xb, xc, _find(np.int64(e0), np.int64(e1), np.int64(e2), grid, lo, dims, table)


@_jit
def _moments(u, faces, area, M, off, grid, lo, dims, table, centres, rec_s, rec_j, rec_w, second,
             u2, L):  # fmt: skip
    """(c, 10) windowed moments of the samples of ``u`` about each cell's centre (the six second
    moments left 0 unless ``second`` is not None); how many samples counted, each recorded
    (sample, cell, weight) in ``rec_*`` unless those are None; and, unless ``u2`` is None, the
    first moments of the same samples of ``u2`` laid out (cell and weight) as in ``u``, summed
    as ``_moments_at`` sums them (the same values). ``L``: ``_vertex_lattice``, or None.

    A face whose corners share a cube has its three samples in it (a cube is convex): one lookup,
    and none of the work for a cube outside the table (often a large share of the faces). A
    sample's lattice coordinates are those of its face's corners combined as the sample is (the
    same point to rounding). Sums run in registers while consecutive samples stay in one cell."""
    acc = np.zeros((centres.shape[0], _N_MOMENTS))
    acc2 = np.zeros((centres.shape[0] if u2 is not None else 0, _N_MOMENTS))
    count = 0
    jc = -1
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = 0.0
    r0 = r1 = r2 = r3 = 0.0
    c0 = c1 = c2 = 0.0
    k0 = k1 = k2 = 0.0
    e0 = e1 = e2 = 0.0
    for f in range(faces.shape[0]):
        a, b, c = _index(faces[f, 0]), _index(faces[f, 1]), _index(faces[f, 2])
        xa, xb, xc, j = _corners(u, L, a, b, c, M, off, grid, lo, dims, table)
        if j == -1:
            continue
        inside = j >= 0
        if inside:
            e0, e1, e2 = np.floor(xa[0]), np.floor(xa[1]), np.floor(xa[2])
        y0 = (xa[0] + xb[0] + xc[0]) * _SIXTH
        y1 = (xa[1] + xb[1] + xc[1]) * _SIXTH
        y2 = (xa[2] + xb[2] + xc[2]) * _SIXTH
        h0 = (u[a, 0] + u[b, 0] + u[c, 0]) * _SIXTH
        h1 = (u[a, 1] + u[b, 1] + u[c, 1]) * _SIXTH
        h2 = (u[a, 2] + u[b, 2] + u[c, 2]) * _SIXTH
        if u2 is not None:
            k0 = (u2[a, 0] + u2[b, 0] + u2[c, 0]) * _SIXTH
            k1 = (u2[a, 1] + u2[b, 1] + u2[c, 1]) * _SIXTH
            k2 = (u2[a, 2] + u2[b, 2] + u2[c, 2]) * _SIXTH
        for k in range(3):
            v = _index(faces[f, k])
            x = xa if k == 0 else (xb if k == 1 else xc)
            t0 = y0 + 0.5 * x[0]
            t1 = y1 + 0.5 * x[1]
            t2 = y2 + 0.5 * x[2]
            if not inside:
                e0, e1, e2 = np.floor(t0), np.floor(t1), np.floor(t2)
                j = _find(np.int64(e0), np.int64(e1), np.int64(e2), grid, lo, dims, table)
                if j < 0:
                    continue
            g0, g1, g2 = t0 - e0, t1 - e1, t2 - e2
            ww = area[f] * (
                (4.0 * g0 * (1.0 - g0)) * (4.0 * g1 * (1.0 - g1)) * (4.0 * g2 * (1.0 - g2))
            )
            if ww == 0.0:
                continue
            if rec_s is not None:
                rec_s[count] = 3 * f + k
                rec_j[count] = j
                rec_w[count] = ww
            count += 1
            if j != jc:
                if jc >= 0:
                    _flush(acc[jc], s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, second)
                    if u2 is not None:
                        _flush(acc2[jc], r0, r1, r2, r3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, None)
                s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = 0.0
                r0 = r1 = r2 = r3 = 0.0
                jc = j
                c0, c1, c2 = centres[j, 0], centres[j, 1], centres[j, 2]
            if u2 is not None:
                q0 = k0 + 0.5 * u2[v, 0]
                q1 = k1 + 0.5 * u2[v, 1]
                q2 = k2 + 0.5 * u2[v, 2]
                r0 += ww
                r1 += ww * (q0 - c0)
                r2 += ww * (q1 - c1)
                r3 += ww * (q2 - c2)
            p0 = h0 + 0.5 * u[v, 0]
            p1 = h1 + 0.5 * u[v, 1]
            p2 = h2 + 0.5 * u[v, 2]
            d0, d1, d2 = p0 - c0, p1 - c1, p2 - c2
            w0, w1, w2 = ww * d0, ww * d1, ww * d2
            s0 += ww
            s1 += w0
            s2 += w1
            s3 += w2
            if second is not None:  # compiled out when None (the offsets need no more)
                s4 += w0 * d0
                s5 += w0 * d1
                s6 += w0 * d2
                s7 += w1 * d1
                s8 += w1 * d2
                s9 += w2 * d2
    if jc >= 0:
        _flush(acc[jc], s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, second)
        if u2 is not None:
            _flush(acc2[jc], r0, r1, r2, r3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, None)
    return acc, count, acc2


def _vertex_table(u, M, off, index: CellIndex, relabelled: bool = False):
    """``_vertex_lattice`` of ``u`` if it pays, else None: for a mesh small enough for the table
    to stay in cache, or for vertices relabelled in the order the faces first use them
    (``_local``), whose table rows the faces then read in nearly that order too (docs/DESIGN.md,
    "Speed"). Either way the loops get the same values (``_corners``)."""
    if len(u) > VERTEX_TABLE_LIMIT and not relabelled:
        return None
    return _vertex_lattice(u, M, off, index.grid, index.lo, index.dims, index.search)


@_jit
def _flush(row, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, second):
    """Add a run's sums to its cell's row; the second moments only if ``second`` is not None
    (else they are 0 and the row's stay 0: the same values from 4 adds of 10)."""
    row[0] += s0
    row[1] += s1
    row[2] += s2
    row[3] += s3
    if second is None:
        return
    row[4] += s4
    row[5] += s5
    row[6] += s6
    row[7] += s7
    row[8] += s8
    row[9] += s9


@_jit
def _moments_at(up, faces, rec_s, rec_j, rec_w, centres, second):
    """``_moments`` of ``up`` over recorded samples (a layout fixed beforehand), each sample's
    point computed as ``_moments`` computes it, a face's centroid once for its samples."""
    acc = np.zeros((centres.shape[0], _N_MOMENTS))
    fc = -1
    jc = -1
    h0 = h1 = h2 = 0.0
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = 0.0
    c0 = c1 = c2 = 0.0
    for i in range(rec_s.shape[0]):
        s = rec_s[i]
        f = s // 3
        if f != fc:
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            h0 = (up[a, 0] + up[b, 0] + up[c, 0]) * _SIXTH
            h1 = (up[a, 1] + up[b, 1] + up[c, 1]) * _SIXTH
            h2 = (up[a, 2] + up[b, 2] + up[c, 2]) * _SIXTH
            fc = f
        j = rec_j[i]
        if j != jc:
            if jc >= 0:
                _flush(acc[jc], s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, second)
            s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = 0.0
            jc = j
            c0, c1, c2 = centres[j, 0], centres[j, 1], centres[j, 2]
        v = faces[f, s - 3 * f]
        ww = rec_w[i]
        p0 = h0 + 0.5 * up[v, 0]
        p1 = h1 + 0.5 * up[v, 1]
        p2 = h2 + 0.5 * up[v, 2]
        d0, d1, d2 = p0 - c0, p1 - c1, p2 - c2
        w0, w1, w2 = ww * d0, ww * d1, ww * d2
        s0 += ww
        s1 += w0
        s2 += w1
        s3 += w2
        if second is not None:
            s4 += w0 * d0
            s5 += w0 * d1
            s6 += w0 * d2
            s7 += w1 * d1
            s8 += w1 * d2
            s9 += w2 * d2
    if jc >= 0:
        _flush(acc[jc], s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, second)
    return acc


@dataclass(frozen=True)
class SampleLayout:
    """The samples that count under one layout: each one's index (3 f + corner), cell and weight
    (area times window), in sample order."""

    sample: np.ndarray  # (k,) int32
    cell: np.ndarray  # (k,) int32
    weight: np.ndarray  # (k,) float64


@_jit
def _restricted_layout(sample, cell, weight, kept):
    count = 0
    for i in range(cell.shape[0]):
        if kept[cell[i]] >= 0:
            count += 1
    out_s = np.empty(count, np.int32)
    out_j = np.empty(count, np.int32)
    out_w = np.empty(count)
    k = 0
    for i in range(cell.shape[0]):
        j = kept[cell[i]]
        if j >= 0:
            out_s[k] = sample[i]
            out_j[k] = j
            out_w[k] = weight[i]
            k += 1
    return out_s, out_j, out_w


def restricted_layout(layout: SampleLayout, kept: np.ndarray) -> SampleLayout:
    """The samples of ``layout`` whose cell ``kept`` maps to a cell of another table (``kept``:
    old cell index -> new, -1 for a cell left out), in sample order, with the new indices (one
    pass instead of numpy's gather, mask and three selections)."""
    s, j, w = _restricted_layout(_ro(layout.sample), _ro(layout.cell), _ro(layout.weight),
                                 _ro(np.asarray(kept, np.int64)))  # fmt: skip
    return SampleLayout(s, j, w)


def cell_moments(
    u: np.ndarray,
    faces: np.ndarray,
    area: np.ndarray,
    M: np.ndarray,
    off: np.ndarray,
    index: CellIndex,
    centres: np.ndarray,
    record: bool = False,
    second: bool = True,
) -> tuple[np.ndarray, SampleLayout | None]:
    """(c, 10) windowed moments of the samples of ``u`` about each table cell's centre (without
    ``second``, the second moments are left 0: the patch offsets need only the first, and the
    loop runs measurably faster without); with ``record``, also the samples'
    :class:`SampleLayout` (else None)."""
    centres = np.ascontiguousarray(centres, np.float64)
    rec_s = np.empty(3 * len(faces), np.int32) if record else None
    rec_j = np.empty(3 * len(faces), np.int32) if record else None
    rec_w = np.empty(3 * len(faces)) if record else None
    local, u = _local(faces, u)
    u, M, off = _ro(u), _ro(M), _ro(off)
    acc, count, _ = _moments(u, _ro(local), _ro(area), M, off, index.grid, index.lo, index.dims,
                             index.search, _ro(centres), rec_s, rec_j, rec_w,
                             _SECOND if second else None, None,
                             _vertex_table(u, M, off, index, local is not faces))  # fmt: skip
    if rec_s is None or rec_j is None or rec_w is None:
        return acc, None
    return acc, SampleLayout(rec_s[:count], rec_j[:count], rec_w[:count])


def cell_moments_pair(u, u2, faces, area, M, off, index: CellIndex, centres):
    """First moments (c, 10; the second left 0) of the samples of ``u``, and of the same samples
    of ``u2`` laid out as in ``u``: ``cell_moments(u, ..., record=True)`` then
    ``cell_moments_at(u2, ...)`` in one pass and no record (the same values)."""
    centres = np.ascontiguousarray(centres, np.float64)
    local, u, u2 = _local(faces, u, u2)
    u, M, off = _ro(u), _ro(M), _ro(off)
    acc, _, acc2 = _moments(u, _ro(local), _ro(area), M, off, index.grid, index.lo, index.dims,
                            index.search, _ro(centres), None, None, None, None, _ro(u2),
                            _vertex_table(u, M, off, index, local is not faces))  # fmt: skip
    return acc, acc2


def cell_moments_at(up, faces, layout: SampleLayout, centres, second=True):
    """``cell_moments`` of ``up`` with the samples' cells and windows fixed by ``layout``."""
    centres = np.ascontiguousarray(centres, np.float64)
    faces, up = _local(faces, up)
    return _moments_at(_ro(up), _ro(faces), _ro(layout.sample), _ro(layout.cell),
                       _ro(layout.weight), _ro(centres), _SECOND if second else None)  # fmt: skip


def patch_offsets(acc, centres, normals):
    """W (c,) and S (c,): each cell's windowed area and the offset of its patch's mean point
    along the cell's ``normals`` (c, 3) (see robust.cells.statistics)."""
    W = acc[:, 0]
    has = W > 0
    d = acc[:, 1:4] / np.where(has, W, 1.0)[:, None]
    S = np.sum(normals * (centres + d), axis=1)
    return W, np.where(has, S, 0.0)


def patch_normals(acc):
    """(c, 3) unit normal of each cell's patch: the least-variance axis of its samples."""
    W = acc[:, 0]
    has = W > 0
    m = acc / np.where(has, W, 1.0)[:, None]
    d = m[:, 1:4]
    cxx = np.empty((len(W), 3, 3))
    for col, (a, b) in enumerate(_PAIRS):
        cxx[:, a, b] = cxx[:, b, a] = np.where(has, m[:, 4 + col] - d[:, a] * d[:, b], 0.0)
    return np.linalg.eigh(cxx)[1][:, :, 0]  # ascending eigenvalues: the first is the normal


@_jit
def _vertex_cells(u, M, off, grid, lo, dims, table, cell, window):
    for i in range(u.shape[0]):
        b0, b1, b2, win = _cube(u[i, 0], u[i, 1], u[i, 2], M, off)
        j = _find(b0, b1, b2, grid, lo, dims, table)
        cell[i] = j
        window[i] = win if j >= 0 else 0.0


def vertex_cells(
    u: np.ndarray, M: np.ndarray, off: np.ndarray, index: CellIndex
) -> tuple[np.ndarray, np.ndarray]:
    """Table index (n,) (-1 if none) and window (n,) (0 if none) of every vertex."""
    cell, window = np.empty(len(u), np.int64), np.empty(len(u))
    _vertex_cells(_ro(u), _ro(M), _ro(off), index.grid, index.lo, index.dims, index.search, cell,
                  window)  # fmt: skip
    return cell, window



def filled(u, w, M, off, index: CellIndex) -> tuple[float, float]:
    """(weight of the vertices in the table's cells, each times its window; weight of the
    vertices in the box the table spans): how much of the surface where the cells are lies in
    them, one vertex pass without arrays."""
    if len(index.table) == 0:
        return 0.0, 0.0
    w = _ro(np.asarray(w, np.float64))
    windowed, in_box, _, _ = _filled_twice(_ro(u), w, w, _ro(M), _ro(off), index.grid, index.lo,
                                           index.dims, index.search)  # fmt: skip
    return windowed, in_box

@_jit
def _filled_twice(u, w, v, M, off, grid, lo, dims, table):
    windowed, in_box, windowed_v, in_box_v = 0.0, 0.0, 0.0, 0.0
    for i in range(u.shape[0]):
        b0, b1, b2, win = _cube(u[i, 0], u[i, 1], u[i, 2], M, off)
        i0, i1, i2 = b0 - lo[0], b1 - lo[1], b2 - lo[2]
        if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= dims[0] or i1 >= dims[1] or i2 >= dims[2]:
            continue
        in_box += w[i]
        in_box_v += v[i]
        if _find(b0, b1, b2, grid, lo, dims, table) >= 0:
            windowed += win * w[i]
            windowed_v += win * v[i]
    return windowed, in_box, windowed_v, in_box_v


def filled_twice(
    u, w, v, M, off, index: CellIndex
) -> tuple[tuple[float, float], tuple[float, float]]:
    """:func:`filled` under two vertex weightings ``w`` and ``v`` in one vertex pass: each
    pair bitwise what :func:`filled` gives (the same terms, summed in the same order)."""
    if len(index.table) == 0:
        return (0.0, 0.0), (0.0, 0.0)
    a, b, c, d = _filled_twice(_ro(u), _ro(np.asarray(w, np.float64)),
                               _ro(np.asarray(v, np.float64)), _ro(M), _ro(off), index.grid,
                               index.lo, index.dims, index.search)  # fmt: skip
    return (a, b), (c, d)


@_jit
def _normal_move(u0, eps, cell, window, normals, out):
    for i in range(u0.shape[0]):
        j = cell[i]
        if j < 0:
            out[i, 0], out[i, 1], out[i, 2] = u0[i, 0], u0[i, 1], u0[i, 2]
            continue
        shift = eps[j] * window[i]
        out[i, 0] = u0[i, 0] + shift * normals[j, 0]
        out[i, 1] = u0[i, 1] + shift * normals[j, 1]
        out[i, 2] = u0[i, 2] + shift * normals[j, 2]


def normal_move(
    u0: np.ndarray,
    eps: np.ndarray,
    cell: np.ndarray,
    window: np.ndarray,
    normals: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``u0`` moved along its cell's normal by ``eps[cell] * window`` (robust.mark's update),
    written to ``out`` if given (a fresh buffer costs its page faults)."""
    out = np.empty_like(u0) if out is None else out
    _normal_move(_ro(u0), _ro(eps), _ro(cell), _ro(window),
                 _ro(np.ascontiguousarray(normals, np.float64)), out)  # fmt: skip
    return out


# --- cube areas ------------------------------------------------------------------------------


@_jit
def _box(u, M, off):
    """Smallest and largest floored lattice coordinates (3,) of the vertices ``u``."""
    lo = np.full(3, np.iinfo(np.int64).max)
    hi = np.full(3, np.iinfo(np.int64).min)
    for i in range(u.shape[0]):
        b0, b1, b2, _ = _cube(u[i, 0], u[i, 1], u[i, 2], M, off)
        lo[0] = min(lo[0], b0)
        lo[1] = min(lo[1], b1)
        lo[2] = min(lo[2], b2)
        hi[0] = max(hi[0], b0)
        hi[1] = max(hi[1], b1)
        hi[2] = max(hi[2], b2)
    return lo, hi


@_jit
def _cube_axes(x0, x1, x2):
    """``_cube`` of lattice coordinates already computed."""
    f0 = np.floor(x0)
    f1 = np.floor(x1)
    f2 = np.floor(x2)
    g0 = x0 - f0
    g1 = x1 - f1
    g2 = x2 - f2
    g0 = 4.0 * g0 * (1.0 - g0)
    g1 = 4.0 * g1 * (1.0 - g1)
    g2 = 4.0 * g2 * (1.0 - g2)
    return np.int64(f0), np.int64(f1), np.int64(f2), g0 * g1 * g2


@_jit
def _cube_sums(u, faces, area, M, off, lo, dims, total, met, axes):
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        h0 = (u[a, 0] + u[b, 0] + u[c, 0]) / 6.0  # as sample_points, once per face
        h1 = (u[a, 1] + u[b, 1] + u[c, 1]) / 6.0
        h2 = (u[a, 2] + u[b, 2] + u[c, 2]) / 6.0
        for k in range(3):
            v = faces[f, k]
            q0, q1, q2 = h0 + 0.5 * u[v, 0], h1 + 0.5 * u[v, 1], h2 + 0.5 * u[v, 2]
            if axes is None:
                b0, b1, b2, win = _cube(q0, q1, q2, M, off)
            else:  # an axis-aligned lattice at the origin: the same coordinates (but for the
                # sign of a zero, which no floor, window or sum sees) from a third of the work
                b0, b1, b2, win = _cube_axes(q0 * M[0, 0], q1 * M[1, 1], q2 * M[2, 2])
            i0 = b0 - lo[0]
            i1 = b1 - lo[1]
            i2 = b2 - lo[2]
            if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= dims[0] or i1 >= dims[1] or i2 >= dims[2]:
                return False
            i = (i0 * dims[1] + i1) * dims[2] + i2
            total[i] += area[f] * win
            met[i] = True
    return True


def cube_areas(u, faces, area, M, off):
    """Windowed surface area of every cube met by the samples of ``u`` (weights ``area`` (m,) per
    face): sorted packed ids (c,) and areas (c,), the same values as lattice.cube_areas of
    lattice.sample_points; None if the cubes around the vertices (whose hull holds the samples)
    span a box too large for a dense grid (the caller then takes the sorting path)."""
    faces, u = _local(faces, u)
    u, faces, area, M, off = _ro(u), _ro(faces), _ro(area), _ro(M), _ro(off)
    lo, hi = _box(u, M, off)
    lo -= 1  # a sample rounds at most an ulp outside the vertices' hull
    dims = hi + 2 - lo
    if float(np.prod(dims.astype(np.float64))) > GRID_LIMIT:
        return None
    size = int(np.prod(dims))
    total = np.zeros(size)
    met = np.zeros(size, np.bool_)
    axes = np.array_equal(M, np.diag(np.diag(M))) and not np.any(off)
    if not _cube_sums(u, faces, area, M, off, _ro(lo), _ro(dims), total, met,
                      _SECOND if axes else None):  # fmt: skip
        return None
    flat = np.flatnonzero(met)
    i2 = flat % dims[2]
    i1 = (flat // dims[2]) % dims[1]
    i0 = flat // (dims[1] * dims[2])
    s0, s1, s2 = i0 + lo[0] + _BIAS, i1 + lo[1] + _BIAS, i2 + lo[2] + _BIAS
    return (s0 << 42) | (s1 << 21) | s2, total[flat]


@_jit
def _cube_sums_at(u, faces, area, inv, lo, dims, start, total, met):
    """``_cube_sums`` on axis-aligned lattices at the origin of every spacing ``1 / inv[s]`` in
    one pass: the same samples, coordinates, windows and sums in the same order, each spacing in
    its grid at ``start[s]`` of ``total``; False if a sample falls outside its grid."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        h0 = (u[a, 0] + u[b, 0] + u[c, 0]) / 6.0  # as _cube_sums
        h1 = (u[a, 1] + u[b, 1] + u[c, 1]) / 6.0
        h2 = (u[a, 2] + u[b, 2] + u[c, 2]) / 6.0
        for k in range(3):
            v = faces[f, k]
            q0, q1, q2 = h0 + 0.5 * u[v, 0], h1 + 0.5 * u[v, 1], h2 + 0.5 * u[v, 2]
            for s in range(inv.shape[0]):
                b0, b1, b2, win = _cube_axes(q0 * inv[s], q1 * inv[s], q2 * inv[s])
                i0 = b0 - lo[s, 0]
                i1 = b1 - lo[s, 1]
                i2 = b2 - lo[s, 2]
                if (i0 < 0 or i1 < 0 or i2 < 0 or i0 >= dims[s, 0] or i1 >= dims[s, 1]
                        or i2 >= dims[s, 2]):  # fmt: skip
                    return False
                i = start[s] + (i0 * dims[s, 1] + i1) * dims[s, 2] + i2
                w = area[f] * win
                total[i] += w
                if w == 0.0:  # met, though it adds nothing (every other cube met sums > 0)
                    met[i] = True
    return True


@_jit
def _bounds(u):
    """Smallest and largest coordinate (3,) of the rows of ``u`` (n >= 1, finite), one pass (a
    numpy reduction along the rows of an (n, 3) array is strided: several times slower)."""
    low = u[0].copy()
    high = u[0].copy()
    for i in range(1, u.shape[0]):
        for a in range(3):
            x = u[i, a]
            if x < low[a]:
                low[a] = x
            if x > high[a]:
                high[a] = x
    return low, high


def cube_areas_at(u, faces, area, spacings, limit: int = GRID_LIMIT):
    """For each spacing, the windowed surface areas (unsorted) of the cubes that the samples of
    ``u`` meet on the axis-aligned lattice at the origin (``Lattice(np.eye(3), np.zeros(3),
    spacing)``): the values :func:`cube_areas` gives for it, bitwise, for every spacing at once in
    one pass over the faces (a pass costs its gathers, which the spacings share). None if the
    grids would hold more than ``limit`` entries together or a sample falls outside its grid
    (the caller then takes one spacing at a time)."""
    faces, u = _local(faces, u)
    u, faces, area = _ro(u), _ro(faces), _ro(area)
    inv = np.array([1.0 / s for s in spacings])  # M[i, i] of np.eye(3) / spacing
    low, high = _bounds(u)  # u.min(axis=0), u.max(axis=0) (finite: exact either way)
    lo = np.floor(low[None, :] * inv[:, None]).astype(np.int64) - 1  # samples round an ulp out
    dims = np.floor(high[None, :] * inv[:, None]).astype(np.int64) + 2 - lo
    sizes = np.prod(dims.astype(np.float64), axis=1)
    if float(sizes.sum()) > limit:
        return None
    sizes = sizes.astype(np.int64)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    total = np.zeros(int(sizes.sum()))
    met = np.zeros(len(total), np.bool_)
    if not _cube_sums_at(u, faces, area, _ro(inv), _ro(lo), _ro(dims), _ro(start), total, met):
        return None
    met |= total > 0  # terms are >= 0: a cube's sum is > 0 once one of them is
    return [total[a:a + n][met[a:a + n]] for a, n in zip(start, sizes, strict=True)]


# --- pose ------------------------------------------------------------------------------------


@_jit
def _weighted_moments(V, w):
    """Total weight, centroid (3,), covariance (3, 3) about it: blocked sums (pairwise-like
    error) as numpy's reductions."""
    n = V.shape[0]
    block = 4096
    total = 0.0
    s = np.zeros(3)
    for start in range(0, n, block):
        bt = 0.0
        b = np.zeros(3)
        for i in range(start, min(n, start + block)):
            bt += w[i]
            b[0] += w[i] * V[i, 0]
            b[1] += w[i] * V[i, 1]
            b[2] += w[i] * V[i, 2]
        total += bt
        s += b
    c = s / total
    C = np.zeros((3, 3))
    for start in range(0, n, block):
        B = np.zeros((3, 3))
        for i in range(start, min(n, start + block)):
            x0 = V[i, 0] - c[0]
            x1 = V[i, 1] - c[1]
            x2 = V[i, 2] - c[2]
            wi = w[i]
            B[0, 0] += wi * x0 * x0
            B[0, 1] += wi * x0 * x1
            B[0, 2] += wi * x0 * x2
            B[1, 1] += wi * x1 * x1
            B[1, 2] += wi * x1 * x2
            B[2, 2] += wi * x2 * x2
        C += B
    C[1, 0] = C[0, 1]
    C[2, 0] = C[0, 2]
    C[2, 1] = C[1, 2]
    return total, c, C / total


@_jit
def _weighted_skew(V, w, c, F, total):
    n = V.shape[0]
    block = 4096
    s = np.zeros(3)
    for start in range(0, n, block):
        b = np.zeros(3)
        for i in range(start, min(n, start + block)):
            x0 = V[i, 0] - c[0]
            x1 = V[i, 1] - c[1]
            x2 = V[i, 2] - c[2]
            for a in range(3):
                y = x0 * F[a, 0] + x1 * F[a, 1] + x2 * F[a, 2]
                b[a] += w[i] * y * y * y
        s += b
    return s / total


@_jit
def _scaled_pose_moments(V, factors, faces):
    scaled = np.empty((V.shape[0], 3))
    for i in range(V.shape[0]):
        for k in range(3):
            scaled[i, k] = V[i, k] * factors[k]
    face_area = np.empty(faces.shape[0])
    _face_areas(scaled, faces, face_area)
    weights = np.zeros(V.shape[0])
    _vertex_areas(faces, face_area, weights)
    return _weighted_moments(scaled, weights)


def scaled_pose_moments(V: np.ndarray, factors: np.ndarray, faces: np.ndarray):
    """:func:`pose_moments` of ``V * factors`` under its vertex areas (one compiled call for the
    four passes ``canonical.undo_axis_scaling`` makes per iteration, bitwise theirs)."""
    return _scaled_pose_moments(_ro(np.asarray(V, np.float64)),
                                _ro(np.asarray(factors, np.float64)), _ro(faces))  # fmt: skip


def pose_moments(V: np.ndarray, w: np.ndarray):
    """(total weight, centroid (3,), covariance (3, 3)) of ``V`` under ``w`` (canonical_pose's)."""
    return _weighted_moments(_ro(np.asarray(V, np.float64)), _ro(np.asarray(w, np.float64)))


def pose_skew(V, w, c, frame, total):
    """(3,) third moments along the rows of ``frame`` about ``c`` (canonical_pose's skew)."""
    return _weighted_skew(
        _ro(np.asarray(V, np.float64)),
        _ro(np.asarray(w, np.float64)),
        _ro(np.asarray(c, np.float64)),
        _ro(np.asarray(frame, np.float64)),
        float(total),
    )


@_jit
def _rms_diff(A, B):
    n = A.shape[0]
    block = 4096
    total = 0.0
    for start in range(0, n, block):
        b = 0.0
        for i in range(start, min(n, start + block)):
            d0 = A[i, 0] - B[i, 0]
            d1 = A[i, 1] - B[i, 1]
            d2 = A[i, 2] - B[i, 2]
            b += d0 * d0 + d1 * d1 + d2 * d2
        total += b
    return np.sqrt(total / n) if n > 0 else np.nan


def rms_diff(A: np.ndarray, B: np.ndarray) -> float:
    """Root mean square length of the rows of ``A - B`` (n, 3), without the difference array."""
    return float(
        _rms_diff(_view_ro(np.asarray(A, np.float64)), _view_ro(np.asarray(B, np.float64)))
    )


@_jit
def _affine(V, c_from, A, c_to, out):
    for i in range(V.shape[0]):
        x0 = V[i, 0] - c_from[0]
        x1 = V[i, 1] - c_from[1]
        x2 = V[i, 2] - c_from[2]
        for a in range(3):
            out[i, a] = c_to[a] + (x0 * A[a, 0] + x1 * A[a, 1] + x2 * A[a, 2])


def affine(V, c_from, A, c_to, out=None):
    """``c_to + (V - c_from) @ A.T`` (n, 3), summed as ``lattice.apply_3x3``; ``out`` may be ``V``
    itself (each row is read before it is written)."""
    V = np.asarray(V, np.float64)
    out = np.empty((len(V), 3)) if out is None else out
    _affine(
        _ro(V),
        _ro(np.asarray(c_from, np.float64)),
        _ro(np.asarray(A, np.float64)),
        _ro(np.asarray(c_to, np.float64)),
        out,
    )
    return out


@_jit
def _vertex_areas(faces, face_area, out):
    for f in range(faces.shape[0]):
        t = face_area[f] / 3.0
        out[faces[f, 0]] += t
        out[faces[f, 1]] += t
        out[faces[f, 2]] += t


def vertex_areas(faces: np.ndarray, face_area: np.ndarray, n: int) -> np.ndarray:
    """(n,) one third of the area of the faces around each vertex, summed in face order (as the
    vertex-face incidence product)."""
    out = np.zeros(n)
    _vertex_areas(_ro(faces), _ro(face_area), out)
    return out


@_jit
def _vertex_sums(faces, per_face, out):
    for f in range(faces.shape[0]):
        t = per_face[f]
        out[faces[f, 0]] += t
        out[faces[f, 1]] += t
        out[faces[f, 2]] += t


def vertex_sums(faces: np.ndarray, per_face: np.ndarray, n: int) -> np.ndarray:
    """(n,) the sum of ``per_face`` over the faces around each vertex, in face order: with
    ``per_face = face_area / 3.0`` the values of :func:`vertex_areas` (the same terms summed
    alike), for a caller that has the thirds (robust sample weights) and not the areas."""
    out = np.zeros(n)
    _vertex_sums(_ro(faces), _ro(per_face), out)
    return out


@_jit
def _face_areas(u, faces, out):
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e0 = u[b, 0] - u[a, 0]
        e1 = u[b, 1] - u[a, 1]
        e2 = u[b, 2] - u[a, 2]
        g0 = u[c, 0] - u[a, 0]
        g1 = u[c, 1] - u[a, 1]
        g2 = u[c, 2] - u[a, 2]
        x = e1 * g2 - e2 * g1
        y = e2 * g0 - e0 * g2
        z = e0 * g1 - e1 * g0
        out[f] = 0.5 * np.sqrt(x * x + y * y + z * z)


def face_areas(u: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) triangle areas of ``u``, as 0.5 |(b - a) x (c - a)| (Mesh.face_areas' values), read
    from the vertices relabelled for the face loops (each face's area from the same three rows:
    the same values, without the welded mesh's cache misses)."""
    out = np.empty(len(faces))
    local, v = _local(faces, u)
    _face_areas(_ro(v), _ro(local), out)
    return out


# --- matching statistics ---------------------------------------------------------------------


@_jit
def _weighted_pmf(q, out):
    out[0] = 1.0
    top = 0
    for i in range(q.shape[0]):
        qi = q[i]
        if qi <= 0:
            continue
        top += qi
        for a in range(top, qi - 1, -1):  # downwards: out[a - qi] is still the old value
            out[a] = 0.5 * (out[a] + out[a - qi])
        for a in range(qi - 1, -1, -1):
            out[a] = 0.5 * out[a]


def weighted_pmf(q: np.ndarray) -> np.ndarray:
    """(sum q + 1,) P(A = a) for A = sum_i q_i B_i, B_i ~ Bernoulli(1/2) independent, q >= 0
    integers: the shift-and-add convolution of statistics.log10_weighted_tails, in one loop."""
    q = np.ascontiguousarray(q, np.int64)
    out = np.zeros(int(q[q > 0].sum()) + 1)
    _weighted_pmf(_ro(q), out)
    return out


@_jit
def _pmf_swapping(q, a, b):
    # _weighted_pmf's values, each the same one operation on the same two old values, written
    # into the other of two zeroed buffers through slices: the loop carries no dependence and
    # has no index to wrap, so it vectorises (bench/scan/BLIND_COST.md; bitwise: the tests)
    cur, nxt = a, b
    cur[0] = 1.0
    top = 0
    for i in range(q.shape[0]):
        qi = q[i]
        if qi <= 0:
            continue
        for x in range(qi):
            nxt[x] = 0.5 * cur[x]  # beyond top cur is still 0: buffers are written upwards
        low, high, out = cur[: top + 1], cur[qi : top + qi + 1], nxt[qi : top + qi + 1]
        for x in range(top + 1):
            out[x] = 0.5 * (high[x] + low[x])
        top += qi
        cur, nxt = nxt, cur
    return cur


@_jit
def _tails_at(q, q_starts, A, a_starts, out):
    for g in range(q_starts.shape[0] - 1):
        qg = q[q_starts[g]:q_starts[g + 1]]
        total = 0
        for i in range(qg.shape[0]):
            if qg[i] > 0:
                total += qg[i]
        pmf = _pmf_swapping(qg, np.zeros(total + 1), np.zeros(total + 1))
        lowest = total
        for j in range(a_starts[g], a_starts[g + 1]):
            lowest = min(lowest, A[j])
        tail = np.empty(total + 1)  # np.cumsum(pmf[::-1])[::-1] from the top down to lowest
        acc = pmf[total]
        tail[total] = acc
        for a in range(total - 1, lowest - 1, -1):
            acc = acc + pmf[a]
            tail[a] = acc
        for j in range(a_starts[g], a_starts[g + 1]):
            out[j] = tail[A[j]]


def tails_at(qs: list[np.ndarray], As: list[np.ndarray]) -> list[np.ndarray]:
    """For each (q, A) pair: P(sum_i q_i B_i >= a) at every a of A (0 <= a <= sum q), bitwise
    ``np.cumsum(weighted_pmf(q)[::-1])[::-1][A]``, every pair in one compiled call (a reading
    is scored against several residuals: collusion.owner_scores)."""
    q_starts = np.zeros(len(qs) + 1, np.int64)
    q_starts[1:] = np.cumsum([len(q) for q in qs])
    a_starts = np.zeros(len(As) + 1, np.int64)
    a_starts[1:] = np.cumsum([len(a) for a in As])
    q = np.concatenate(qs).astype(np.int64) if qs else np.zeros(0, np.int64)
    A = np.concatenate(As).astype(np.int64) if As else np.zeros(0, np.int64)
    out = np.empty(len(A))
    _tails_at(_ro(q), _ro(q_starts), _ro(A), _ro(a_starts), out)
    return np.split(out, a_starts[1:-1])


def umbrella_smooth(u: np.ndarray, faces: np.ndarray, steps: int, lam: float) -> np.ndarray:
    """``steps`` umbrella steps ``v += lam (mean of neighbours - v)`` of ``u`` (n, 3), a
    neighbour counted once per face the two share (an interior edge twice, as its two faces):
    one pass over the faces per step, no adjacency built. Vertices in no face stay."""
    out = np.array(u, np.float64)
    _umbrella_smooth(out, _ro(np.ascontiguousarray(faces, np.int64)), int(steps), float(lam))
    return out


@_jit
def _umbrella_smooth(v, faces, steps, lam):  # pragma: no cover - compiled
    n = v.shape[0]
    acc = np.empty((n, 3))
    count = np.zeros(n)
    for f in range(faces.shape[0]):
        for k in range(3):
            count[faces[f, k]] += 2.0
    for _ in range(steps):
        acc[:] = 0.0
        for f in range(faces.shape[0]):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            for d in range(3):
                acc[a, d] += v[b, d] + v[c, d]
                acc[b, d] += v[a, d] + v[c, d]
                acc[c, d] += v[a, d] + v[b, d]
        for i in range(n):
            if count[i] > 0:
                for d in range(3):
                    v[i, d] += lam * (acc[i, d] / count[i] - v[i, d])


@_jit
def _target_probe(x):  # pragma: no cover - compiled
    return x + 1


def target_ready() -> None:
    """Set numba's CPU target up now (its typing and lowering registries, which the first
    compiled call of a process otherwise loads: meshmark.pipeline.cli.startup), by calling one
    trivial cached kernel."""
    _target_probe(1)
