"""Where one owner's mark was read on a suspect, cell by cell: what an evidence report draws."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core import kernels
from meshmark.core.keys import AssetKey
from meshmark.core.profile import Analysis
from meshmark.core.robust import informed, quantisation
from meshmark.core.robust.analysis import c_order, own, sample_area
from meshmark.core.robust.cells import reader_of
from meshmark.core.robust.collusion import (
    DEFAULT_COLLUDERS,
    hypothesis_factor,
    owner_scores,
    residual,
)
from meshmark.core.robust.key import read_key, stored_pose
from meshmark.core.robust.poses import (
    original_frame_hypothesis,
    pose_count,
    pose_hypotheses,
    samples,
)
from meshmark.core.robust.reading import (
    SOFT_SCALE,
    pose_statistics,
    read_pose_hypotheses,
    smoothing_trend,
    taubin_trend,
    trend_factors,
)
from meshmark.core.statistics import MatchScore, SoftBits


@dataclass(frozen=True)
class CellReading:
    """Where one owner's mark was read on a suspect, cell by cell (for an evidence report).

    ``pose`` the hypothesis read (the one that gives the owner's codeword its best score);
    ``coordinates`` (n, 3) the suspect's vertices in the key's canonical frame under that pose;
    ``axis_scale`` (3,) the original's standard deviation along each canonical axis
    (``coordinates * axis_scale`` is the suspect undistorted, in the original's units);
    ``soft`` the pose's :func:`read_pose` (or its Taubin-trend reading); ``score`` the owner's
    score (``detect``'s); ``scored`` the reading that score compares with the owner's codeword
    (``soft``, or under a colluder hypothesis ``soft`` less the other colluders' share:
    :func:`.collusion.residual`);
    ``tries`` the factor its exact tail is multiplied by (candidates x :func:`pose_count`, over
    the hypothesis's share of the budget: :func:`.collusion.hypothesis_factor`); per table cell
    (c,): ``centres`` (c, 3) canonical, ``cell_bits`` the bit it carries, ``reliability`` in
    [0, 1] (0: not read), ``vote`` in [-3, 3] (positive reads bit 1), ``contribution`` each
    cell's share of its bit's z (they sum to ``soft.z`` per bit, blind or informed);
    ``expected`` (n_bits,) bool the owner's codeword; ``vertex_cell`` (n,) the table cell of
    each vertex (-1: in none); ``taubin``: the pose was read with the Taubin trend
    (:func:`.reading.read_pose_hypotheses`; ``tries`` then counts that hypothesis's share).
    """

    pose: str
    coordinates: np.ndarray
    axis_scale: np.ndarray
    soft: SoftBits
    score: MatchScore
    scored: SoftBits
    tries: int
    centres: np.ndarray
    cell_bits: np.ndarray
    reliability: np.ndarray
    vote: np.ndarray
    contribution: np.ndarray
    expected: np.ndarray
    vertex_cell: np.ndarray
    taubin: bool = False

    @property
    def agreement(self) -> np.ndarray:
        """(c,) in [-1, 1]: how far each read cell's vote agrees with the owner's bit."""
        sign = np.where(self.expected[self.cell_bits], 1.0, -1.0)
        return sign * self.vote / SOFT_SCALE


def read_cells(
    analysis: Analysis,
    key: AssetKey,
    codewords: dict[str, np.ndarray],
    owner: str,
    n_candidates: int = 1,
    stop_below: float | None = None,
    in_original_frame: bool = False,
    colluders: int = DEFAULT_COLLUDERS,
) -> CellReading | None:
    """The reading :func:`detect` (same arguments) scores best for ``owner``, cell by cell: the
    same poses in the same order, the same hypotheses, the same early stop, so its score is the
    one ``detect`` returned (tested). None for a suspect no pose of the key's table fills. The
    cells' votes sum to the pose's :func:`read_pose` z (tested)."""
    mine, key = own(analysis), read_key(key)
    faces = c_order(mine.mesh.faces)
    poses = 1 if in_original_frame else pose_count(mine)
    tries = n_candidates * poses
    ordinary, banded = trend_factors(key, tries, poses) if not in_original_frame else (tries, None)
    reader = reader_of(key)
    owners = list(codewords)
    expected = np.array([codewords[o] for o in owners], bool).reshape(len(owners), key.n_bits)
    index = owners.index(owner)
    best = None
    least = np.inf
    grid = quantisation.analysis_grid(mine)
    hypotheses = (original_frame_hypothesis(mine, key) if in_original_frame
                  else pose_hypotheses(mine, key, reader))  # fmt: skip
    for name, u, area, signs in hypotheses:
        su, split_faces, sarea = samples(mine, key, u, faces, area)
        soft, band = read_pose_hypotheses(su, split_faces, key, reader, sarea, signs, grid=grid)
        readings = [(soft, ordinary, False)]
        for soft, count, taubin in readings:  # the ordinary reading, then (as detect) the trend's
            scores = owner_scores(soft, expected, owners, count, colluders)
            if best is None or scores[index].log10_false_alarm < best[0].log10_false_alarm:
                best = (scores[index], name, u, su, split_faces, sarea, signs, soft, count,
                        taubin)  # fmt: skip
            least = min(least, *(s.false_alarm_probability for s in scores))
            if stop_below is not None and least <= stop_below:
                break
            if not taubin and banded is not None and band is not None:  # as detect
                other = band()
                if other is not None:
                    readings.append((other, banded, True))
        else:
            continue
        break
    if best is None:
        return None
    score, name, u, su, split_faces, sarea, signs, soft, count, taubin = best
    others = [owners.index(o) for o in score.colluders]
    factor = hypothesis_factor(count, len(owners), colluders, len(others) + 1)
    cells = reader.cells if signs is None else reader.cells.flipped(signs)
    su = np.ascontiguousarray(su, np.float64)
    sarea = sample_area(su, split_faces) if sarea is None else sarea
    W, S, extra = pose_statistics(su, split_faces, sarea, cells, grid,
                                  reader.offsets is not None)  # as read_pose reads them
    reference = float(key.params["reference_cell_area"])
    reliability = np.clip(W / reference, 0.0, 1.0)
    reliability[reference * key.params["min_cell_weight"] > W] = 0.0
    if reader.offsets is not None:  # informed reading: a cell's z share is its LLR / 2
        usable = reference * float(key.params["min_cell_weight"]) <= W  # as read_pose
        def trend() -> np.ndarray:  # as read_pose (the Taubin-trend reading: its trend)
            return (taubin_trend if taubin else smoothing_trend)(su, split_faces, cells, S)

        contribution = informed.Z_SCALE * informed.cell_llr(
            S, W, reader.offsets, reader.dither, key.params, usable, trend, extra
        )
        vote = SOFT_SCALE * np.tanh(contribution)  # tanh(LLR / 2): the cell's expected +-1
    else:
        phase = S / float(key.params["qim_step"]) - reader.dither
        vote = -SOFT_SCALE * np.cos(2.0 * np.pi * phase)
        den = np.sqrt(np.bincount(reader.table_bits, reliability**2, key.n_bits))
        bit_den = den[reader.table_bits]
        share = reliability * vote / np.where(bit_den > 0, bit_den, 1.0)
        contribution = np.where(bit_den > 0, share, 0.0)
    vertex_cell, _ = kernels.vertex_cells(
        np.ascontiguousarray(u, np.float64), cells.M, cells.offset, cells.index
    )
    coordinates = u if signs is None else u * signs
    return CellReading(
        pose=name,
        coordinates=np.asarray(coordinates, np.float64),
        axis_scale=1.0 / np.linalg.norm(stored_pose(key).frame, axis=1),
        soft=soft,
        score=score,
        scored=residual(soft, expected, others),
        tries=int(round(factor)),
        centres=reader.cells.centres.copy(),
        cell_bits=reader.table_bits.copy(),
        reliability=reliability,
        vote=vote,
        contribution=contribution,
        expected=expected[index],
        vertex_cell=vertex_cell,
        taubin=taubin,
    )
