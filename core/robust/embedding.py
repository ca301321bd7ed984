"""Writing the mark: the embedding plan an asset's copies share, the QIM embedding of one
codeword, the calibration of the QIM step on the original, and the profile's ``create_key`` and
``embed``.

Quantisation index modulation of each cell's statistic with a keyed dither (an antipodal key, new
keys' default, moves the cell a quarter step either way of the original's offset instead, the
sign keyed: :mod:`.informed`): every vertex moves along its cell's normal by the cell's shift
times its window, the shifts found by a few fixed-point steps that read the cells as the
detector will. The step is fixed per asset, from the
target SNR, in the key (docs/DESIGN.md, "QIM and its calibration").
"""

from __future__ import annotations

import json
import weakref
from dataclasses import dataclass, field

import numpy as np

from meshmark.core import kernels
from meshmark.core.canonical import MAX_RESTORE, canonical_pose, restore_pose
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import prf_bits
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import snr_db
from meshmark.core.profile import Analysis, EmbedResult
from meshmark.core.robust import informed
from meshmark.core.robust import layout as displacement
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
from meshmark.core.robust.key import (
    TableSurvey,
    key_params,
    read_key,
    stored_pose,
    table_and_survey,
    with_params,
)

EPS_CLIP = 4.0  # largest shift of a cell, in QIM steps (a low-gain cell needs up to step / 2 gain)
RESTORE_COST = 0.5  # largest RMS move of the pose restoration, relative to the mark's
CALIBRATION_TRIALS = 10  # trial embeddings at most, to find the QIM step of the target SNR
CALIBRATION_TOLERANCE_DB = 0.1  # SNR above the target at which the search stops early
CALIBRATION_PREDICTIONS = 40  # predicted SNRs at most to choose one trial's step
JUMP_WIDTH = 1e-6  # relative step bracket below which the predicted SNR is taken to jump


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
    # how the vertices move (kernels.normal_move's cell, amplitude and direction arrays): the
    # layout's cells, windows and normals, or the key's other displacement layout
    # (meshmark.core.robust.layout)
    move: tuple[np.ndarray, np.ndarray, np.ndarray]
    # the original's measured gain at each QIM step marked so far (read-only): the first round of
    # every copy at one step measures the same (the calibration's last trial, then each owner)
    gains: dict[float, np.ndarray] = field(default_factory=dict, compare=False, repr=False)


def embedding_plan(
    analysis: RobustAnalysis, key: AssetKey, survey: TableSurvey | None = None
) -> EmbeddingPlan:
    """The plan of ``analysis`` under ``key``: the last one computed for this analysis object and
    these key fields if it is still alive (one per live analysis; marking another owner's copy,
    or the copy after the key's calibration, costs no second plan), else a new one (taken from
    ``survey``, the measurements the key's cell table was made on, if given)."""
    key = read_key(key)
    fields = (key.secret, *(json.dumps(key.params.get(k)) for k in _PLAN_FIELDS))
    hit = _PLANS.get(id(analysis))
    if hit is not None and hit[0]() is analysis and hit[1] == fields:
        return hit[2]
    plan = _new_plan(analysis, key) if survey is None else _surveyed_plan(analysis, key, survey)
    if hit is None or hit[0]() is not analysis:
        weakref.finalize(analysis, _PLANS.pop, id(analysis), None)
    _PLANS[id(analysis)] = (weakref.ref(analysis), fields, plan)
    return plan


# what a plan depends on
_PLAN_FIELDS = ("cells", "cell_bits", "cell_normals", "spacing", "origin", "frame",
                displacement.FIELD)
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
    move = _move(key, faces, cells, layout, samples, len(u0))
    return _frozen(EmbeddingPlan(faces, cells, table.bits, table.dither, area, u0, layout,
                                 samples, S0, move))  # fmt: skip


