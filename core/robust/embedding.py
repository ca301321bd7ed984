"""Writing the mark: the embedding plan an asset's copies share, the QIM embedding of one
codeword, the calibration of the QIM step on the original, and the profile's ``create_key`` and
``embed``.

Quantisation index modulation of each cell's statistic with a keyed dither: every vertex moves
along its cell's normal by the cell's shift times its window, the shifts found by a few
fixed-point steps that read the cells as the detector will. The step is fixed per asset, from the
target SNR, in the key (docs/DESIGN.md, "QIM and its calibration").
"""

from __future__ import annotations

import json
import weakref
from dataclasses import dataclass

import numpy as np

from meshmark.core import kernels
from meshmark.core.canonical import restore_pose
from meshmark.core.hashing import prf_bits
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import snr_db
from meshmark.core.profile import Analysis, EmbedResult
from meshmark.core.robust import informed
from meshmark.core.robust.analysis import PROFILE, RobustAnalysis, c_order, own, sample_area
from meshmark.core.robust.cells import (
    MIN_GAIN,
    Cells,
    cells_of,
    measured_gain,
    recorded_statistics,
    statistics,
    table_of,
)
from meshmark.core.robust.key import cell_table, key_params, read_key, stored_pose, with_params

EPS_CLIP = 4.0  # largest shift of a cell, in QIM steps (a low-gain cell needs up to step / 2 gain)
RESTORE_COST = 0.5  # largest RMS move of the pose restoration, relative to the mark's
CALIBRATION_TRIALS = 10  # trial embeddings at most, to find the QIM step of the target SNR
CALIBRATION_TOLERANCE_DB = 0.05  # SNR above the target at which the search stops early


@dataclass(frozen=True)
class EmbeddingPlan:
    """What every owner's copy of an asset shares before its bits and the QIM step enter: the
    original in the key's pose, its samples' weights, its cells' layout and statistics. Depends
    on the original and the key's cell table only (not on the step), so a caller marking many
    copies, or calibrating the step, computes it once."""

    faces: np.ndarray  # C order
    cells: Cells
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
    key = read_key(key)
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
# id(analysis) -> (weak reference, key fields, plan)
_PLANS: dict[int, tuple[weakref.ref[RobustAnalysis], tuple[object, ...], EmbeddingPlan]] = {}


def _new_plan(analysis: RobustAnalysis, key: AssetKey) -> EmbeddingPlan:
    table = table_of(key)
    cells = cells_of(key, table.ids)
    faces = c_order(analysis.mesh.faces)
    u0 = stored_pose(key).coordinates(analysis.mesh.vertices)
    area = sample_area(u0, faces)
    layout = kernels.vertex_cells(u0, cells.M, cells.offset, cells.index)
    _, S0, samples = recorded_statistics(u0, faces, area, cells)
    plan = EmbeddingPlan(faces, cells, table.bits, table.dither, area, u0, layout, samples, S0)
    for a in (faces, area, u0, *layout, samples.sample, samples.cell, samples.weight, S0):
        a.setflags(write=False)  # shared by every embedding of the asset
    return plan


