"""The default profile: keyed lattice cells in a canonical pose, each cell's surface offset along
its normal on a QIM lattice.

What it keeps from the paper: a keyed assignment of carriers to bits, many carriers voting per bit,
blind extraction with a key whose synchronisation data was measured on the original (the paper's K;
here the original's canonical pose and its table of usable cells). What it replaces, and why (each
measured in bench/paper; the paper's own two-plane relation is the ``paper`` profile):

* **Synchronisation never uses the modulated quantity.** Cells are the cubes of a keyed, randomly
  rotated and offset lattice in the canonical frame (whitened principal axes: rotation,
  translation and scale drop out; ``meshmark.core.canonical``). A point counts in its cube with a
  window that vanishes on the cube's faces (``meshmark.core.lattice``), so a point that noise or
  resampling moves across a face changes no statistic by a jump.
* **Many carriers per bit, spread over the surface.** The original's usable cells are dealt to the
  bits round robin in a keyed order (the cell table, part of the key); cropping removes some of a
  bit's cells, seldom all, and leaves the others exactly as they were.
* **A cell's statistic is a surface integral**: the offset of the cell's surface patch along the
  patch normal the original had (stored in the key): the window- and area-weighted mean of three
  quadrature points per face, projected on that fixed direction. Noise averages out;
  simplification resamples the same surface and barely moves it; weight shifting across the cell
  moves the mean within the patch's plane, which the projection does not see. Measured against
  the previous statistic (the radius where the cell's centre projects on the patch, moved along
  the radius), at the same SNR: cells >= the paper's figure 23 -> 37 of 66 at 64 bits, 19 -> 31
  at 256, 8 -> 25 at 1024; 0.5 % noise 75-84 % -> 92-97 % of 64 bits; no cell is left unwritable
  because its patch is oblique to the radius (half of dragon's were, so its bits lost cells to
  cropping), and unattacked copies read 100 % of 256 bits on every model (was 98.4-100).
  Distortion compensation (``DEFAULTS``, 0.75) then moved the owner-named counts 41 -> 45 of 66
  at 64 bits and 78 -> 87 of 132 at 256/1024 (bench/paper), at 37 -> 38, 31 -> 34, 25 -> 19
  cells.
* **Quantisation index modulation** of each cell's statistic with a keyed dither: every vertex
  moves along its cell's normal by the cell's shift times its window, the shifts found by a few
  fixed-point steps that read the cells as the detector will. The cost no longer depends on the
  host, which is what made the paper's condition (22) costly. The step is fixed per asset, from
  the target SNR, in the key.
* **Several poses are tried at extraction**, each a fixed hypothesis counted in the Bonferroni
  correction: the original's pose as stored in the key (copies cropped or decimated in place), the
  suspect's own canonical pose under the axis-sign patterns its skew leaves ambiguous (re-posed
  copies: embedding ends by restoring the original's exact pose so this reads the same), and axis
  rescalings estimated from the covariance (non-uniformly scaled copies). A key reads only the
  hypotheses that could carry its mark (``pose_hypotheses``): not a duplicate of one read, and
  filling its table as its original did (measured from the geometry before any bit is read).
  A suspect much coarser than its original is read on split faces (``meshmark.core.quadrature``).

Known limits (bench/paper): uniform noise of 1 % of the mean radius and more at the paper's SNR;
90 % simplification; a copy both cropped and re-posed or rescaled leaves no pose that the suspect
and the key alone recover.
"""

from __future__ import annotations

import base64
import functools
import json
import weakref
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from Crypto.Cipher import AES
from scipy.special import ndtri

from meshmark.core import informed, kernels
from meshmark.core.canonical import (
    CanonicalPose,
    ambiguous_sign_patterns,
    canonical_pose,
    restore_pose,
    undo_axis_scaling,
)
from meshmark.core.errors import DegenerateMeshError, MeshmarkError, MeshTooSmallError
from meshmark.core.hashing import derive_key, prf_bits, prf_uniform
from meshmark.core.keys import AssetKey
from meshmark.core.lattice import Lattice, apply_3x3, cube_areas, sample_points, unpack
from meshmark.core.mesh import Mesh
from meshmark.core.metrics import snr_db
from meshmark.core.quadrature import Refinement, levels_for, refinement
from meshmark.core.statistics import MatchScore, SoftBits, score_many

PROFILE = "robust"
VERSION = 5  # of the key's layout; keys of other versions are refused, not misread
LAYOUT_4 = 4  # the previous layout (radius statistic): still read and written, never created
DEFAULTS: dict = {
    "cells_per_bit": 4,
    "min_vertices_per_bit": 8,
    "pose_rounds": 2,
    "iterations": 3,
    "min_cell_weight": 0.25,
    # distortion-compensated QIM (Chen and Wornell): each cell goes 75 % of the way to its
    # coset, the saved energy buys a larger step at the same SNR. Measured (bench/paper harness,
    # 3 owners x noise seeds, all 3 models), owner named in how many of 66 attacked cells, for
    # 1.0 / 0.85 / 0.75 / 0.65: 41.3 / 43 / 44.3 / 46 at 64 bits, 37.7 / 41.7 / 42.7 at 256;
    # unattacked 100 % down to 0.75 (0.65 lost a bit in one run of three). Bit accuracy at 1024
    # bits falls with it (cells >= paper 25 / 22 / 19): small cells converge worst.
    # (Under layout 4's radial statistic any compensation cost unattacked bits: not used.)
    "compensation": 0.75,
    # (how a cell's vertices move: key field "move", see move_directions; opt-in, not default)
}
SOFT_SCALE = 3.0  # a cell exactly on a coset reads as a vote of +-3
MIN_GAIN = 0.15  # a cell whose own vertices barely move its statistic cannot be written cheaply
EPS_CLIP = 4.0  # largest shift of a cell, in QIM steps (a low-gain cell needs up to step / 2 gain)
RESTORE_COST = 0.5  # largest RMS move of the pose restoration, relative to the mark's
CALIBRATION_TRIALS = 10  # trial embeddings at most, to find the QIM step of the target SNR
CALIBRATION_TOLERANCE_DB = 0.05  # SNR above the target at which the search stops early
SAME_POSE = 1e-3  # in QIM steps: pose hypotheses whose coordinates differ less read the same
FLIP_KEEP = 0.95  # an axis-sign pattern is read if its cells hold this much of the best's area
FILL_GATE = 0.9  # a pose is read if it fills the key's table this much as the original did