def _surveyed_plan(analysis: RobustAnalysis, key: AssetKey, survey: TableSurvey) -> EmbeddingPlan:
    """:func:`_new_plan`'s plan (the same values) from the cell table's survey: its vertices'
    cubes and its samples restricted to the table's cells, and the offsets summed over those
    samples as the moments loop sums them (a run per cell, broken where the next sample that
    counts is in another cell); no pass locates the samples again."""
    table = table_of(key)
    cells = cells_of(key, table.ids)
    faces = c_order(analysis.mesh.faces)
    kept = np.full(len(survey.ids), -1, np.int64)  # survey index -> table index
    kept[np.flatnonzero(survey.usable)] = np.arange(int(np.count_nonzero(survey.usable)))
    assert np.array_equal(survey.ids[survey.usable], table.ids)  # the table this survey made
    cell, window = survey.layout
    cell = np.where(cell >= 0, kept[np.maximum(cell, 0)], -1)
    layout = (cell, np.where(cell >= 0, window, 0.0))
    samples = kernels.restricted_layout(survey.samples, kept)
    acc = kernels.cell_moments_at(survey.u, faces, samples, cells.centres, second=False)
    _, S0 = kernels.patch_offsets(acc, cells.centres, cells.normals)
    move = _move(key, faces, cells, layout, samples, len(survey.u))
    return _frozen(EmbeddingPlan(faces, cells, table.bits, table.dither, survey.area, survey.u,
                                 layout, samples, S0, move))  # fmt: skip


