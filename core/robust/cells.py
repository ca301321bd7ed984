"""The keyed lattice and its cells: a key's cell table as the fused loops read it, each cell's
statistic, and how a pose fills the table.

Cells are the cubes of a keyed, randomly rotated and offset lattice in the canonical frame; a
point counts in its cube with a window that vanishes on the cube's faces
(:mod:`meshmark.core.lattice`). A cell's statistic is the offset of its surface patch along the
patch normal the original had (docs/DESIGN.md, "A cell's statistic").
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, replace

import numpy as np
from Crypto.Cipher import AES

from meshmark.core import kernels
from meshmark.core.hashing import derive_key, prf_uniform
from meshmark.core.keys import AssetKey
from meshmark.core.lattice import Lattice, apply_3x3, cube_areas, sample_points, unpack
from meshmark.core.robust import informed

MIN_GAIN = 0.15  # a cell whose own vertices barely move its statistic cannot be written cheaply


def lattice_of(key: AssetKey) -> Lattice:
    """The keyed lattice: a PRF rotation and offset, the key's spacing."""
    from scipy.special import ndtri  # here: importing scipy.special costs every command

    g = ndtri(prf_uniform(key.secret, "robust:lattice", 9).clip(1e-12, 1 - 1e-12))
    q, r = np.linalg.qr(g.reshape(3, 3))
    q = q * np.sign(np.diag(r))
    offset = prf_uniform(key.secret, "robust:lattice-offset", 3)
    return Lattice(q, offset, float(key.params["spacing"]))


@dataclass(frozen=True)
class Cells:
    """A table of cells of the keyed lattice, as the fused loops read it: the map from canonical
    to lattice coordinates (``u @ M + offset``), the table's index, the cells' centres and the
    normals their statistic is read along."""

    M: np.ndarray
    offset: np.ndarray
    index: kernels.CellIndex
    centres: np.ndarray
    normals: np.ndarray

    def flipped(self, signs: np.ndarray) -> Cells:
        """The same cells as read from coordinates ``u`` when the pose is ``u * signs``: every
        value the loops compute is the same up to its sign, so the reading is bitwise equal to
        reading a flipped copy (which a scan would otherwise make per pattern and key)."""
        return replace(
            self,
            M=np.ascontiguousarray(signs[:, None] * self.M),
            centres=np.ascontiguousarray(self.centres * signs),
            normals=np.ascontiguousarray(self.normals * signs),
        )


def cells_of(key: AssetKey, table: np.ndarray, normals: np.ndarray | None = None) -> Cells:
    """The cells ``table`` (sorted packed ids) of the key's lattice (normals from the key unless
    given: the cell table measures them)."""
    lattice = lattice_of(key)
    return Cells(
        np.ascontiguousarray(lattice.rotation.T / lattice.spacing),  # as Lattice.cubes
        np.ascontiguousarray(lattice.offset, np.float64),
        kernels.cell_index(table),
        np.ascontiguousarray(cell_centres(key, table, lattice)),
        np.ascontiguousarray(cell_normals(key) if normals is None else normals, np.float64),
    )


def cell_centres(key: AssetKey, table: np.ndarray, lattice: Lattice | None = None) -> np.ndarray:
    """(c, 3) canonical coordinates of the centres of the table's cells (``lattice``: the key's,
    if the caller has it)."""
    lattice = lattice_of(key) if lattice is None else lattice
    x = unpack(table).astype(np.float64) + 0.5 - lattice.offset
    return apply_3x3(x * lattice.spacing, lattice.rotation)


def cell_normals(key: AssetKey) -> np.ndarray:
    """(c, 3) the original's patch normal of each table cell (float32 in the key)."""
    raw = np.frombuffer(base64.b64decode(key.params["cell_normals"]), "<f4")
    return raw.reshape(-1, 3).astype(np.float64)


def cell_hash(key: AssetKey, ids: np.ndarray) -> np.ndarray:
    """(c, 2) uint64: AES-256 of cell coordinates under a sub-key of the secret."""
    cipher = AES.new(derive_key(key.secret, "robust:cells"), AES.MODE_ECB)
    block = np.zeros((len(ids), 4), "<i4")
    block[:, :3] = unpack(np.asarray(ids, np.int64))
    return np.frombuffer(cipher.encrypt(block.tobytes()), "<u8").reshape(-1, 2)


@dataclass(frozen=True)
class Table:
    """A key's cell table, decoded: sorted cell ids (c,), the bit of each (c,) and its keyed QIM
    dither in [0, 1) (c,)."""

    ids: np.ndarray
    bits: np.ndarray
    dither: np.ndarray


def table_of(key: AssetKey) -> Table:
    """The key's cell table (the cells, their bits and their dithers)."""
    ids = np.frombuffer(base64.b64decode(key.params["cells"]), "<i8")
    bits = np.frombuffer(base64.b64decode(key.params["cell_bits"]), "<u2").astype(np.int64)
    h = cell_hash(key, ids)
    return Table(ids, bits, (h[:, 1] >> np.uint64(11)).astype(np.float64) / float(1 << 53))