@dataclass(frozen=True)
class RobustAnalysis:
    """Key-independent analysis: the mesh, its vertex weights and its own canonical pose."""

    mesh: Mesh
    weights: np.ndarray
    pose: CanonicalPose

    @cached_property
    def own_coordinates(self) -> np.ndarray:
        """(n, 3) the suspect in its own canonical pose: the same for every key a scan tries."""
        return self.pose.coordinates(self.mesh.vertices)

    @cached_property
    def radius(self) -> float:
        """Largest distance of a face's vertex from the centroid (bounds how far two poses differ
        where anything is read: a stray unreferenced vertex does not count)."""
        V = self.mesh.vertices[self.mesh.referenced]
        return float(np.sqrt(np.max(np.sum((V - self.pose.origin) ** 2, axis=1))))

    @cached_property
    def own_sample_area(self) -> np.ndarray:
        """Sample weights in the own pose (any axis-sign pattern of it has the same areas)."""
        return _sample_area(self.own_coordinates, _c_order(self.mesh.faces))

    @cached_property
    def own_vertex_area(self) -> np.ndarray:
        """Vertex areas in the own pose (for how a pose fills a key's table)."""
        faces = _c_order(self.mesh.faces)
        face_area = kernels.face_areas(self.own_coordinates, faces)
        return kernels.vertex_areas(faces, face_area, len(self.mesh.vertices))

    @cached_property
    def sample_scale(self) -> float:
        """Square root of the mean face area in the own pose: how coarse the surface is sampled,
        in the scale-free canonical units (what a key records of its original)."""
        return float(np.sqrt(3.0 * np.sum(self.own_sample_area) / max(len(self.mesh.faces), 1)))

    def refined(self, levels: int) -> Refinement:
        """The faces split ``levels`` times (:mod:`meshmark.core.quadrature`), made once."""
        cache = self.__dict__.setdefault("_refinements", {})
        if levels not in cache:
            cache[levels] = refinement(self.mesh.faces, len(self.mesh.vertices), levels)
        return cache[levels]

    def refined_own(self, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """The own pose's coordinates and sample weights after ``levels`` splits, made once."""
        cache = self.__dict__.setdefault("_refined_own", {})
        if levels not in cache:
            split = self.refined(levels)
            u = split.apply(self.own_coordinates)
            cache[levels] = (u, _sample_area(u, split.faces))
        return cache[levels]


def analyze(mesh: Mesh, params: dict | None = None) -> RobustAnalysis:
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    faces = np.ascontiguousarray(mesh.faces)
    area = kernels.face_areas(V, faces)
    _require_surface(mesh, area)
    w = kernels.vertex_areas(faces, area, len(V))  # vertex_weights: unreferenced vertices get 0
    return RobustAnalysis(mesh, w, canonical_pose(V, w))


def _require_surface(mesh: Mesh, face_area: np.ndarray) -> None:
    """``mesh.require_surface()``, whose SVD of the used vertices is skipped when their spread is
    plainly three-dimensional (singular values within 1e6 of each other, the test's threshold
    being 1e9: the covariance's rounding cannot reach it)."""
    if float(face_area.sum()) <= 0.0:
        raise DegenerateMeshError("every face has zero area")
    _, _, C = kernels.pose_moments(mesh.vertices, mesh.referenced.astype(np.float64))
    vals = np.linalg.eigvalsh(C)
    if not (vals[2] > 0 and vals[0] > 1e-12 * vals[2]):
        mesh.require_surface()


# --- the key -------------------------------------------------------------------------------


def key_params(analysis: RobustAnalysis, n_bits: int, params: dict | None = None) -> dict:
    """Key-free synchronisation data: the original's pose and a lattice spacing that gives about
    ``cells_per_bit`` well-filled cells per bit."""
    p = {**DEFAULTS, **(params or {})}
    used = int(np.count_nonzero(analysis.weights > 0))
    if used < n_bits * p["min_vertices_per_bit"]:
        raise MeshTooSmallError(
            f"too small for a robust mark: {used} distinct vertices cannot carry {n_bits} bits "
            f"(needs at least {n_bits * p['min_vertices_per_bit']}; try fewer --bits)"
        )
    faces = _c_order(analysis.mesh.faces)
    u, area = analysis.own_coordinates, analysis.own_sample_area
    wanted = n_bits * p["cells_per_bit"]

    @functools.cache  # the bisection usually ends on a spacing it has tried
    def well_filled(spacing: float) -> tuple[int, float]:
        _, W = _cube_areas(u, faces, area, Lattice(np.eye(3), np.zeros(3), spacing))
        reference = float(np.median(W))
        return int(np.count_nonzero(p["min_cell_weight"] * reference <= W)), reference

    total = float(np.repeat(area, 3).sum())  # summed as the samples' weights, to the last digit
    guess = float(np.sqrt(2.3 * total / wanted))  # a cubic lattice meets ~2.3 A / h^2 cubes
    lo, hi = guess / 2.0, guess * 2.0  # the count is monotone in the spacing: bisect
    for _ in range(9):
        mid = float(np.sqrt(lo * hi))
        lo, hi = (mid, hi) if well_filled(mid)[0] > wanted else (lo, mid)
    return {
        **p,
        "version": VERSION,
        **analysis.pose.to_params(),
        "spacing": lo,
        "reference_cell_area": well_filled(lo)[1],
        "sample_scale": analysis.sample_scale,  # a suspect much coarser is read on split faces
    }


def check_key(key: AssetKey) -> None:
    """Refuse a key written by a layout of this profile that this meshmark cannot read, with a
    reason a user can act on. Layout 4 keys are read and written by ``meshmark.core.layout4``."""
    if key.params.get("version") not in (VERSION, LAYOUT_4):
        raise MeshmarkError(
            f"this asset's key uses robust-profile layout {key.params.get('version', 'unknown')}, "
            f"this meshmark reads layouts {LAYOUT_4} and {VERSION}: upgrade meshmark"
        )


def _is_layout_4(key: AssetKey) -> bool:
    return key.params.get("version") == LAYOUT_4


def lattice_of(key: AssetKey) -> Lattice:
    """The keyed lattice: a PRF rotation and offset, the key's spacing."""
    g = ndtri(prf_uniform(key.secret, "robust:lattice", 9).clip(1e-12, 1 - 1e-12))
    q, r = np.linalg.qr(g.reshape(3, 3))
    q = q * np.sign(np.diag(r))
    offset = prf_uniform(key.secret, "robust:lattice-offset", 3)
    return Lattice(q, offset, float(key.params["spacing"]))


def stored_pose(key: AssetKey) -> CanonicalPose:
    return CanonicalPose.from_params(key.params)


def calibrate_key(analysis: RobustAnalysis, key: AssetKey, target_snr_db: float) -> AssetKey:
    """Complete the key on the original: its cell table, then the QIM step.

    The detector must know the step, so it cannot vary between the owners' copies; it is measured
    once, with a keyed random codeword standing in for an owner's. Displacement grows in
    proportion to the step, so a few corrections in dB converge; once bracketed, the step is
    interpolated in dB. SNR(step) jumps where a cell's nearest coset changes (up to ~0.7 dB on
    small meshes), so it settles within such a jump of the budget: measured on 16 generated
    keys, median 0.07 dB above the target, at most 0.71 (the earlier search: 0.28, 0.95). The
    trial embeddings share one plan (everything before the step enters).
    """
    key = _with(key, cell_table(analysis, key))
    plan = embedding_plan(analysis, key)
    probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
    step, lo, hi = 1e-3, None, None  # lo: largest step meeting the target; hi: smallest failing
    for _ in range(CALIBRATION_TRIALS):
        marked = embed(analysis, _with(key, {"qim_step": step}), probe, plan=plan)
        gap = snr_db(analysis.mesh.vertices, marked) - target_snr_db
        if gap >= 0 and (lo is None or step > lo[0]):
            lo = (step, gap)
        if gap < 0 and (hi is None or step < hi[0]):
            hi = (step, gap)
        if 0 <= gap < CALIBRATION_TOLERANCE_DB:
            break
        if lo is not None and hi is not None:  # bracketed: interpolate log step linearly in dB
            t = lo[1] / (lo[1] - hi[1])
            step = float(10.0 ** ((1 - t) * np.log10(lo[0]) + t * np.log10(hi[0])))
            step = min(max(step, lo[0] * 1.0005), hi[0] / 1.0005)
        else:  # displacement ~ step: 20 dB per decade
            step *= 10.0 ** ((gap - CALIBRATION_TOLERANCE_DB / 2) / 20.0)
    final = {"qim_step": lo[0] if lo is not None else step * 0.5}
    return _with(key, {**final, **informed.offsets_param(plan.S0)})  # for informed reading


def _with(key: AssetKey, extra: dict) -> AssetKey:
    return AssetKey(key.secret, key.profile, key.n_bits, {**key.params, **extra})


def cell_table(analysis: RobustAnalysis, key: AssetKey) -> dict:
    """The cells of the original that can be read and written, and the bit of each.

    Like the paper's bucket mask K, this part of the key is measured on the original. Cells are
    dealt to bits round robin in a keyed order, so every bit gets as many (a bit with none would be
    lost before any attack); a cell absent from the table is never read.
    """
    lattice = lattice_of(key)
    u = stored_pose(key).coordinates(analysis.mesh.vertices)
    faces = _c_order(analysis.mesh.faces)
    area = _sample_area(u, faces)
    ids, W = _cube_areas(u, faces, area, lattice)
    cells = _cells(key, ids, normals=np.zeros((len(ids), 3)))
    acc, samples = kernels.cell_moments(u, faces, area, cells.M, cells.offset, cells.index,
                                        cells.centres, record=True)  # fmt: skip
    cells = replace(cells, normals=np.ascontiguousarray(kernels.patch_normals(acc)))
    _, S0 = kernels.patch_offsets(acc, cells.centres, cells.normals)
    layout = kernels.vertex_cells(u, cells.M, cells.offset, cells.index)
    gain = _measured_gain(u, faces, cells, layout, samples, 1e-4 * lattice.spacing, S0)
    usable = (key.params["min_cell_weight"] * key.params["reference_cell_area"] <= W) & (
        gain >= MIN_GAIN
    )
    keep = ids[usable]
    if len(keep) < key.n_bits:
        raise MeshTooSmallError(f"the surface holds {len(keep)} usable cells for {key.n_bits} bits")
    order = np.argsort(_cell_hash(key, keep)[:, 0], kind="stable")
    bits = np.empty(len(keep), np.int64)
    bits[order] = np.arange(len(keep)) % key.n_bits
    area, fraction = _filled(u, faces, _cells(key, keep, normals=cells.normals[usable]))
    return {
        "filled_area": area,  # how the original fills its table: a pose that does not, is not read
        "filled_fraction": fraction,
        "cells": base64.b64encode(keep.astype("<i8").tobytes()).decode("ascii"),
        "cell_bits": base64.b64encode(bits.astype("<u2").tobytes()).decode("ascii"),
        "cell_normals": base64.b64encode(cells.normals[usable].astype("<f4").tobytes()).decode(
            "ascii"
        ),
    }


def cell_normals(key: AssetKey) -> np.ndarray:
    """(c, 3) the original's patch normal of each table cell (float32 in the key)."""
    raw = np.frombuffer(base64.b64decode(key.params["cell_normals"]), "<f4")
    return raw.reshape(-1, 3).astype(np.float64)


def _table(key: AssetKey) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted cell ids (c,), their bits (c,) and their keyed QIM dithers in [0, 1) (c,)."""
    ids = np.frombuffer(base64.b64decode(key.params["cells"]), "<i8")
    bits = np.frombuffer(base64.b64decode(key.params["cell_bits"]), "<u2").astype(np.int64)
    h = _cell_hash(key, ids)
    return ids, bits, (h[:, 1] >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _cell_hash(key: AssetKey, ids: np.ndarray) -> np.ndarray:
    """(c, 2) uint64: AES-256 of cell coordinates under a sub-key of the secret."""
    cipher = AES.new(derive_key(key.secret, "robust:cells"), AES.MODE_ECB)
    block = np.zeros((len(ids), 4), "<i4")
    block[:, :3] = unpack(np.asarray(ids, np.int64))
    return np.frombuffer(cipher.encrypt(block.tobytes()), "<u8").reshape(-1, 2)


# --- layout and statistics ------------------------------------------------------------------


@dataclass(frozen=True)
class _Cells:
    """A table of cells of the keyed lattice, as the fused loops read it: the map from canonical
    to lattice coordinates (``u @ M + offset``), the table's index, the cells' centres and the
    normals their statistic is read along."""

    M: np.ndarray
    offset: np.ndarray
    index: kernels.CellIndex
    centres: np.ndarray
    normals: np.ndarray

    def flipped(self, signs: np.ndarray) -> _Cells:
        """The same cells as read from coordinates ``u`` when the pose is ``u * signs``: every
        value the loops compute is the same up to its sign, so the reading is bitwise equal to
        reading a flipped copy (which a scan would otherwise make per pattern and key)."""
        return replace(
            self,
            M=np.ascontiguousarray(signs[:, None] * self.M),
            centres=np.ascontiguousarray(self.centres * signs),
            normals=np.ascontiguousarray(self.normals * signs),
        )


def _cells(key: AssetKey, table: np.ndarray, normals: np.ndarray | None = None) -> _Cells:
    """The key's table (normals from the key unless given: the cell table measures them)."""
    lattice = lattice_of(key)
    return _Cells(
        np.ascontiguousarray(lattice.rotation.T / lattice.spacing),  # as Lattice.cubes
        np.ascontiguousarray(lattice.offset, np.float64),
        kernels.cell_index(table),
        np.ascontiguousarray(cell_centres(key, table, lattice)),
        np.ascontiguousarray(cell_normals(key) if normals is None else normals, np.float64),
    )


def _c_order(faces: np.ndarray) -> np.ndarray:
    """``faces`` in C order, which the loops read (meshes loaded through pymeshlab come in
    Fortran order: measured, one copy per loop call cost 0.4 s of the 500k embedding)."""
    return np.ascontiguousarray(faces)


def _sample_area(u: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) the area weight of each of a face's three samples (a third of the face's area)."""
    return kernels.face_areas(u, faces) / 3.0


def _cube_areas(u, faces, area, lattice: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """``lattice.cube_areas`` of the samples of ``u``: one fused pass when the cubes met fit a
    dense grid, the sorting path otherwise."""
    M = np.ascontiguousarray(lattice.rotation.T / lattice.spacing)  # as Lattice.cubes
    got = kernels.cube_areas(u, faces, area, M, np.asarray(lattice.offset, np.float64))
    if got is None:
        got = cube_areas(sample_points(u, faces), np.repeat(area, 3), lattice)
    return got


def _statistics(u, faces, area, cells: _Cells, record: bool = False):
    """Per-cell windowed surface area W (c,) and offset S (c,) of canonical vertices ``u``; with
    ``record``, also the samples' layout (cell and weight of every sample that counts), for
    :func:`_measured_gain` to read other vertices with.

    S is the offset of the cell's surface patch along the patch normal the original had (in the
    key): the window- and area-weighted mean of the samples, projected on that fixed direction.
    Weight that noise, resampling or the mark shifts across the cell moves the mean point within
    the patch's plane, which the projection does not see (to first order); and a move of the
    patch along its normal, the cheapest a mark can make, moves S one for one whatever the
    patch's orientation (a radius read along a patch that is oblique to it moves by cos^2 of the
    angle: half the cells of dragon.ply were too oblique to write).
    """
    acc, samples = kernels.cell_moments(u, faces, area, cells.M, cells.offset, cells.index,
                                        cells.centres, record, second=False)  # fmt: skip
    W, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
    return (W, S, samples) if record else (W, S)


def cell_centres(key: AssetKey, table: np.ndarray, lattice: Lattice | None = None) -> np.ndarray:
    """(c, 3) canonical coordinates of the centres of the table's cells (``lattice``: the key's,
    if the caller has it)."""
    lattice = lattice_of(key) if lattice is None else lattice
    x = unpack(table).astype(np.float64) + 0.5 - lattice.offset
    return apply_3x3(x * lattice.spacing, lattice.rotation)


def _measured_gain(
    u0, faces, cells: _Cells, layout, samples, delta: float, S0, out=None, directions=None
):
    """d S_j / d eps_j, measured by shifting every cell out by ``delta`` at once (cells barely
    interact: windows vanish where they meet), read as the detector reads. ``layout``: the
    vertices' cells and windows in ``u0``; ``samples``: the samples' (:func:`_statistics`);
    ``out``: a buffer for the shifted vertices; ``directions``: the cells' move directions
    (default: their normals)."""
    directions = cells.normals if directions is None else directions
    u = kernels.normal_move(u0, np.full(len(S0), float(delta)), *layout, directions, out=out)
    acc = kernels.cell_moments_at(u, faces, samples, cells.centres, second=False)
    _, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
    return (S - S0) / delta


# --- embedding -------------------------------------------------------------------------------

WORLD_NORMAL = "world-normal"  # key field "move": how a cell's vertices are moved


def move_directions(key: AssetKey, normals: np.ndarray, pose: CanonicalPose) -> np.ndarray:
    """(c, 3) canonical direction each cell's vertices move along, scaled so that a unit shift
    moves the cell's offset (read along ``normals``) by one.

    Default (no ``move`` field): the canonical normal itself. With ``"move": "world-normal"``
    in the key's params (opt-in, ``create_key(..., params={"move": "world-normal"})``): the
    direction that buys the offset at the least world-space energy, ``g = F F^T n / n^T F F^T n``
    (``F`` the pose's frame: a canonical move ``du`` costs ``|F^-1 du|^2``), which is the
    world surface normal mapped into the canonical frame. The canonical frame is whitened, so on
    an elongated model a canonical normal is oblique in the world: the move along it pays for a
    tangential part that moves no surface (horse.ply's axes are 1 : 0.54 : 0.32). The reader is
    unchanged (it reads the offset along ``normals``); at the same SNR the step grows.
    Not the default: measured (bench/robustness/RESULTS.md, bench/paper) it buys 1-2 points of
    bit accuracy under noise and smoothing, but a marked copy's vertices slide further within
    the cells (in the canonical frame), so it fills the key's table less (horse.ply, 1024 bits:
    0.26 of the box against the original's 0.274, canonical move 0.269) and two cropped and
    noisy copies fell below the pose gate (``FILL_GATE``) and read nothing.
    """
    if key.params.get("move") != WORLD_NORMAL:
        return normals
    G = pose.frame @ pose.frame.T
    g = normals @ G  # G symmetric
    return np.ascontiguousarray(g / np.sum(g * normals, axis=1, keepdims=True))


@dataclass(frozen=True)
class EmbeddingPlan:
    """What every owner's copy of an asset shares before its bits and the QIM step enter: the
    original in the key's pose, its samples' weights, its cells' layout and statistics. Depends
    on the original and the key's cell table only (not on the step), so a caller marking many
    copies, or calibrating the step, computes it once."""

    faces: np.ndarray  # C order
    cells: _Cells
    table_bits: np.ndarray
    dither: np.ndarray
    area: np.ndarray
    u0: np.ndarray
    layout: tuple[np.ndarray, np.ndarray]
    samples: kernels.SampleLayout
    S0: np.ndarray


def embedding_plan(analysis: RobustAnalysis, key: AssetKey) -> EmbeddingPlan:
    """The plan of ``analysis`` under ``key``: the last one computed for this analysis object and
    these key fields if it is still alive (one per live analysis; marking another owner's copy,
    or the copy after the key's calibration, costs no second plan), else a new one."""
    check_key(key)
    fields = (key.secret, *(json.dumps(key.params[k]) for k in _PLAN_FIELDS))
    hit = _PLANS.get(id(analysis))
    if hit is not None and hit[0]() is analysis and hit[1] == fields:
        return hit[2]
    plan = _new_plan(analysis, key)
    if hit is None or hit[0]() is not analysis:
        weakref.finalize(analysis, _PLANS.pop, id(analysis), None)
    _PLANS[id(analysis)] = (weakref.ref(analysis), fields, plan)
    return plan


# what a plan depends on
_PLAN_FIELDS = ("cells", "cell_bits", "cell_normals", "spacing", "origin", "frame")
_PLANS: dict[int, tuple] = {}  # id(analysis) -> (weak reference, key fields, plan)


def _new_plan(analysis: RobustAnalysis, key: AssetKey) -> EmbeddingPlan:
    table, table_bits, dither = _table(key)
    cells = _cells(key, table)
    faces = _c_order(analysis.mesh.faces)
    u0 = stored_pose(key).coordinates(analysis.mesh.vertices)
    area = _sample_area(u0, faces)
    layout = kernels.vertex_cells(u0, cells.M, cells.offset, cells.index)
    _, S0, samples = _statistics(u0, faces, area, cells, record=True)
    plan = EmbeddingPlan(faces, cells, table_bits, dither, area, u0, layout, samples, S0)
    for a in (faces, area, u0, *layout, samples.sample, samples.cell, samples.weight, S0):
        a.setflags(write=False)  # shared by every embedding of the asset
    return plan


def embed(
    analysis: RobustAnalysis,
    key: AssetKey,
    bits: np.ndarray,
    strength=None,
    plan: EmbeddingPlan | None = None,
) -> np.ndarray:
    """Marked vertices (n, 3); the QIM step comes from the key (``strength`` is ignored).

    Every vertex moves along its cell's normal by the cell's shift times its window; the shifts
    put each cell's offset on its bit's coset of the lattice
    ``step (Z + dither)`` (bit 1: shifted by half a step), by a few fixed-point steps: cells barely
    interact, since windows vanish where they meet. Each round ends by restoring the original's
    exact canonical pose, so that re-posed copies read in their own pose see what in-place copies
    see. ``plan``: :func:`embedding_plan` of this analysis and key, if the caller has it.
    """
    check_key(key)
    if _is_layout_4(key):  # an asset registered before layout 5 keeps marking as it did
        from meshmark.core import layout4

        return layout4.embed(analysis, key, bits)
    if plan is None:
        plan = embedding_plan(analysis, key)
    pose = stored_pose(key)
    step = float(key.params["qim_step"])
    faces, cells, area = plan.faces, plan.cells, plan.area
    w = analysis.weights
    V = analysis.mesh.vertices
    offset = (plan.dither + np.where(np.asarray(bits, bool)[plan.table_bits], 0.5, 0.0)) * step
    target = None
    inverse = np.ascontiguousarray(np.linalg.inv(pose.frame))
    buffer = np.empty_like(plan.u0)  # the moved vertices, rewritten by every move
    # the marked and the restored copy of every round (a round's input is read before they are
    # rewritten; the last round's are returned): fresh arrays cost their page faults
    world = (np.empty_like(plan.u0), np.empty_like(plan.u0))
    move = move_directions(key, cells.normals, pose)
    for round_ in range(int(key.params["pose_rounds"])):
        gain = None
        if round_ == 0:  # the original in the stored pose: the plan has it
            u0, layout, samples, S = plan.u0, plan.layout, plan.samples, plan.S0
        else:  # statistics and gain in one pass (what _measured_gain would measure)
            u0 = pose.coordinates(V)
            layout = kernels.vertex_cells(u0, cells.M, cells.offset, cells.index)
            shifted = kernels.normal_move(u0, np.full(len(cells.centres), step), *layout,
                                          move, out=buffer)  # fmt: skip
            acc, moved = kernels.cell_moments_pair(u0, shifted, faces, area, cells.M, cells.offset,
                                                   cells.index, cells.centres)  # fmt: skip
            _, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
            gain = (kernels.patch_offsets(moved, cells.centres, cells.normals)[1] - S) / step
        if target is None:  # fixed once, so rounds cannot flip-flop
            nearest = offset + np.round((S - offset) / step) * step
            # distortion compensation (Chen and Wornell): go only part of the way to the coset
            target = S + float(key.params.get("compensation", 1.0)) * (nearest - S)
        if gain is None:
            gain = _measured_gain(
                u0, faces, cells, layout, samples, step, S, out=buffer, directions=move
            )
        movable = gain > 0.5 * MIN_GAIN
        eps = np.zeros(len(S))
        u = u0
        for i in range(int(key.params["iterations"])):
            # read as the detector will: windows where the samples are now (a window moves by
            # several QIM steps' worth of weight when its samples move by one step); the first
            # reading is of u0, whose statistics S already are
            if i > 0:
                _, S = _statistics(u, faces, area, cells)
            change = np.where(movable, (target - S) / np.where(movable, gain, 1.0), 0.0)
            eps = np.clip(eps + change, -EPS_CLIP * step, EPS_CLIP * step)
            u = kernels.normal_move(u0, eps, *layout, move, out=buffer)  # S read it
        marked = kernels.affine(u, np.zeros(3), inverse, pose.origin, out=world[0])
        restored = restore_pose(marked, w, pose, out=world[1])
        # restoring turns and stretches the whole model: worth it only while that costs little
        # beside the mark (a model whose principal variances nearly tie turns far for a tiny
        # change of its covariance: measured 6 dB of SNR lost on dragon.ply for one codeword)
        mark_rms = kernels.rms_diff(marked, analysis.mesh.vertices)
        V = restored if kernels.rms_diff(restored, marked) <= RESTORE_COST * mark_rms else marked
    return V


# --- extraction ------------------------------------------------------------------------------


def pose_hypotheses(analysis: RobustAnalysis, key: AssetKey, reader: _Reader | None = None):
    """The suspect's pose hypotheses worth reading under ``key``, most likely first (a leak
    usually keeps the delivered coordinates), each as (name, u, area, signs): read the canonical
    coordinates ``u * signs`` (``signs`` None: ``u``; :func:`read_pose` reads an axis-sign
    pattern of the own pose without copying it), with ``area`` their samples' weights.
    Coordinates are computed only for the hypotheses considered.

    The hypotheses are fixed by the suspect alone (:func:`pose_count` counts them all for the
    correction, so skipping some only raises the least probability); three kinds are not read,
    which changes no score that could name an owner:

    * a hypothesis within ``SAME_POSE`` QIM steps of one already considered, at every vertex (the
      unmarked original in its own pose is also "in place" and "rescaled" by factors of 1): it
      would read the same votes. Each hypothesis is an affine map of the suspect's centred
      vertices, so the bound |du| <= |dA| max|v - c| + |dt| decides without a pass;
    * an axis-sign pattern of the own pose whose windowed area in the key's cells is below
      ``FLIP_KEEP`` of the best pattern's (with ``reader``, for a layout-5 key): in the right
      pattern the surface lies in the cells the original filled, in a wrong one only where a
      flipped surface happens to cross them. Measured on re-posed copies of blob(5), bunny,
      horse and dragon under noise, simplification and cropping (64 bits): wherever the own pose
      named the owner, its pattern had the largest area, 12-50 % above the next;
    * a hypothesis that fills the key's table less than ``FILL_GATE`` as well as the original did
      by both of :func:`_filled`'s measures (for a key that recorded them): a cropped copy keeps
      the fraction, a copy in a larger scene the area; every copy bench/paper names fills >= 0.967
      of the original, a blob fills other blobs' real keys at most 0.94.
    """
    V = analysis.mesh.vertices
    original = stored_pose(key)
    own = analysis.pose
    tolerance = SAME_POSE * float(key.params["qim_step"])
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def fresh(A: np.ndarray, t: np.ndarray) -> bool:  # u = (v - own.origin) @ A + t
        for A_seen, t_seen in seen:
            bound = np.linalg.norm(A - A_seen) * analysis.radius + np.linalg.norm(t - t_seen)
            if bound <= tolerance:
                return False
        seen.append((A, t))
        return True

    faces = _c_order(analysis.mesh.faces)
    record = _fill_record(key) if reader is not None and reader.cells is not None else None

    def fills(u: np.ndarray, signs=None, weights=None, face_area=None) -> bool:
        if record is None:
            return True
        if weights is None and face_area is not None:
            weights = kernels.vertex_areas(faces, face_area, len(u))
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        area, fraction = _filled(u, faces, cells, weights)
        return area >= FILL_GATE * record[0] or fraction >= FILL_GATE * record[1]

    F = original.frame.T
    if fresh(F, (own.origin - original.origin) @ F):
        u = original.coordinates(V)
        face_area = kernels.face_areas(u, faces)
        if fills(u, face_area=face_area):
            yield "in-place", u, face_area / 3.0, None
    flips = ambiguous_sign_patterns(own)
    if reader is not None and reader.cells is not None and len(flips) > 1:
        u = analysis.own_coordinates
        filled = [_filled(u, faces, reader.cells.flipped(s), analysis.weights)[0] for s in flips]
        order = np.argsort(filled)[::-1]
        flips = [flips[i] for i in order if filled[i] >= FLIP_KEEP * filled[order[0]]]
    for signs in flips:
        if fresh(own.frame.T * signs, np.zeros(3)) and fills(
            analysis.own_coordinates, signs, analysis.own_vertex_area
        ):
            name = "own" + "".join("+" if s > 0 else "-" for s in signs)
            yield name, analysis.own_coordinates, analysis.own_sample_area, signs
    rescaled = undo_axis_scaling(analysis.mesh, original, own=own)
    if rescaled is not None:
        factors, rescaled_pose = rescaled
        A = factors[:, None] * F
        for name, pose in (("rescaled", rescaled_pose), ("rescaled-origin", original)):
            if fresh(A, (own.origin * factors - pose.origin) @ F):
                u = pose.coordinates(V * factors)
                face_area = kernels.face_areas(u, faces)
                if fills(u, face_area=face_area):
                    yield name, u, face_area / 3.0, None


def _fill_record(key: AssetKey) -> tuple[float, float] | None:
    """How the original filled the key's table (area, fraction; see :func:`_filled`), if the
    key recorded it (for keys issued before, no hypothesis is skipped for its filling; the
    duplicate and axis-sign rules apply to every layout-5 key)."""
    if "filled_area" not in key.params:
        return None
    return float(key.params["filled_area"]), float(key.params["filled_fraction"])


def _filled(u: np.ndarray, faces: np.ndarray, cells: _Cells, weights=None) -> tuple[float, float]:
    """How a pose fills the table (a vertex pass, not a read): the canonical area of the
    vertices in the table's cells, each weighed by its window, and that area as a fraction of
    the vertices' in the box the table spans. ``weights``: the vertices' canonical areas if
    known."""
    if weights is None:
        weights = kernels.vertex_areas(faces, kernels.face_areas(u, faces), len(u))
    windowed, in_box = kernels.filled(u, weights, cells.M, cells.offset, cells.index)
    return windowed, (windowed / in_box if in_box > 0 else 0.0)


def pose_count(analysis: RobustAnalysis) -> int:
    """How many pose hypotheses :func:`pose_hypotheses` may yield for this suspect."""
    return 1 + len(ambiguous_sign_patterns(analysis.pose)) + 2


@dataclass(frozen=True)
class _Reader:
    """What reading any pose under one key needs: the table's bits, dithers and cells (decoded,
    hashed and indexed once per key, not once per pose)."""

    table_bits: np.ndarray
    dither: np.ndarray
    cells: _Cells | None  # None for a layout-4 key, read by meshmark.core.layout4
    offsets: np.ndarray | None = None  # the original's cell offsets (meshmark.core.informed)


def _reader(key: AssetKey) -> _Reader:
    table, table_bits, dither = _table(key)
    if _is_layout_4(key):
        return _Reader(table_bits, dither, None)
    return _Reader(table_bits, dither, _cells(key, table), informed.original_offsets(key.params))


def read_pose(
    u: np.ndarray,
    faces: np.ndarray,
    key: AssetKey,
    reader: _Reader | None = None,
    area: np.ndarray | None = None,
    signs: np.ndarray | None = None,
) -> SoftBits:
    """Per-bit soft values under one pose: each cell's coset vote (+-3 on a coset centre),
    weighted by how much of its surface is there, summed over the bit's cells. ``area``: the
    samples' weights of ``u``, if the caller has them; ``signs``: read the pose ``u * signs``
    (the same values, without the copy)."""
    reader = _reader(key) if reader is None else reader
    table_bits, dither = reader.table_bits, reader.dither
    u, faces = np.ascontiguousarray(u, np.float64), _c_order(faces)
    if reader.cells is None:
        from meshmark.core import layout4

        W, S = layout4.cell_statistics(u if signs is None else u * signs, faces, key)
    else:
        area = _sample_area(u, faces) if area is None else area
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        W, S = _statistics(u, faces, area, cells)
        if reader.offsets is not None:  # the key knows the original: informed reading
            return informed.soft_bits(S, W, reader.offsets, dither, table_bits, key.params,
                                      key.n_bits)  # fmt: skip
    phase = S / float(key.params["qim_step"]) - dither
    vote = -SOFT_SCALE * np.cos(2.0 * np.pi * phase)  # bit 0 at phase 0, bit 1 at phase 1/2
    reference = float(key.params["reference_cell_area"])
    reliability = np.clip(W / reference, 0.0, 1.0)
    reliability[reference * key.params["min_cell_weight"] > W] = 0.0
    n = key.n_bits
    num = np.bincount(table_bits, reliability * vote, n)
    den = np.sqrt(np.bincount(table_bits, reliability**2, n))
    count = np.bincount(table_bits, (reliability > 0).astype(np.float64), n).astype(np.int64)
    present = den > 0
    z = np.where(present, num / np.where(present, den, 1.0), 0.0)
    return SoftBits(z=z, erased=~present, carriers=count)


def _refinement_levels(analysis: RobustAnalysis, key: AssetKey, area=None) -> int:
    """Splits that bring the suspect's faces near its original's size, measured in the pose
    whose sample weights are ``area`` (default: the own pose); 0 for a key that did not record
    that size (layout 4 and the first layout-5 keys read as they always did)."""
    n_faces = len(analysis.mesh.faces)
    scale = (analysis.sample_scale if area is None
             else float(np.sqrt(3.0 * np.sum(area) / max(n_faces, 1))))  # fmt: skip
    return levels_for(scale, float(key.params.get("sample_scale", 0.0)), n_faces)


def _samples(analysis: RobustAnalysis, key: AssetKey, u, faces, area):
    """(coordinates, faces, sample weights or None) to read a pose hypothesis with: split
    faces for a suspect much coarser, in this pose, than the key's original (``area``: the
    hypothesis's sample weights, as :func:`pose_hypotheses` yields them)."""
    levels = _refinement_levels(analysis, key, area)
    if levels == 0:
        return u, faces, area
    if u is analysis.own_coordinates:
        own, own_area = analysis.refined_own(levels)
        return own, analysis.refined(levels).faces, own_area
    split = analysis.refined(levels)
    return split.apply(u), split.faces, None


def extract_all(analysis: RobustAnalysis, key: AssetKey) -> list[tuple[str, SoftBits]]:
    """Soft bits under every pose hypothesis :func:`pose_hypotheses` keeps (none if no pose
    fills the key's table)."""
    check_key(key)
    faces = _c_order(analysis.mesh.faces)
    reader = _reader(key)
    out = []
    for name, u, area, signs in pose_hypotheses(analysis, key, reader):
        u, split_faces, area = _samples(analysis, key, u, faces, area)
        out.append((name, read_pose(u, split_faces, key, reader, area, signs)))
    return out


def _nothing_read(n_bits: int) -> SoftBits:
    """Every bit erased: what a suspect that fills no pose of the key's table gives."""
    return SoftBits(np.zeros(n_bits), np.ones(n_bits, bool), np.zeros(n_bits, np.int64))


def extract(analysis: RobustAnalysis, key: AssetKey) -> SoftBits:
    """Blind read-out under the most confident pose (mean |z|: a reading off the lattice
    scatters, an aligned one sits near the coset centres); every bit erased if no pose fills
    the key's table."""
    readings = extract_all(analysis, key)
    if not readings:
        return _nothing_read(key.n_bits)
    return max(readings, key=lambda item: np.mean(np.abs(item[1].z)))[1]


def detect(
    analysis: RobustAnalysis,
    key: AssetKey,
    codewords: dict[str, np.ndarray],
    n_candidates: int,
    stop_below: float | None = None,
) -> dict[str, MatchScore]:
    """Best score of each owner over the pose hypotheses, Bonferroni-corrected for all
    ``pose_count`` of them whether tried or not; with ``stop_below``, the poses after the first
    whose best owner reaches that probability are not tried (the bound stays valid: it already
    counts them)."""
    check_key(key)
    faces = _c_order(analysis.mesh.faces)
    tries = n_candidates * pose_count(analysis)
    reader = _reader(key)
    owners = list(codewords)
    expected = np.array([codewords[o] for o in owners], bool).reshape(len(owners), key.n_bits)
    best: dict[str, MatchScore] = {}
    for _, u, area, signs in pose_hypotheses(analysis, key, reader):
        u, split_faces, area = _samples(analysis, key, u, faces, area)
        soft = read_pose(u, split_faces, key, reader, area, signs)
        for owner, s in zip(owners, score_many(soft, expected, tries), strict=True):
            if owner not in best or s.log10_false_alarm < best[owner].log10_false_alarm:
                best[owner] = s
        if (
            stop_below is not None
            and best
            and min(s.false_alarm_probability for s in best.values()) <= stop_below
        ):
            break
    if not best and owners:  # no pose fills the key's table: nothing of the mark to compare
        best = dict(zip(owners, score_many(_nothing_read(key.n_bits), expected, tries),
                        strict=True))  # fmt: skip
    return best