def _move(
    key: AssetKey,
    faces: np.ndarray,
    cells: Cells,
    layout: tuple[np.ndarray, np.ndarray],
    samples: kernels.SampleLayout,
    n_vertices: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plan's ``move``: the window layout's (the vertices' cells and windows, the cells'
    normals), the normal layout's (the same along the world normals) or the matched layout's
    (:func:`meshmark.core.robust.layout.matched_move`)."""
    name = displacement.check(displacement.displacement_of(key.params))
    if name == displacement.WINDOW:
        return layout[0], layout[1], cells.normals
    if name == displacement.NORMAL:
        return layout[0], layout[1], displacement.world_normals(cells.normals,
                                                                 stored_pose(key).frame)
    return displacement.matched_move(faces, samples, n_vertices, cells.normals,
                                     stored_pose(key).frame)  # fmt: skip


def _frozen(plan: EmbeddingPlan) -> EmbeddingPlan:
    for a in (plan.faces, plan.area, plan.u0, *plan.layout, plan.samples.sample,
              plan.samples.cell, plan.samples.weight, plan.S0, plan.move[1]):  # fmt: skip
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
    antipodal = informed.modulation_of(key.params) == informed.ANTIPODAL
    cell_bit = np.asarray(bits, bool)[plan.table_bits]
    target = None
    inverse = np.ascontiguousarray(np.linalg.inv(pose.frame))
    buffer = np.empty_like(plan.u0)  # the moved vertices, rewritten by every move
    # the marked and the restored copy of every round (a round's input is read before they are
    # rewritten; the last round's are returned): fresh arrays cost their page faults
    world = (np.empty_like(plan.u0), np.empty_like(plan.u0))
    # the window's amplitudes (window, normal layouts) are read where the vertices are now; the
    # matched layout's fixed-point rounds go back on a cell they took further from its target
    windowed = displacement.displacement_of(key.params) != displacement.MATCHED
    directions = plan.move[2]  # the cells' normals, or their world normals' canonical images
    for round_ in range(int(key.params["pose_rounds"])):
        gain = None
        if round_ == 0:  # the original in the stored pose: the plan has it
            u0, move, samples, S = plan.u0, plan.move, plan.samples, plan.S0
        else:  # statistics and gain in one pass (what measured_gain would measure)
            u0 = pose.coordinates(V)
            if windowed:  # the windows where the vertices are now
                move = (*kernels.vertex_cells(u0, cells.M, cells.offset, cells.index),
                        directions)  # fmt: skip
            else:  # the original's amplitudes (the vertices moved by a fraction of a cell)
                move = plan.move
            shifted = kernels.normal_move(u0, np.full(len(cells.centres), step), *move,
                                          out=buffer)  # fmt: skip
            acc, moved = kernels.cell_moments_pair(u0, shifted, faces, area, cells.M, cells.offset,
                                                   cells.index, cells.centres)  # fmt: skip
            _, S = kernels.patch_offsets(acc, cells.centres, cells.normals)
            gain = (kernels.patch_offsets(moved, cells.centres, cells.normals)[1] - S) / step
        if target is None and antipodal:  # S is the original's (round 0)
            target = np.where(cell_bit, *informed.hypotheses(S, plan.dither, step, 1.0,
                                                             informed.ANTIPODAL)[::-1])
        if target is None:  # fixed once, so rounds cannot flip-flop
            nearest = offset + np.round((S - offset) / step) * step
            # distortion compensation (Chen and Wornell): go only part of the way to the coset
            target = S + float(key.params["compensation"]) * (nearest - S)
        if gain is None:  # round 0: the original's, the same for every copy at this step
            gain = plan.gains.get(step)
            if gain is None:
                gain = measured_gain(u0, faces, cells, move[:2], samples, step, S, out=buffer,
                                     directions=move[2])  # fmt: skip
                gain.setflags(write=False)
                plan.gains[step] = gain
        movable = gain > 0.5 * MIN_GAIN
        eps = np.zeros(len(S))
        u = u0
        last = None  # (eps, |target - S|) before the last update (the matched layout's rounds)
        for i in range(int(key.params["iterations"])):
            # read as the detector will: windows where the samples are now (a window moves by
            # several QIM steps' worth of weight when its samples move by one step); the first
            # reading is of u0, whose statistics S already are
            if i > 0:
                _, S = statistics(u, faces, area, cells)
            if not windowed:  # a cell the last update took further from its target goes back
                # to where it was and stays, so the rounds cannot diverge (why:
                # bench/robustness/ENERGY_LAYOUT.md, section 2); cells barely interact
                miss = np.abs(target - S)
                if last is not None:
                    worse = movable & (miss > last[1])
                    eps[worse] = last[0][worse]
                    miss[worse] = last[1][worse]
                    movable = movable & ~worse
                last = (eps.copy(), miss)
            change = np.where(movable, (target - S) / np.where(movable, gain, 1.0), 0.0)
            eps = np.clip(eps + change, -EPS_CLIP * step, EPS_CLIP * step)
            u = kernels.normal_move(u0, eps, *move, out=buffer)  # S read it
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
    once, with a keyed random codeword standing in for an owner's, by trial embeddings, and the
    step kept is the largest whose trial met the target. Each trial's step is chosen on a
    prediction of the codeword's SNR(step) (:class:`_SnrModel`, vertex passes only), at the
    middle of the band ``CALIBRATION_TOLERANCE_DB`` above the target; after the first, with the
    prediction offset by how far the earlier trials read from it (a few hundredths of a dB).
    The search stops at a trial in the band, at one meeting the target just below a
    predicted jump to failing steps (SNR(step) jumps where a cell's nearest coset changes), or at
    a corrected one meeting it: usually one or two trials (docs/DESIGN.md, "QIM and its
    calibration"). The trials share one plan.
    """
    table, survey = table_and_survey(analysis, key)
    key = with_params(key, table)
    plan = embedding_plan(analysis, key, survey)
    probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
    predict = _SnrModel(analysis, key, plan, probe)
    # in C order: a sum's rounding then depends on the values only, not on how they are stored
    original = np.ascontiguousarray(analysis.mesh.vertices)
    step, edge = predict.first_step(target_snr_db + CALIBRATION_TOLERANCE_DB / 2)
    lo, hi = None, None  # lo: largest step meeting the target; hi: smallest failing
    misses: list[float] = []  # what each trial read minus what was predicted for it, in dB
    tried: set[float] = set()
    corrected = False  # the step was predicted with the misses measured so far
    for _ in range(CALIBRATION_TRIALS):
        tried.add(step)
        marked = mark(analysis, with_params(key, {"qim_step": step}), probe, plan=plan)
        gap = snr_db(original, marked) - target_snr_db
        if gap >= 0 and (lo is None or step > lo[0]):
            lo = (step, gap)
        if gap < 0 and (hi is None or step < hi[0]):
            hi = (step, gap)
        if 0 <= gap < CALIBRATION_TOLERANCE_DB or (gap >= 0 and (edge or corrected)):
            break  # in the band; or met once a miss corrected the prediction (one-sided)
        misses.append(gap + target_snr_db - predict(step))
        # the next trial aims at the band's middle, on the prediction offset by the misses
        aim = target_snr_db + CALIBRATION_TOLERANCE_DB / 2 - float(np.mean(misses))
        # searched from where 20 dB per decade puts the aim (the trial's own step, predicted
        # right, would be tried again)
        found = _search(predict, aim, step * 10.0 ** ((gap + target_snr_db - aim) / 20.0))
        if found is not None and found[0] not in tried:
            step, edge = found
            corrected = True
            continue
        edge = corrected = False
        if lo is not None and hi is not None:  # bracketed: interpolate log step linearly in dB
            t = lo[1] / (lo[1] - hi[1])
            step = float(10.0 ** ((1 - t) * np.log10(lo[0]) + t * np.log10(hi[0])))
            step = min(max(step, lo[0] * 1.0005), hi[0] / 1.0005)
        else:  # displacement ~ step: 20 dB per decade
            step *= 10.0 ** ((gap - CALIBRATION_TOLERANCE_DB / 2) / 20.0)
    final = {"qim_step": lo[0] if lo is not None else step * 0.5}
    if informed.modulation_of(key.params) == informed.ANTIPODAL:  # schema 5: the noise's bias
        final.update(informed.bias_param(informed.noise_bias(
            analysis.mesh.vertices, plan.faces, stored_pose(key), plan.cells, plan.S0)))
    return with_params(key, {**final, **informed.offsets_param(plan.S0)})  # informed reading


def _search(predict: _SnrModel, aim: float, step: float) -> tuple[float, bool] | None:
    """A step whose predicted SNR is within a quarter of the tolerance of ``aim``, searched from
    ``step`` (20 dB per decade, then interpolated once bracketed), and False; or, where the
    prediction jumps across the band, the step just below the jump (predicted above ``aim``) and
    True; None if the predictions run out first."""
    band = CALIBRATION_TOLERANCE_DB / 4
    lo = hi = None  # (step, predicted - aim): above the aim, below it
    for _ in range(CALIBRATION_PREDICTIONS):
        gap = predict(step) - aim
        if abs(gap) < band:
            return step, False
        if gap > 0 and (lo is None or step > lo[0]):
            lo = (step, gap)
        if gap < 0 and (hi is None or step < hi[0]):
            hi = (step, gap)
        if lo is not None and hi is not None:
            if hi[0] <= lo[0] * (1 + JUMP_WIDTH):  # SNR(step) jumps across the band here
                return lo[0], True
            t = lo[1] / (lo[1] - hi[1])
            step = float(10.0 ** ((1 - t) * np.log10(lo[0]) + t * np.log10(hi[0])))
            # halve the bracket when interpolation creeps (a jump inside it)
            width = np.log(hi[0] / lo[0])
            step = min(max(step, lo[0] * np.exp(0.1 * width)), hi[0] * np.exp(-0.1 * width))
        else:
            step *= 10.0 ** (gap / 20.0)
    return None


class _SnrModel:
    """The calibration codeword's SNR at a QIM step, predicted with vertex passes only.

    Every vertex moves along its cell's normal by its window times the cell's shift, so the mark's
    energy is exact given the shifts; a shift is its cell's distance to its target coset (exact,
    jumps and all) over the cell's gain, computed once with the windows the detector reads
    (docs/DESIGN.md, "QIM and its calibration"). The pose restoration is applied as
    :func:`mark` applies it; it moves every cell's patch by an affine
    map, which moves the patch's offset by the map's normal component at the patch's mean point
    (to first order), and the next round's shifts undo that. What the fixed-point steps and the
    read-back add is not predicted: the trials measure it.
    """

    def __init__(self, analysis: RobustAnalysis, key: AssetKey, plan: EmbeddingPlan,
                 bits: np.ndarray) -> None:  # fmt: skip
        self.analysis, self.key, self.plan = analysis, key, plan
        self.pose = stored_pose(key)
        self.inverse = np.ascontiguousarray(np.linalg.inv(self.pose.frame))
        self.bits = np.where(np.asarray(bits, bool)[plan.table_bits], 0.5, 0.0)
        self.gain = np.ones(len(plan.cells.centres))  # measured by first_step
        V = analysis.mesh.vertices
        cell, window = plan.layout
        inside = cell >= 0
        weight = (analysis.weights * window)[inside]
        n = len(plan.cells.centres)
        total = np.bincount(cell[inside], weight, minlength=n)
        # the window- and area-weighted mean point of every cell's vertices (world)
        self.means = np.stack(
            [np.bincount(cell[inside], weight * V[inside, k], minlength=n) for k in range(3)],
            axis=1,
        ) / np.where(total > 0, total, 1.0)[:, None]
        V = np.ascontiguousarray(V)  # sums rounded by the values only, not their storage
        self.signal = float(np.sum((V - V.mean(axis=0)) ** 2))
        self.buffers = (np.empty_like(plan.u0), np.empty_like(plan.u0), np.empty_like(plan.u0))

    def first_step(self, aim_db: float) -> tuple[float, bool]:
        """A first trial step, as :func:`_search` returns it: the gain is measured at a step
        guessed from the mark's energy with every cell at the mean distance from its coset, then
        the step predicted to give ``aim_db`` is searched from there."""
        plan = self.plan
        cell, window, direction = plan.move
        moved = cell >= 0
        energy = np.zeros(len(plan.cells.centres))
        np.add.at(energy, cell[moved], window[moved] ** 2)
        energy *= np.sum((direction @ self.inverse.T) ** 2, axis=1)
        comp = float(self.key.params["compensation"])
        per_step = comp**2 / 12.0 * float(energy.sum())  # mean energy at gain 1, per step^2
        if informed.modulation_of(self.key.params) == informed.ANTIPODAL:
            per_step = float(energy.sum()) / 16.0  # every cell moves by step / 4
        guess = float(np.sqrt(self.signal / 10.0 ** (aim_db / 10.0) / max(per_step, 1e-300)))
        # the gain the fixed-point steps converge on: read with the windows where the moved
        # samples are (measured_gain keeps them where they were, which reads high:
        # bench/speed/RESULTS.md, "The QIM step's calibration")
        shifted = kernels.normal_move(plan.u0, np.full(len(plan.S0), guess), *plan.move,
                                      out=self.buffers[0])  # fmt: skip
        self.gain = (statistics(shifted, plan.faces, plan.area, plan.cells)[1] - plan.S0) / guess
        movable = self.gain > 0.5 * MIN_GAIN
        scale = float(np.sqrt(np.sum(np.where(movable, energy / np.where(movable, self.gain, 1.0)
                                                       ** 2, 0.0)) / energy.sum()))  # fmt: skip
        step = guess / max(scale, 1e-12)
        found = _search(self, aim_db, step)
        return (step, False) if found is None else found

    def __call__(self, step: float) -> float:
        plan, pose, cells = self.plan, self.pose, self.plan.cells
        V0, w = self.analysis.mesh.vertices, self.analysis.weights
        if informed.modulation_of(self.key.params) == informed.ANTIPODAL:
            d = 0.25 * step * informed.antipodal_signs(plan.dither) * (4.0 * self.bits - 1.0)
        else:
            offset = (plan.dither + self.bits) * step
            nearest = offset + np.round((plan.S0 - offset) / step) * step
            d = float(self.key.params["compensation"]) * (nearest - plan.S0)
        movable = self.gain > 0.5 * MIN_GAIN
        eps = np.where(movable, d / np.where(movable, self.gain, 1.0), 0.0)
        eps = np.clip(eps, -EPS_CLIP * step, EPS_CLIP * step)
        moved, marked, restored = self.buffers
        u = plan.u0
        V = V0
        for round_ in range(int(self.key.params["pose_rounds"])):
            if round_ > 0:
                u = kernels.affine(V, pose.origin, pose.frame, np.zeros(3), out=moved)
            kernels.normal_move(u, eps, *plan.move, out=moved)
            kernels.affine(moved, np.zeros(3), self.inverse, pose.origin, out=marked)
            own = canonical_pose(marked, w)  # restore_pose's map, kept to move the cells
            A = np.linalg.solve(pose.frame, own.frame)
            if np.linalg.norm(A - np.eye(3)) > MAX_RESTORE:  # restore_pose leaves it
                V = marked
                break
            kernels.affine(marked, own.origin, A, pose.origin, out=restored)
            mark_rms = kernels.rms_diff(marked, V0)
            if kernels.rms_diff(restored, marked) > RESTORE_COST * mark_rms:
                V = marked  # left unrestored: the next rounds barely move it
                break
            V = restored
            shift = (self.means - own.origin) @ (A - np.eye(3)).T + (pose.origin - own.origin)
            shift = np.sum((shift @ pose.frame.T) * cells.normals, axis=1)
            eps = np.where(movable, -shift / np.where(movable, self.gain, 1.0), 0.0)
            marked, restored = restored, marked  # V is read by the next round's first pass
        noise = len(V0) * kernels.rms_diff(V, V0) ** 2
        return float("inf") if noise == 0 else float(10.0 * np.log10(self.signal / noise))


def create_key(
    analysis: Analysis,
    n_bits: int,
    secret: bytes,
    params: dict | None = None,
    target_snr_db: float = 60.0,
) -> AssetKey:
    """A new key under ``secret``: the original's pose and lattice spacing, its cell table and
    the QIM step that marks it at ``target_snr_db``. ``params["displacement"]``: the mark's
    layout (:mod:`meshmark.core.robust.layout`; ``layout.DEFAULT`` unless given): the window
    layout's keys are schema 3 without the field, as every key before it; another's schema 4.
    ``params["modulation"]``: ``"antipodal"`` (``informed.DEFAULT``: schema 5, with the
    original's noise bias, :mod:`meshmark.core.robust.informed`) or ``"qim"`` (no field: the
    schema 3 / 4 key of before)."""
    mine = own(analysis)
    p = key_params(mine, n_bits, {displacement.FIELD: displacement.DEFAULT,
                                  informed.MODULATION_FIELD: informed.DEFAULT, **(params or {})})
    modulation = informed.modulation_of(p)
    if modulation not in informed.MODULATIONS:
        raise MeshmarkError(f"unknown modulation {modulation!r} (this meshmark writes "
                            f"{', '.join(informed.MODULATIONS)})")  # fmt: skip
    if modulation == informed.QIM:
        p.pop(informed.MODULATION_FIELD, None)  # as every key before the field
    if modulation == informed.ANTIPODAL:  # read only by a meshmark that knows it: schema 5
        displacement.check(displacement.displacement_of(p))
        p["schema"] = informed.MODULATION_SCHEMA
    elif displacement.check(displacement.displacement_of(p)) == displacement.WINDOW:
        p.pop(displacement.FIELD, None)  # as every key before the field: schema 3
    else:  # a meshmark that does not know the field must refuse the key, not misread it
        p["schema"] = displacement.DISPLACEMENT_SCHEMA
    key = AssetKey(secret, PROFILE, n_bits, p)
    return calibrate_key(mine, key, target_snr_db)


def embed(
    analysis: Analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float
) -> EmbedResult:
    """Write ``bits`` at the key's QIM step; a copy whose bits cost a little more than the
    calibration's codeword is scaled back towards the original until it meets the target (an
    antipodal key's copy is scaled to the target, up or down)."""
    mine, key = own(analysis), read_key(key)
    original = mine.mesh.vertices
    step = float(key.params["qim_step"])
    V = mark(mine, key, bits)
    s = snr_db(original, V)
    # an antipodal key's copy is scaled to the target either way: the copies' SNR spreads by up
    # to a dB around the calibration codeword's (bench/robustness/NOISE2.md), and the reading
    # takes a larger move as a stronger vote
    if s < target_snr_db or informed.modulation_of(key.params) == informed.ANTIPODAL:
        shrink = 10.0 ** ((s - target_snr_db - 1e-3) / 20.0)  # 0.001 dB clear of rounding
        V = original + shrink * (V - original)
        s = snr_db(original, V)
    return EmbedResult(V, s, step)
