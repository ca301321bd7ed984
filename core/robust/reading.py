"""Reading the mark: per-bit soft values under one pose, the blind read-out, and every owner's
score over the pose hypotheses."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from meshmark.core import kernels
from meshmark.core.keys import AssetKey
from meshmark.core.profile import Analysis
from meshmark.core.robust import informed, quantisation
from meshmark.core.robust.analysis import RobustAnalysis, c_order, own, sample_area
from meshmark.core.robust.cells import Cells, Reader, reader_of, recorded_statistics, statistics
from meshmark.core.robust.collusion import DEFAULT_COLLUDERS, owner_scores
from meshmark.core.robust.key import read_key
from meshmark.core.robust.poses import (
    original_frame_hypothesis,
    pose_count,
    pose_hypotheses,
    samples,
)
from meshmark.core.statistics import MatchScore, SoftBits

SOFT_SCALE = 3.0  # a cell exactly on a coset reads as a vote of +-3
TREND_STEPS = 10  # umbrella steps of the smoothing trend (smoothing_trend)
TREND_LAMBDA = 0.03  # their factor
# The Taubin-trend reading hypothesis (taubin_trend): one lambda|mu step, Taubin 1995's and
# MeshLab's defaults (what a Taubin-smoothing attack applies; nothing fitted to a model). False:
# read and correct exactly as before it (bench/robustness/TAUBIN_TREND.md's A/B)
TAUBIN_TREND = True
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53

# (coordinates smoothed by the trend's steps, their samples' weights)
Smoothed = tuple[np.ndarray, np.ndarray]


def read_pose(
    u: np.ndarray,
    faces: np.ndarray,
    key: AssetKey,
    reader: Reader | None = None,
    area: np.ndarray | None = None,
    signs: np.ndarray | None = None,
    smoothed: Callable[[], Smoothed] | None = None,
    grid: quantisation.Grid | None = None,
) -> SoftBits:
    """Per-bit soft values under one pose: each cell's coset vote (+-3 on a coset centre),
    weighted by how much of its surface is there, summed over the bit's cells. ``reader``: the
    key's (:func:`cells.reader_of`), if the caller has it; ``area``: the samples' weights of
    ``u``, if the caller has them; ``signs``: read the pose ``u * signs`` (the same values,
    without the copy); ``smoothed``: gives ``u`` smoothed for the trend, if the caller keeps it
    (:func:`smoothed_own`); ``grid``: the grid the suspect's world vertices sit on
    (:func:`quantisation.analysis_grid`), if any (:func:`pose_statistics`)."""
    return read_pose_hypotheses(u, faces, key, reader, area, signs, smoothed, grid=grid)[0]


def pose_statistics(
    u: np.ndarray, faces: np.ndarray, area: np.ndarray, cells: Cells,
    grid: quantisation.Grid | None, informed_key: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(W, S, extra) of one pose: :func:`cells.statistics`, and for an informed key's suspect on
    a ``grid`` the variance rounding to it adds to each cell (:func:`quantisation.cell_variance`,
    None without a grid or where the pose is read on split faces) for :func:`informed.cell_llr`."""
    if grid is None or not informed_key:
        return (*statistics(u, faces, area, cells), None)
    W, S, layout = recorded_statistics(u, faces, area, cells)
    return W, S, quantisation.cell_variance(grid, u, faces, cells.normals, layout, len(S))


