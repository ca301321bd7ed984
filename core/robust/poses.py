"""The pose hypotheses a suspect is read in: fixed by the suspect alone, each counted in the
Bonferroni correction, and the samples each is read on.

The original's pose as stored in the key (copies cropped or decimated in place), the suspect's
own canonical pose under the axis-sign patterns its skew leaves ambiguous (re-posed copies), and
axis rescalings estimated from the covariance (non-uniformly scaled copies). A key reads only the
hypotheses that could carry its mark (docs/DESIGN.md, "Pose hypotheses"). A suspect much coarser
than its original is read on split faces (:mod:`meshmark.core.quadrature`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from meshmark.core import kernels
from meshmark.core.canonical import ambiguous_sign_patterns, undo_axis_scaling
from meshmark.core.keys import AssetKey
from meshmark.core.quadrature import levels_for
from meshmark.core.robust.analysis import RobustAnalysis, c_order
from meshmark.core.robust.cells import Reader, filled, filled_twice
from meshmark.core.robust.key import fill_record, read_key, stored_pose

SAME_POSE = 1e-3  # in QIM steps: pose hypotheses whose coordinates differ less read the same
FLIP_KEEP = 0.95  # an axis-sign pattern is read if its cells hold this much of the best's area
FILL_GATE = 0.9  # a pose is read if it fills the key's table this much as the original did

# (name, canonical coordinates u, their samples' weights, axis signs to read u with or None)
Hypothesis = tuple[str, np.ndarray, np.ndarray, np.ndarray | None]


def pose_count(analysis: RobustAnalysis) -> int:
    """How many pose hypotheses :func:`pose_hypotheses` may yield for this suspect."""
    return 1 + len(ambiguous_sign_patterns(analysis.pose)) + 2


def pose_hypotheses(
    analysis: RobustAnalysis, key: AssetKey, reader: Reader | None = None
) -> Iterator[Hypothesis]:
    """The suspect's pose hypotheses worth reading under ``key``, most likely first (a leak
    usually keeps the delivered coordinates), each as (name, u, area, signs): read the canonical
    coordinates ``u * signs`` (``signs`` None: ``u``; :func:`~meshmark.core.robust.read_pose`
    reads an axis-sign pattern of the own pose without copying it), with ``area`` their samples'
    weights. Coordinates are computed only for the hypotheses considered.

    :func:`pose_count` counts every hypothesis for the correction, so skipping some only raises
    the least probability. Three kinds are not read, which changes no score that could name an
    owner (the measurements behind each rule: docs/DESIGN.md, "Pose hypotheses"):

    * a hypothesis within ``SAME_POSE`` QIM steps of one already considered, at every vertex: it
      would read the same votes. Each hypothesis is an affine map of the suspect's centred
      vertices, so the bound |du| <= |dA| max|v - c| + |dt| decides without a pass;
    * with ``reader``, an axis-sign pattern of the own pose whose windowed area in the key's
      cells is below ``FLIP_KEEP`` of the best pattern's: in the right pattern the surface lies
      in the cells the original filled, in a wrong one only where a flipped surface crosses them;
    * with ``reader`` and a key that recorded how its original filled the table, a hypothesis
      that fills it less than ``FILL_GATE`` as well by both of :func:`cells.filled`'s measures
      (a cropped copy keeps the fraction, a copy in a larger scene the area), taken on the
      suspect's vertices and, for a suspect much coarser than its original, also on the split
      faces the pose is read on (:func:`samples`): the pose is read if either passes, since each
      can fall short for a correct pose (a coarse mesh's few vertices miss cells its flat faces
      cross; split faces are chords that leave a curved surface's small cells: why, in
      bench/paper/FILL_GATE.md). Neither is a probability: :func:`pose_count` is unchanged.
    """
    key = read_key(key)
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

    faces = c_order(analysis.mesh.faces)
    record = fill_record(key) if reader is not None else None

    def passes(fill: tuple[float, float]) -> bool:
        assert record is not None
        return fill[0] >= FILL_GATE * record[0] or fill[1] >= FILL_GATE * record[1]

    def fills_split(u: np.ndarray, signs: np.ndarray | None, levels: int) -> bool:
        assert reader is not None
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        split = analysis.refined(levels)  # the split faces the pose is read on (samples())
        u = (analysis.refined_own(levels)[0] if u is analysis.own_coordinates
             else split.apply(u))  # fmt: skip
        return passes(filled(u, split.faces, cells))

    def fills(
        u: np.ndarray,
        signs: np.ndarray | None = None,
        weights: np.ndarray | None = None,
        face_area: np.ndarray | None = None,
        levels: int = 0,
    ) -> bool:
        if record is None or reader is None:
            return True
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        if weights is None and face_area is not None:
            weights = kernels.vertex_areas(faces, face_area, len(u))
        if passes(filled(u, faces, cells, weights)):  # on the suspect's own vertices
            return True
        return levels > 0 and fills_split(u, signs, levels)

    def levels_of(area: np.ndarray) -> int:
        return refinement_levels(analysis, key, area) if record is not None else 0

    F = original.frame.T
    if fresh(F, (own.origin - original.origin) @ F):
        u = original.coordinates(V)
        face_area = kernels.face_areas(u, faces)
        if fills(u, face_area=face_area, levels=levels_of(face_area / 3.0)):
            yield "in-place", u, face_area / 3.0, None
    flips = ambiguous_sign_patterns(own)
    gates: list[bool | None] = [None] * len(flips)  # the fill gate, where already measured
    if reader is not None and len(flips) > 1:
        u = analysis.own_coordinates
        if record is None:
            area = [filled(u, faces, reader.cells.flipped(s), analysis.weights)[0] for s in flips]
        else:  # the ranking's pass also measures the gate (bitwise the fills call it saves)
            area, gates = [], []
            for s in flips:
                (a, _), (g_area, g_fraction) = filled_twice(
                    u, faces, reader.cells.flipped(s), analysis.weights, analysis.own_vertex_area
                )
                area.append(a)
                gates.append(passes((g_area, g_fraction)))
        order = np.argsort(area)[::-1]
        keep = [i for i in order if area[i] >= FLIP_KEEP * area[order[0]]]
        flips, gates = [flips[i] for i in keep], [gates[i] for i in keep]
    own_levels = levels_of(analysis.own_sample_area) if flips else 0
    for signs, gate in zip(flips, gates, strict=True):
        if fresh(own.frame.T * signs, np.zeros(3)) and (
            fills(analysis.own_coordinates, signs, analysis.own_vertex_area, None, own_levels)
            if gate is None
            else gate or (own_levels > 0 and fills_split(analysis.own_coordinates, signs,
                                                         own_levels))  # fmt: skip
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
                if fills(u, face_area=face_area, levels=levels_of(face_area / 3.0)):
                    yield name, u, face_area / 3.0, None


def original_frame_hypothesis(analysis: RobustAnalysis, key: AssetKey) -> Iterator[Hypothesis]:
    """The one hypothesis of a suspect already put in its original's frame (registered to the
    original by the caller): the key's stored pose, read without the fill gate (a registered
    part of the original fills only its share of the table). One hypothesis: the caller counts
    it as one test in the correction."""
    key = read_key(key)
    u = stored_pose(key).coordinates(analysis.mesh.vertices)
    face_area = kernels.face_areas(u, c_order(analysis.mesh.faces))
    yield "registered", u, face_area / 3.0, None


def refinement_levels(
    analysis: RobustAnalysis, key: AssetKey, area: np.ndarray | None = None
) -> int:
    """Splits that bring the suspect's faces near its original's size, with the suspect's face
    size taken in the pose whose sample weights are ``area`` (default: the own pose); 0 for a key
    that did not record the original's size."""
    n_faces = len(analysis.mesh.faces)
    scale = (analysis.sample_scale if area is None
             else float(np.sqrt(3.0 * np.sum(area) / max(n_faces, 1))))  # fmt: skip
    return levels_for(scale, float(read_key(key).params["sample_scale"]), n_faces)


def samples(
    analysis: RobustAnalysis, key: AssetKey, u: np.ndarray, faces: np.ndarray, area: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(coordinates, faces, sample weights or None) to read a pose hypothesis with: split
    faces for a suspect much coarser, in this pose, than the key's original (``area``: the
    hypothesis's sample weights, as :func:`pose_hypotheses` yields them)."""
    levels = refinement_levels(analysis, key, area)
    if levels == 0:
        return u, faces, area
    if u is analysis.own_coordinates:
        own_u, own_area = analysis.refined_own(levels)
        return own_u, analysis.refined(levels).faces, own_area
    split = analysis.refined(levels)
    return split.apply(u), split.faces, None
