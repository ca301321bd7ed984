"""The robust profile's key: its parameters, the synchronisation data computed from the original
(the pose, the lattice spacing, the cell table), and the one reader of its params.

Every function of the profile reads a key through :func:`read_key`, which refuses a layout this
meshmark cannot read and upgrades the keys issued before the params carried a schema number, so
that nothing else tests which fields a key has.

Key generations (``params["schema"]``; docs/DESIGN.md, "Key schema"):

* schema 1, no ``schema`` field: every layout-5 key issued before it. ``compensation``,
  ``sample_scale``, ``filled_area`` and ``filled_fraction`` may be absent; absent, they read as
  such keys always did: no distortion compensation (1.0), no split faces for coarse suspects
  (``sample_scale`` 0), no pose skipped for how it fills the table (no fill record, None).
* schema 2: every field present but ``cell_offsets``.
* schema 3: ``cell_offsets`` (the original's offset in every table cell, float32, for informed
  reading: :mod:`meshmark.core.robust.informed`). Absent (schemas 1 and 2, None after the
  upgrade), the key reads blind, as such keys always did.
* schema 4: schema 3's fields and ``displacement`` (:mod:`meshmark.core.robust.layout`), a
  layout other than the window's (new keys' default): a meshmark that does not know the field
  refuses the key. Keys of the window layout stay schema 3 and carry no such field.
* schema 5: schema 4's fields and ``modulation: antipodal`` (:mod:`meshmark.core.robust.informed`:
  each cell moved by a quarter step either way of the original's offset instead of to a QIM
  coset) and ``noise_bias`` (each cell's mean shift under noise, for the reader to fit); new
  keys' default since session 11 (bench/robustness/ANTIPODAL_DEFAULT.md). A QIM key, asked for
  with ``params={"modulation": "qim"}``, is schema 3 or 4 as before.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, replace

import numpy as np

from meshmark.core import kernels
from meshmark.core.canonical import CanonicalPose
from meshmark.core.errors import MeshmarkError, MeshTooSmallError
from meshmark.core.keys import AssetKey
from meshmark.core.lattice import Lattice
from meshmark.core.robust.analysis import RobustAnalysis, c_order, sample_area
from meshmark.core.robust.cells import (
    MIN_GAIN,
    cell_hash,
    cells_of,
    filled,
    lattice_cube_areas,
    lattice_of,
    measured_gain,
)
from meshmark.core.robust.informed import MODULATION_SCHEMA
from meshmark.core.robust.layout import DISPLACEMENT_SCHEMA

LAYOUT = 5  # params["version"]: the cells' statistic; keys of other layouts are refused
SCHEMA = 3  # params["schema"]: which fields the params hold (see the module's docstring)
DEFAULTS: dict = {
    "cells_per_bit": 4,
    "min_vertices_per_bit": 8,
    "pose_rounds": 2,
    "iterations": 3,
    "min_cell_weight": 0.25,
    # distortion-compensated QIM (Chen and Wornell): each cell goes this far to its coset, the
    # saved energy buys a larger step at the same SNR (docs/DESIGN.md, "Distortion compensation")
    "compensation": 0.75,
}
# what an older key lacking a field reads as (the behaviour of the keys issued without it)
_SCHEMA_2_ABSENT: dict = {"cell_offsets": None}  # blind reading
_SCHEMA_1_ABSENT: dict = {
    "compensation": 1.0,
    "sample_scale": 0.0,
    "filled_area": None,
    "filled_fraction": None,
    **_SCHEMA_2_ABSENT,
}
_ABSENT = {1: _SCHEMA_1_ABSENT, 2: _SCHEMA_2_ABSENT}
# the spacing's bisection: its steps, and how many of them one pass over the faces decides (it
# measures the 2^levels - 1 spacings they may try: bench/speed/RESULTS.md, "Key creation")
BISECTION_STEPS = 9
BISECTION_LEVELS = 3


def read_key(key: AssetKey) -> AssetKey:
    """``key`` with params of the current schema: refuses a layout or schema this meshmark cannot
    read, with a reason a user can act on; fills a schema-1 key's absent fields with what such
    keys always read as. A key of the current schema is returned as it is."""
    p = key.params
    layout = p.get("version")
    if layout != LAYOUT:
        newer = isinstance(layout, int) and layout > LAYOUT
        shown = "unknown" if layout is None else layout
        raise MeshmarkError(
            f"this asset's key uses robust-profile layout {shown}, this meshmark reads layout "
            f"{LAYOUT} only" + (": upgrade meshmark" if newer else "")
        )
    schema = p.get("schema", 1)
    if schema in (SCHEMA, DISPLACEMENT_SCHEMA, MODULATION_SCHEMA):  # 4, 5: 3 and a field
        return key
    if schema not in _ABSENT:
        raise MeshmarkError(
            f"this asset's key uses robust-profile schema {schema}, this meshmark reads schemas "
            f"1 to {MODULATION_SCHEMA}: upgrade meshmark"
        )
    return replace(key, params={**_ABSENT[schema], **p, "schema": SCHEMA})


def with_params(key: AssetKey, extra: dict) -> AssetKey:
    """``key`` with ``extra`` params added or replaced."""
    return AssetKey(key.secret, key.profile, key.n_bits, {**key.params, **extra})


def stored_pose(key: AssetKey) -> CanonicalPose:
    """The original's canonical pose, as the key recorded it."""
    return CanonicalPose.from_params(key.params)