def read_pose_hypotheses(
    u: np.ndarray,
    faces: np.ndarray,
    key: AssetKey,
    reader: Reader | None = None,
    area: np.ndarray | None = None,
    signs: np.ndarray | None = None,
    smoothed: Callable[[], Smoothed] | None = None,
    banded: Callable[[], Smoothed] | None = None,
    grid: quantisation.Grid | None = None,
) -> tuple[SoftBits, Callable[[], SoftBits | None] | None]:
    """(:func:`read_pose`'s reading, the Taubin-trend reading of the same pose or None): the
    second is a callable, for an informed key while ``TAUBIN_TREND``, that reads the pose with
    :func:`taubin_trend` in place of the smoothing trend and gives None unless that trend is kept
    (:func:`informed.trend_soft_bits`); it reuses this pose's statistics. ``banded``: gives ``u``
    after the Taubin step, if the caller keeps it (:func:`smoothed_own`). ``grid``: as
    :func:`read_pose` (a pose read with rounding's variance fits no trend: no Taubin reading)."""
    key = read_key(key)
    reader = reader_of(key) if reader is None else reader
    table_bits, dither = reader.table_bits, reader.dither
    u, faces = np.ascontiguousarray(u, np.float64), c_order(faces)
    area = sample_area(u, faces) if area is None else area
    cells = reader.cells if signs is None else reader.cells.flipped(signs)
    W, S, extra = pose_statistics(u, faces, area, cells, grid, reader.offsets is not None)
    if reader.offsets is not None:  # the key knows the original: informed reading
        offsets = reader.offsets
        if extra is not None:
            return informed.soft_bits(S, W, offsets, dither, table_bits, key.params,
                                      key.n_bits, extra=extra), None  # fmt: skip

        def trend() -> np.ndarray:
            return smoothing_trend(u, faces, cells, S, None if smoothed is None else smoothed())

        def band() -> np.ndarray:
            return taubin_trend(u, faces, cells, S, None if banded is None else banded())

        base = informed.untrended(S, W, offsets, dither, key.params)  # both readings' fit

        def band_reading() -> SoftBits | None:
            return informed.trend_soft_bits(
                S, W, offsets, dither, table_bits, key.params, key.n_bits, band, base
            )

        soft = informed.soft_bits(S, W, offsets, dither, table_bits, key.params, key.n_bits,
                                  trend, base=base)  # fmt: skip
        return soft, (band_reading if TAUBIN_TREND else None)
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
    return SoftBits(z=z, erased=~present, carriers=count), None


def trend_factors(key: AssetKey, tries: int, poses: int) -> tuple[int, int | None]:
    """(what an ordinary reading's score is multiplied by, what a Taubin-trend reading's is;
    None: the key has none). ``tries``: candidates x ``poses``, the reading's whole count. The
    Taubin-trend readings of all ``poses`` together count as one more pose (a weighted
    Bonferroni bound: each ordinary reading ``1 / (poses + 1)`` of a candidate's budget, each
    trend reading ``1 / (poses (poses + 1))``, ``poses`` of each: the whole budget), so every
    probability stays a bound on naming an innocent by either reading; whether the trend
    reading is read at all may then depend on the codewords (:func:`detect` reads it only when
    the ordinary readings named nobody). An ordinary score pays log10((poses + 1) / poses), a
    trend score log10(poses + 1). Integer factors, so a report's figure is the scan's."""
    if not (TAUBIN_TREND and read_key(key).params.get(informed.OFFSETS_FIELD) is not None):
        return tries, None
    candidates = tries // max(poses, 1)
    return candidates * (poses + 1), tries * (poses + 1)


def smoothing_trend(
    u: np.ndarray,
    faces: np.ndarray,
    cells: Cells,
    S: np.ndarray | None = None,
    smoothed: Smoothed | None = None,
) -> np.ndarray:
    """(c,) how far each cell's offset moves when the suspect (canonical ``u``) is smoothed a
    little more: ``TREND_STEPS`` umbrella steps of ``TREND_LAMBDA``. A smoothing attack moved
    every cell by about a multiple of this (:func:`informed.cell_llr` fits the multiple).
    ``S``: the cells' offsets of ``u`` if the caller has them; ``smoothed``: :func:`smooth`
    of ``u``, if the caller keeps it."""
    if S is None:
        S = statistics(u, faces, sample_area(u, faces), cells)[1]
    v, area = smooth(u, faces) if smoothed is None else smoothed
    return statistics(v, faces, area, cells)[1] - S