def mark(
    analysis: RobustAnalysis,
    key: AssetKey,
    bits: np.ndarray,
    plan: EmbeddingPlan | None = None,
) -> np.ndarray:
    """Marked vertices (n, 3) of ``bits`` at the key's QIM step.

    Every vertex moves along its cell's normal by the cell's shift times its window; the shifts
    put each cell's offset on its bit's coset of the lattice ``step (Z + dither)`` (bit 1: shifted
    by half a step), by a few fixed-point steps: cells barely interact, since windows vanish where
    they meet. Each round ends by restoring the original's exact canonical pose, so that re-posed
    copies read in their own pose see what in-place copies see. ``plan``:
    :func:`embedding_plan` of this analysis and key, if the caller has it.
    """
    key = read_key(key)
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
    for round_ in range(int(key.params["pose_rounds"])):
        gain = None
        if round_ == 0:  # the original in the stored pose: the plan has it
            u0, layout, samples, S = plan.u0, plan.layout, plan.samples, plan.S0
        else:  # statistics and gain in one pass (what measured_gain would measure)
            u0 = pose.coordinates(V)
            layout = kernels.vertex_cells(u0, cells.M, cells.offset, cells.index)
            shifted = kernels.normal_move(u0, np.full(len(cells.centres), step), *layout,
                                          cells.normals, out=buffer)  # fmt: skip
            acc, moved = kernels.cell_moments_pair(u0, shifted, faces, area, cells.M, cells.offset,
                                                   cells.index, cells.centres)  # fmt: skip
            _, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
            gain = (kernels.patch_offsets(moved, cells.centres, cells.normals)[1] - S) / step
        if target is None:  # fixed once, so rounds cannot flip-flop
            nearest = offset + np.round((S - offset) / step) * step
            # distortion compensation (Chen and Wornell): go only part of the way to the coset
            target = S + float(key.params["compensation"]) * (nearest - S)
        if gain is None:
            gain = measured_gain(u0, faces, cells, layout, samples, step, S, out=buffer)
        movable = gain > 0.5 * MIN_GAIN
        eps = np.zeros(len(S))
        u = u0
        for i in range(int(key.params["iterations"])):
            # read as the detector will: windows where the samples are now (a window moves by
            # several QIM steps' worth of weight when its samples move by one step); the first
            # reading is of u0, whose statistics S already are
            if i > 0:
                _, S = statistics(u, faces, area, cells)
            change = np.where(movable, (target - S) / np.where(movable, gain, 1.0), 0.0)
            eps = np.clip(eps + change, -EPS_CLIP * step, EPS_CLIP * step)
            u = kernels.normal_move(u0, eps, *layout, cells.normals, out=buffer)  # S read it
        marked = kernels.affine(u, np.zeros(3), inverse, pose.origin, out=world[0])
        restored = restore_pose(marked, w, pose, out=world[1])
        # restoring turns and stretches the whole model: worth it only while that costs little
        # beside the mark (a model whose principal variances nearly tie turns far for a tiny
        # change of its covariance; docs/DESIGN.md, "Pose restoration")
        mark_rms = kernels.rms_diff(marked, analysis.mesh.vertices)
        V = restored if kernels.rms_diff(restored, marked) <= RESTORE_COST * mark_rms else marked
    return V


def calibrate_key(analysis: RobustAnalysis, key: AssetKey, target_snr_db: float) -> AssetKey:
    """Complete the key on the original: its cell table, then the QIM step.

    The detector must know the step, so it cannot vary between the owners' copies; it is measured
    once, with a keyed random codeword standing in for an owner's. Displacement grows in
    proportion to the step, so a few corrections in dB converge; once bracketed, the step is
    interpolated in dB. SNR(step) jumps where a cell's nearest coset changes, so the step settles
    within such a jump above the target (docs/DESIGN.md, "QIM and its calibration"). The trial
    embeddings share one plan (everything before the step enters).
    """
    key = with_params(key, cell_table(analysis, key))
    plan = embedding_plan(analysis, key)
    probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
    step, lo, hi = 1e-3, None, None  # lo: largest step meeting the target; hi: smallest failing
    for _ in range(CALIBRATION_TRIALS):
        marked = mark(analysis, with_params(key, {"qim_step": step}), probe, plan=plan)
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
    return with_params(key, {**final, **informed.offsets_param(plan.S0)})  # informed reading


def create_key(
    analysis: Analysis,
    n_bits: int,
    secret: bytes,
    params: dict | None = None,
    target_snr_db: float = 60.0,
) -> AssetKey:
    """A new key under ``secret``: the original's pose and lattice spacing, its cell table and
    the QIM step that marks it at ``target_snr_db``."""
    mine = own(analysis)
    key = AssetKey(secret, PROFILE, n_bits, key_params(mine, n_bits, params))
    return calibrate_key(mine, key, target_snr_db)


def embed(
    analysis: Analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float
) -> EmbedResult:
    """Write ``bits`` at the key's QIM step; a copy whose bits cost a little more than the
    calibration's codeword is scaled back towards the original until it meets the target."""
    mine, key = own(analysis), read_key(key)
    original = mine.mesh.vertices
    step = float(key.params["qim_step"])
    V = mark(mine, key, bits)
    s = snr_db(original, V)
    if s < target_snr_db:
        shrink = 10.0 ** ((s - target_snr_db - 1e-3) / 20.0)  # 0.001 dB clear of rounding
        V = original + shrink * (V - original)
        s = snr_db(original, V)
    return EmbedResult(V, s, step)