def fill_record(key: AssetKey) -> tuple[float, float] | None:
    """How the original filled the key's table (area, fraction; see :func:`cells.filled`), or
    None for a key that did not record it (no pose is then skipped for its filling)."""
    p = read_key(key).params
    if p["filled_area"] is None:
        return None
    return float(p["filled_area"]), float(p["filled_fraction"])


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
    faces = c_order(analysis.mesh.faces)
    u, area = analysis.own_coordinates, analysis.own_sample_area
    wanted = n_bits * p["cells_per_bit"]

    counts: dict[float, tuple[int, float]] = {}  # spacing -> (well-filled cells, median area)

    def measure(spacings: list[float]) -> None:
        spacings = [s for s in dict.fromkeys(spacings) if s not in counts]
        found = kernels.cube_areas_at(u, faces, area, spacings) if spacings else []
        for spacing, W in zip(spacings, found or [None] * len(spacings), strict=True):
            if W is None:  # grids too large together: one spacing at a time
                lattice = Lattice(np.eye(3), np.zeros(3), spacing)
                W = lattice_cube_areas(u, faces, area, lattice)[1]
            reference = float(np.median(W))
            well = int(np.count_nonzero(p["min_cell_weight"] * reference <= W))
            counts[spacing] = well, reference

    total = float(np.repeat(area, 3).sum())  # summed as the samples' weights, to the last digit
    guess = float(np.sqrt(2.3 * total / wanted))  # a cubic lattice meets ~2.3 A / h^2 cubes
    lo, hi = guess / 2.0, guess * 2.0  # bisect (the count is not monotone everywhere: the
    # steps taken decide which crossing a key gets)
    for _ in range(BISECTION_STEPS // BISECTION_LEVELS):
        # every spacing the next levels of the bisection may try, counted in one pass
        measure(_bisection_candidates(lo, hi, BISECTION_LEVELS))
        for _ in range(BISECTION_LEVELS):
            mid = float(np.sqrt(lo * hi))
            lo, hi = (mid, hi) if counts[mid][0] > wanted else (lo, mid)
    measure([lo])  # known unless no step went up
    return {
        **p,
        "version": LAYOUT,
        "schema": SCHEMA,
        **analysis.pose.to_params(),
        "spacing": lo,
        "reference_cell_area": counts[lo][1],
        "sample_scale": analysis.sample_scale,  # a suspect much coarser is read on split faces
    }


def _bisection_candidates(lo: float, hi: float, levels: int) -> list[float]:
    """Every midpoint ``sqrt(lo * hi)`` the next ``levels`` steps of the bisection from (lo, hi)
    can try, computed as the steps compute them (2^levels - 1 of them)."""
    found, brackets = [], [(lo, hi)]
    for _ in range(levels):
        mids = [float(np.sqrt(a * b)) for a, b in brackets]
        found += mids
        pairs = zip(brackets, mids, strict=True)
        brackets = [half for (a, b), m in pairs for half in ((m, b), (a, m))]
    return found


@dataclass(frozen=True)
class TableSurvey:
    """What :func:`table_and_survey` measured of the original over every cube its samples meet,
    for the embedding plan to take its table's part of instead of measuring it again: the
    original in the key's pose, its samples' area weights, the vertices' cubes and windows
    (``kernels.vertex_cells``) and the samples' layout, both indexed in ``ids``, and which of
    ``ids`` the table kept."""

    u: np.ndarray
    area: np.ndarray
    ids: np.ndarray
    layout: tuple[np.ndarray, np.ndarray]
    samples: kernels.SampleLayout
    usable: np.ndarray


def cell_table(analysis: RobustAnalysis, key: AssetKey) -> dict:
    """The cells of the original that can be read and written, and the bit of each.

    Like the paper's bucket mask K, this part of the key is computed from the original. Cells are
    dealt to bits round robin in a keyed order, so every bit gets as many (a bit with none would be
    lost before any attack); a cell absent from the table is never read.
    """
    return table_and_survey(analysis, key)[0]


def table_and_survey(analysis: RobustAnalysis, key: AssetKey) -> tuple[dict, TableSurvey]:
    """:func:`cell_table`'s params, and the :class:`TableSurvey` it measured them on."""
    lattice = lattice_of(key)
    pose = stored_pose(key)
    faces = c_order(analysis.mesh.faces)
    # a new key's pose is the analysis's own (key_params): its coordinates and areas are known
    mine = _same_pose(pose, analysis.pose)
    u = analysis.own_coordinates if mine else pose.coordinates(analysis.mesh.vertices)
    area = analysis.own_sample_area if mine else sample_area(u, faces)
    ids, W = lattice_cube_areas(u, faces, area, lattice)
    cells = cells_of(key, ids, normals=np.zeros((len(ids), 3)))
    acc, samples = kernels.cell_moments(u, faces, area, cells.M, cells.offset, cells.index,
                                        cells.centres, record=True)  # fmt: skip
    assert samples is not None  # recorded
    cells = replace(cells, normals=np.ascontiguousarray(kernels.patch_normals(acc)))
    _, S0 = kernels.patch_offsets(acc, cells.centres, cells.normals)
    layout = kernels.vertex_cells(u, cells.M, cells.offset, cells.index)
    gain = measured_gain(u, faces, cells, layout, samples, 1e-4 * lattice.spacing, S0)
    usable = (key.params["min_cell_weight"] * key.params["reference_cell_area"] <= W) & (
        gain >= MIN_GAIN
    )
    keep = ids[usable]
    if len(keep) < key.n_bits:
        raise MeshTooSmallError(f"the surface holds {len(keep)} usable cells for {key.n_bits} bits")
    order = np.argsort(cell_hash(key, keep)[:, 0], kind="stable")
    bits = np.empty(len(keep), np.int64)
    bits[order] = np.arange(len(keep)) % key.n_bits
    area_filled, fraction = filled(u, faces, cells_of(key, keep, normals=cells.normals[usable]),
                                   analysis.own_vertex_area if mine else None)  # fmt: skip
    survey = TableSurvey(u, area, ids, layout, samples, usable)
    return {
        "filled_area": area_filled,  # how the original fills its table: a pose that does not,
        "filled_fraction": fraction,  # is not read
        "cells": base64.b64encode(keep.astype("<i8").tobytes()).decode("ascii"),
        "cell_bits": base64.b64encode(bits.astype("<u2").tobytes()).decode("ascii"),
        "cell_normals": base64.b64encode(cells.normals[usable].astype("<f4").tobytes()).decode(
            "ascii"
        ),
    }, survey


def _same_pose(a: CanonicalPose, b: CanonicalPose) -> bool:
    """Whether two poses map vertices to the same coordinates, bit for bit (the same origin and
    frame)."""
    return np.array_equal(a.origin, b.origin) and np.array_equal(a.frame, b.frame)