def smooth(u: np.ndarray, faces: np.ndarray) -> Smoothed:
    """``u`` after the trend's umbrella steps, with its samples' weights."""
    v = kernels.umbrella_smooth(u, faces, TREND_STEPS, TREND_LAMBDA)
    return v, sample_area(v, faces)


def taubin_trend(
    u: np.ndarray,
    faces: np.ndarray,
    cells: Cells,
    S: np.ndarray | None = None,
    banded: Smoothed | None = None,
) -> np.ndarray:
    """(c,) how far each cell's offset moves under one more Taubin step of the suspect
    (:func:`taubin_smooth`): the Taubin-trend reading's trend. Taubin smoothing is a band-pass
    (a shrinking step, then an inflating one), which moves the host's cells by a pattern
    :func:`smoothing_trend`'s pure shrinkage does not model; one more step moves them again
    nearly in proportion (bench/robustness/WANG_MISSES.md, section 7). ``banded``:
    :func:`taubin_smooth` of ``u``, if the caller keeps it."""
    return smoothing_trend(u, faces, cells, S, taubin_smooth(u, faces) if banded is None
                           else banded)  # fmt: skip


def taubin_smooth(u: np.ndarray, faces: np.ndarray) -> Smoothed:
    """``u`` after one Taubin step (``TAUBIN_LAMBDA``, then ``TAUBIN_MU``), with its samples'
    weights."""
    v = kernels.umbrella_smooth(u, faces, 1, TAUBIN_LAMBDA)
    v = kernels.umbrella_smooth(v, faces, 1, TAUBIN_MU)
    return v, sample_area(v, faces)


def smoothed_own(
    analysis: RobustAnalysis, u: np.ndarray, faces: np.ndarray, taubin: bool = False
) -> Smoothed:
    """:func:`smooth` (``taubin``: :func:`taubin_smooth`) of the suspect's own pose (``u``:
    ``analysis.own_coordinates`` or a refinement's of it, on ``faces``), made once per
    analysis: every key and axis-sign pattern a scan reads reads that same array, and its
    smoothing was most of the trend's cost for a suspect that matches nothing
    (bench/scan/RESULTS.md, "Smoothing the own pose once"). Kept with the analysis, so it goes
    when the suspect's analysis does."""
    made: list[tuple[np.ndarray, np.ndarray, Smoothed]]
    made = analysis.__dict__.setdefault("_banded_own" if taubin else "_smoothed_own", [])
    for u_made, faces_made, out in made:
        if u_made is u and (faces_made is faces or np.array_equal(faces_made, faces)):
            return out  # (faces in Fortran order come as a fresh C-order copy per key)
    out = taubin_smooth(u, faces) if taubin else smooth(u, faces)
    made.append((u, faces, out))
    return out


def _own_smoothing(
    analysis: RobustAnalysis, pose_u: np.ndarray, u: np.ndarray, faces: np.ndarray,
    taubin: bool = False,
) -> Callable[[], Smoothed] | None:
    """For :func:`read_pose`: :func:`smoothed_own` of the samples ``u`` on ``faces`` when the
    hypothesis read the own pose (``pose_u``, before :func:`samples`, is the analysis's own
    coordinates: then ``u`` and ``faces`` are arrays the analysis keeps); None otherwise."""
    if pose_u is not analysis.own_coordinates:
        return None
    return lambda: smoothed_own(analysis, u, faces, taubin)


def extract_all(analysis: RobustAnalysis, key: AssetKey) -> list[tuple[str, SoftBits]]:
    """Soft bits under every pose hypothesis :func:`pose_hypotheses` keeps (none if no pose
    fills the key's table)."""
    key = read_key(key)
    faces = c_order(analysis.mesh.faces)
    reader = reader_of(key)
    out = []
    for name, pose_u, area, signs in pose_hypotheses(analysis, key, reader):
        u, split_faces, split_area = samples(analysis, key, pose_u, faces, area)
        smoothed = _own_smoothing(analysis, pose_u, u, split_faces)
        out.append((name, read_pose(u, split_faces, key, reader, split_area, signs, smoothed,
                                    quantisation.analysis_grid(analysis))))
    return out