@dataclass(frozen=True)
class Reader:
    """What reading any pose under one key needs: the table's bits, dithers and cells (decoded,
    hashed and indexed once per key, not once per pose)."""

    table_bits: np.ndarray
    dither: np.ndarray
    cells: Cells
    offsets: np.ndarray | None = None  # the original's cell offsets (meshmark.core.robust.informed)


def reader_of(key: AssetKey) -> Reader:
    """The key's :class:`Reader`."""
    table = table_of(key)
    offsets = informed.original_offsets(key.params)  # None: a key of schema 1 or 2 reads blind
    return Reader(table.bits, table.dither, cells_of(key, table.ids), offsets)


def lattice_cube_areas(
    u: np.ndarray, faces: np.ndarray, area: np.ndarray, lattice: Lattice
) -> tuple[np.ndarray, np.ndarray]:
    """``lattice.cube_areas`` of the samples of ``u``: one fused pass when the cubes met fit a
    dense grid, the sorting path otherwise."""
    M = np.ascontiguousarray(lattice.rotation.T / lattice.spacing)  # as Lattice.cubes
    got = kernels.cube_areas(u, faces, area, M, np.asarray(lattice.offset, np.float64))
    if got is None:
        got = cube_areas(sample_points(u, faces), np.repeat(area, 3), lattice)
    return got


def statistics(
    u: np.ndarray, faces: np.ndarray, area: np.ndarray, cells: Cells
) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell windowed surface area W (c,) and offset S (c,) of canonical vertices ``u``.

    S is the offset of the cell's surface patch along the patch normal the original had (in the
    key): the window- and area-weighted mean of the samples, projected on that fixed direction.
    Weight that noise, resampling or the mark shifts across the cell moves the mean point within
    the patch's plane, which the projection does not see (to first order); and a move of the
    patch along its normal, the cheapest a mark can make, moves S one for one whatever the
    patch's orientation.
    """
    acc, _ = kernels.cell_moments(u, faces, area, cells.M, cells.offset, cells.index,
                                  cells.centres, False, second=False)  # fmt: skip
    return kernels.patch_offsets(acc, cells.centres, cells.normals)


def recorded_statistics(
    u: np.ndarray, faces: np.ndarray, area: np.ndarray, cells: Cells
) -> tuple[np.ndarray, np.ndarray, kernels.SampleLayout]:
    """:func:`statistics` and the samples' layout (cell and weight of every sample that counts),
    for :func:`measured_gain` to read other vertices with."""
    acc, samples = kernels.cell_moments(u, faces, area, cells.M, cells.offset, cells.index,
                                        cells.centres, True, second=False)  # fmt: skip
    assert samples is not None  # recorded
    W, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
    return W, S, samples


def measured_gain(
    u0: np.ndarray,
    faces: np.ndarray,
    cells: Cells,
    layout: tuple[np.ndarray, np.ndarray],
    samples: kernels.SampleLayout,
    delta: float,
    S0: np.ndarray,
    out: np.ndarray | None = None,
    directions: np.ndarray | None = None,
) -> np.ndarray:
    """d S_j / d eps_j, measured by shifting every cell out by ``delta`` at once (cells barely
    interact: windows vanish where they meet), read as the detector reads. ``layout``: the
    vertices' cells and windows in ``u0`` (or another layout's amplitudes); ``samples``: the
    samples' (:func:`recorded_statistics`); ``out``: a buffer for the shifted vertices;
    ``directions``: each cell's direction of move (the cells' normals unless given)."""
    directions = cells.normals if directions is None else directions
    u = kernels.normal_move(u0, np.full(len(S0), float(delta)), *layout, directions, out=out)
    acc = kernels.cell_moments_at(u, faces, samples, cells.centres, second=False)
    _, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
    return (S - S0) / delta


def filled(
    u: np.ndarray, faces: np.ndarray, cells: Cells, weights: np.ndarray | None = None
) -> tuple[float, float]:
    """How a pose fills the table (a vertex pass, not a read): the canonical area of the
    vertices in the table's cells, each weighed by its window, and that area as a fraction of
    the vertices' in the box the table spans. ``weights``: the vertices' canonical areas if
    known."""
    if weights is None:
        weights = kernels.vertex_areas(faces, kernels.face_areas(u, faces), len(u))
    windowed, in_box = kernels.filled(u, weights, cells.M, cells.offset, cells.index)
    return windowed, (windowed / in_box if in_box > 0 else 0.0)


def filled_twice(
    u: np.ndarray, faces: np.ndarray, cells: Cells, weights: np.ndarray, other: np.ndarray
) -> tuple[tuple[float, float], tuple[float, float]]:
    """:func:`filled` under vertex weights ``weights`` and under ``other``, in one vertex pass
    (bitwise the two :func:`filled` calls)."""
    pairs = kernels.filled_twice(u, weights, other, cells.M, cells.offset, cells.index)
    return tuple(  # type: ignore[return-value]
        (windowed, (windowed / in_box if in_box > 0 else 0.0)) for windowed, in_box in pairs
    )