def _nothing_read(n_bits: int) -> SoftBits:
    """Every bit erased: what a suspect that fills no pose of the key's table gives."""
    return SoftBits(np.zeros(n_bits), np.ones(n_bits, bool), np.zeros(n_bits, np.int64))


def extract(analysis: Analysis, key: AssetKey) -> SoftBits:
    """Blind read-out under the most confident pose (mean |z|: a reading off the lattice
    scatters, an aligned one sits near the coset centres); every bit erased if no pose fills
    the key's table."""
    readings = extract_all(own(analysis), key)
    if not readings:
        return _nothing_read(key.n_bits)
    return max(readings, key=lambda item: np.mean(np.abs(item[1].z)))[1]


def detect(
    analysis: Analysis,
    key: AssetKey,
    codewords: dict[str, np.ndarray],
    n_candidates: int,
    stop_below: float | None = None,
    in_original_frame: bool = False,
    colluders: int = DEFAULT_COLLUDERS,
) -> dict[str, MatchScore]:
    """Best score of each owner over the pose hypotheses, Bonferroni-corrected for all
    ``pose_count`` of them whether tried or not; with ``stop_below``, the poses after the first
    whose best owner reaches that probability are not tried (the bound stays valid: it already
    counts them). ``in_original_frame``: the suspect's vertices are already in its original's
    frame (registered to it): read that one pose only, corrected for ``n_candidates`` alone.
    Each owner is also scored as one of 2..``colluders`` customers who averaged their copies
    (:mod:`.collusion`; the correction counts those hypotheses; 1: the single-owner score
    alone). Blind, an informed key's pose is also read with the Taubin trend
    (:func:`read_pose_hypotheses`) when its ordinary reading leaves every owner above
    ``stop_below`` (always without it), each reading corrected by :func:`trend_factors` (which
    counts the trend readings whether read or not, so the gate may read the codewords).
    :func:`meshmark.core.robust.evidence.read_cells` reproduces every score."""
    mine, key = own(analysis), read_key(key)
    faces = c_order(mine.mesh.faces)
    poses = 1 if in_original_frame else pose_count(mine)
    tries = n_candidates * poses
    ordinary, banded = trend_factors(key, tries, poses) if not in_original_frame else (tries, None)
    reader = reader_of(key)
    owners = list(codewords)
    expected = np.array([codewords[o] for o in owners], bool).reshape(len(owners), key.n_bits)
    best: dict[str, MatchScore] = {}

    def keep(soft: SoftBits, factor: int) -> bool:
        """Each owner's better score; True once the best owner reaches ``stop_below``."""
        for owner, s in zip(owners, owner_scores(soft, expected, owners, factor, colluders),
                            strict=True):  # fmt: skip
            if owner not in best or s.log10_false_alarm < best[owner].log10_false_alarm:
                best[owner] = s
        return (stop_below is not None and bool(best)
                and min(s.false_alarm_probability for s in best.values()) <= stop_below)

    grid = quantisation.analysis_grid(mine)
    hypotheses = (original_frame_hypothesis(mine, key) if in_original_frame
                  else pose_hypotheses(mine, key, reader))  # fmt: skip
    for _, pose_u, area, signs in hypotheses:
        u, split_faces, split_area = samples(mine, key, pose_u, faces, area)
        smoothed = _own_smoothing(mine, pose_u, u, split_faces)
        soft, band = read_pose_hypotheses(
            u, split_faces, key, reader, split_area, signs, smoothed,
            _own_smoothing(mine, pose_u, u, split_faces, taubin=True), grid,
        )
        if keep(soft, ordinary):
            break
        if banded is not None and band is not None:
            other = band()
            if other is not None and keep(other, banded):
                break
    if not best and owners:  # no pose fills the key's table: nothing of the mark to compare
        nothing = owner_scores(_nothing_read(key.n_bits), expected, owners, ordinary, colluders)
        best = dict(zip(owners, nothing, strict=True))
    return best
