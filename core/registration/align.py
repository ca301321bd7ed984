"""Registration of a suspect to one reference: hypotheses from descriptor correspondences in
every view of the suspect, refined by trimmed ICP, kept if they explain enough of the reference.

A suspect that is not the asset gives correspondences that agree on nothing: RANSAC finds no
hypothesis and nothing is refined. Each alignment returned is one more candidate in the scan's
false-alarm correction, so only distinct, well-supported ones are returned.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.registration import features, icp, ransac, roughness, symmetric
from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import LADDER, Reference
from meshmark.core.registration.suspect import SuspectFeatures

SCALE_TOLERANCE = 1.2  # a view's hypotheses have scales within this factor of its own
AFFINE_TOLERANCE = 1.15  # whitened views have the same size
AFFINE_PAIRS = 400  # the whitened view's correspondences (one view: it can afford more)
AFFINE_TRIALS = 400
INLIER_RADIUS = 2.0  # keypoint inlier distance, in reference voxels
MIN_SIDE = 3.0  # shortest side of a RANSAC triangle, in reference voxels
REFINED = 12  # similarity hypotheses refined per reference (the best of each view and size level),
# the best supported first: a wrong one is dropped after the refinement's first cheap stage
RUNNER_UP_SUPPORT = 2 * ransac.MIN_INLIERS  # support of a runner-up hypothesis refined when
# every best one failed (a choice, not derived: its supports are in bench/leaks/SCENE_CROPS.md)
REFINED_AFFINE = 2  # whitened-view hypotheses refined besides
MIN_COVERAGE = 0.25  # fraction of the reference's points an alignment must explain
MAX_RMSE = 0.004  # its point-to-plane residual, in reference radii, over the best TRIMMED of
TRIMMED = 0.95  # the pairs: where a crop sits on a scene's ground the few pairs at the contact
# (within the refinement's match distance, normals agreeing) would otherwise dominate it
ROUGH_FACTOR = 2.0  # a noisy suspect's residual may be this multiple of its own roughness at the
# points the alignment reached (a clean point against a noisy face's plane, vs a noisy point
# against a smooth local plane: the right alignment's is 1.3-1.6 times it, bench/leaks/GATE.md)
ROUGH_CEILING = 0.5 * icp.MATCH * VOXEL / np.sqrt(3.0)  # but at most half the residual of pairs
# unrelated but within the refinement's match distance (uniform in it): a wrong alignment's
SAME = 2.0  # alignments whose images of the reference differ less (voxels) are one
SAME_START = 8.0  # a hypothesis this near (voxels) an alignment already refined is not refined
MAX_STRETCH = 4.5  # largest ratio of per-axis scales an axis-scaled alignment may have
ROTATION_STARTS = 96  # rotations of the whitened suspect tried when no hypothesis explains the
# reference (a stretched whole whose whitened keypoints did not repeat), ranked by how near the
# whitened reference's probe lands on the whitened suspect; the nearest few are refined
ROTATIONS_REFINED = 8
ROTATIONS_CONTINUED = 4  # of those, refined past the first ICP stage: the most present after
# it (the first accepted rotation ranked 1st or 3rd of 8 by it in the 9 leaks of blob, box and
# rounded_box, seeds 0-1, registered this way, bench/leaks/SCAN_COST.md); the rest cost a
# first stage each
ROTATIONS_RANKED = 24  # re-ranked on the whole probe after a first ranking on a quarter of it
ROTATION_PROBE = 400  # reference points in the ranking
OVERLAP_SAMPLES = 4000


@dataclass(frozen=True, eq=False)
class Alignment:
    """``matrix`` (4, 4) affine map from suspect coordinates to the original's frame;
    ``overlap`` the fraction of the suspect's sample the reference explains; ``rmse`` the
    residual after refinement (reference radii, the best ``TRIMMED`` of the pairs);
    ``coverage`` the fraction of the reference's points present in the suspect; ``model``
    'similarity' or 'axes' (per-axis scales)."""

    matrix: np.ndarray
    overlap: float
    rmse: float
    coverage: float = 0.0
    model: str = "similarity"


def _candidates(
    reference: Reference, suspect: SuspectFeatures, runners_up: list | None = None
) -> list[tuple[int, np.ndarray, bool]]:
    """(support, suspect -> reference matrix, per-axis model) of every RANSAC hypothesis: the
    best of each view, size level and correspondence set; the others RANSAC kept are appended
    to ``runners_up`` (when given) as (support, matrix). Found once per (reference, suspect)
    and kept on the suspect: :func:`register` and :func:`runners_up` ask for the same seeded
    hypotheses."""
    memo = suspect.__dict__.setdefault("_hypotheses", {})
    entry = memo.get(id(reference))
    if entry is None or entry[0] is not reference:  # the reference held: its id stays its own
        others: list[tuple[int, np.ndarray]] = []
        entry = memo[id(reference)] = (reference, _hypotheses(reference, suspect, others), others)
    if runners_up is not None:
        runners_up += entry[2]
    return list(entry[1])


def _hypotheses(
    reference: Reference, suspect: SuspectFeatures, runners_up: list
) -> list[tuple[int, np.ndarray, bool]]:
    """:func:`_candidates`, found."""
    h = VOXEL * reference.radius
    out: list[tuple[int, np.ndarray, bool]] = []
    levels = np.asarray(reference.keypoint_level)
    rotations = symmetric.rigid_rotations(reference.symmetries)
    for index, view in enumerate(suspect.views):
        for level in range(len(LADDER)):
            rows = np.flatnonzero(levels == level)
            for i_s, i_r in features.correspondences(view.descriptors, view.wide,
                                                     *reference.descriptors_of(rows)):
                target = reference.keypoints[rows[i_r]].astype(np.float64)
                i_s, target = symmetric.widen(i_s, target, rotations)
                hyps = ransac.ransac(view.keypoints[i_s], target, i_s,
                                     reference.level_size(level) / view.size, SCALE_TOLERANCE,
                                     INLIER_RADIUS * h, MIN_SIDE * h, seed=index)  # fmt: skip
                out += [(hp.support, hp.matrix, False) for hp in hyps[:1]]  # the best of each
                runners_up += [(hp.support, hp.matrix) for hp in hyps[1:]]
    aff = suspect.affine
    if aff is not None and len(reference.affine_keypoints):
        hw = VOXEL * np.sqrt(3.0)
        i_s, i_r = ransac.correspondences(aff.descriptors, reference.affine_descriptors,
                                          AFFINE_PAIRS)  # fmt: skip
        target = reference.affine_keypoints[i_r].astype(np.float64)
        hyps = ransac.ransac(aff.keypoints[i_s], target, i_s, 1.0, AFFINE_TOLERANCE,
                             INLIER_RADIUS * hw, MIN_SIDE * hw, seed=99,
                             trials=AFFINE_TRIALS)  # fmt: skip
        to_white = np.eye(4)
        to_white[:3, :3] = suspect.whitening
        to_white[:3, 3] = -suspect.whitening @ suspect.centre
        from_white = np.eye(4)
        from_white[:3, :3] = np.linalg.inv(reference.whitening)
        from_white[:3, 3] = reference.centre
        out += [(hp.support, from_white @ hp.matrix @ to_white, True) for hp in hyps]
    similar = sorted((c for c in out if not c[2]), key=lambda c: -c[0])[:REFINED]
    stretched = sorted((c for c in out if c[2]), key=lambda c: -c[0])[:REFINED_AFFINE]
    return sorted(similar + stretched, key=lambda c: -c[0])


def register(
    reference: Reference, suspect: SuspectFeatures, *, max_alignments: int = 3
) -> list[Alignment]:
    """At most ``max_alignments`` distinct alignments of ``suspect`` to ``reference``, the one
    explaining most of the reference first; [] when none explains ``MIN_COVERAGE`` of it within
    ``MAX_RMSE``. When no descriptor hypothesis does, rotations of the whitened suspect are
    tried (:func:`whitened_starts`); :func:`register_in_place` is the last resort."""
    h = VOXEL * reference.radius
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    fits: list[tuple[icp.Fit, bool]] = []
    refused: list[tuple[np.ndarray, bool]] = []
    others: list[tuple[int, np.ndarray]] = []
    starts = [(m, axes) for _, m, axes in _candidates(reference, suspect, others)]
    starts += [(_as_similarity(m, reference), False) for m, axes in starts if axes]
    _refine_all(reference, suspect, starts, fits, probe, h, refused=refused)
    if not fits and others:
        _refine_all(reference, suspect, _runners_up(reference, starts, others, probe), fits,
                    probe, h, refused=refused)  # fmt: skip
    if not fits:
        _refine_all(reference, suspect, whitened_starts(reference, suspect), fits, probe, h,
                    continued=ROTATIONS_CONTINUED, refused=refused)  # fmt: skip
    return _kept(reference, fits, max_alignments, suspect)


def runners_up(reference: Reference, suspect: SuspectFeatures) -> list[Alignment]:
    """The alignments refined from RANSAC's runners-up (:func:`_runners_up`) supported at
    least as well as the least supported hypothesis :func:`register` refined, refined and
    gated as its starts are; for a caller whose readings of what :func:`register` accepted
    named nobody. :func:`register` refines runners-up only when every best hypothesis failed
    and only above ``RUNNER_UP_SUPPORT``; a wrong best hypothesis that passes the gates (half a
    stepped block laid on another step) then hides a runner-up as supported as it that is
    the true pose (bench/leaks/LEAKS_S14.md)."""
    h = VOXEL * reference.radius
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    others: list[tuple[int, np.ndarray]] = []
    found = _candidates(reference, suspect, others)
    if not found:
        return []
    least = min(support for support, _, _ in found)
    starts = [(m, axes) for _, m, axes in found]
    fits: list[tuple[icp.Fit, bool]] = []
    _refine_all(reference, suspect, _runners_up(reference, starts, others, probe, least), fits,
                probe, h)  # fmt: skip
    return [_alignment(reference, suspect, fit, axes) for fit, axes in fits]


def _as_similarity(m: np.ndarray, reference: Reference) -> np.ndarray:
    """The similarity start (suspect -> reference matrix) nearest the per-axis start ``m``: its
    rotation and the image of the reference's centre, one scale (the geometric mean). A
    whitened-view hypothesis is affine because the view is, not because the copy was
    stretched: a crop's whitening is not the original's, and refined with per-axis scales
    only, from a start near a crop's true pose, the fit can stretch the crop over more of the
    original and stop there; refined as a similarity too, it can also reach the unstretched
    pose, and ``_kept`` (:func:`_dominated`) ranks the two (bench/leaks/LEAKS_S14.md)."""
    a = icp.AxisMap.from_matrix(np.linalg.inv(np.asarray(m, np.float64)), reference.centre)
    one = np.full(3, float(np.cbrt(np.prod(a.scales))))
    return np.linalg.inv(icp.AxisMap(a.rotation, one, a.centre, a.offset).matrix())


def _runners_up(
    reference: Reference,
    starts: list[tuple[np.ndarray, bool]],
    others: list[tuple[int, np.ndarray]],
    probe: np.ndarray,
    least: int = RUNNER_UP_SUPPORT,
) -> list[tuple[np.ndarray, bool]]:
    """(suspect -> reference matrix, False) of the RANSAC hypotheses that were not the best of
    their view, size level and correspondence set, most supported first, each at least
    ``SAME_START`` voxels from every start already refined and from one another, at most
    ``REFINED``, each supported by at least ``least`` keypoints. When every best
    one failed, the right pose can be a runner-up: on half a box the best of each list is one
    wrong pose found several times (bench/leaks/SCENE_CROPS.md)."""
    h = VOXEL * reference.radius
    taken = [np.asarray(m, np.float64) for m, _ in starts]
    out: list[tuple[np.ndarray, bool]] = []
    for support, m in sorted(others, key=lambda c: -c[0]):
        if support < least:
            break
        image = _back(m, probe)
        unit = float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))  # suspect -> reference: 1 / unit
        if any(np.max(np.linalg.norm(image - _back(t, probe), axis=1)) * unit < SAME_START * h
               for t in taken):  # fmt: skip
            continue
        taken.append(m)
        out.append((m, False))
        if len(out) >= REFINED:
            break
    return out


def _back(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` of the reference mapped into the suspect's frame by the inverse of ``m``."""
    inv = np.linalg.inv(np.asarray(m, np.float64))
    return points @ inv[:3, :3].T + inv[:3, 3]


def register_in_place(
    reference: Reference, suspect: SuspectFeatures, *, max_alignments: int = 3
) -> list[Alignment]:
    """As :func:`register`, from the suspect where it lies only (:func:`_in_place_starts`: a
    copy cropped and stretched without being moved). The caller's last resort, once every
    other registration found nothing: on a box or a noisy copy an in-place start can fit a
    wrong part and would take the place of a right alignment found otherwise (TABLE9.md)."""
    h = VOXEL * reference.radius
    X = np.asarray(reference.points, np.float64)
    fits: list[tuple[icp.Fit, bool]] = []
    _refine_all(reference, suspect, _in_place_starts(reference, suspect), fits,
                X[:: max(1, len(X) // 100)], h)  # fmt: skip
    return _kept(reference, fits, max_alignments, suspect)


def _kept(
    reference: Reference,
    fits: list[tuple[icp.Fit, bool]],
    max_alignments: int,
    suspect: SuspectFeatures,
) -> list[Alignment]:
    """The distinct fits, the one explaining most of the reference first, except that an
    axis-scaled fit some similarity fit dominates (:func:`_dominated`) comes after every fit
    none dominates."""
    h = VOXEL * reference.radius
    X = np.asarray(reference.points, np.float64)
    fits.sort(key=lambda f: -f[0].coverage)
    found = [_alignment(reference, suspect, fit, axes) for fit, axes in fits]
    order = sorted(range(len(fits)), key=lambda i: _dominated(found[i], found))  # stable
    kept: list[int] = []
    for i in order:
        fit = fits[i][0]
        image = fit.map.apply(X)
        unit = float(np.cbrt(abs(np.linalg.det(fit.map.linear))))
        if any(np.max(np.linalg.norm(image - fits[k][0].map.apply(X), axis=1)) < SAME * h * unit
               for k in kept):  # fmt: skip
            continue
        kept.append(i)
        if len(kept) >= max_alignments:
            break
    return [found[i] for i in kept]


def _dominated(alignment: Alignment, others: list[Alignment]) -> bool:
    """Whether ``alignment`` is axis-scaled and some similarity alignment among ``others``
    explains at least as much of the suspect (overlap) with a residual no larger. The per-axis
    model contains the similarity; its extra freedom lets part of a cuboid-like original be
    stretched over more of it (half a box laid over three quarters of the box), which raises
    its coverage of the reference, not its explanation of the suspect. Coverage is therefore
    not comparable between the two models, and such a fit must not push the similarity fit
    that explains the whole suspect out of the alignments kept (bench/leaks/LEAKS_S14.md)."""
    return alignment.model == "axes" and any(
        o.model == "similarity" and o.overlap >= alignment.overlap and o.rmse <= alignment.rmse
        for o in others
    )


def refined(
    reference: Reference, suspect: SuspectFeatures, starts: list[tuple[np.ndarray, bool]]
) -> list[Alignment]:
    """The alignments :func:`register` would accept from ``starts`` (suspect -> reference
    matrix, per-axis model), each refined and gated as its own starts are, nearly equal starts
    refined once; [] when none passes."""
    X = np.asarray(reference.points, np.float64)
    fits: list[tuple[icp.Fit, bool]] = []
    _refine_all(reference, suspect, starts, fits, X[:: max(1, len(X) // 100)],
                VOXEL * reference.radius)  # fmt: skip
    return [_alignment(reference, suspect, fit, axes) for fit, axes in fits]


def _refine_all(
    reference: Reference,
    suspect: SuspectFeatures,
    starts: list[tuple[np.ndarray, bool]],
    fits: list[tuple[icp.Fit, bool]],
    probe: np.ndarray,
    h: float,
    continued: int | None = None,
    refused: list[tuple[np.ndarray, bool]] | None = None,
) -> None:
    """Refine each start (suspect -> reference matrix, per-axis model) not near a fit already
    in ``fits``; append those that pass the coverage, residual and stretch gates.
    ``continued``: every start's first ICP stage is run, and only the ``continued`` most
    present after it are refined further (the rest are dropped, in their order).
    ``refused``: (the probe's image, per-axis model) of the refinements that ran every ICP
    stage and were refused by a gate; a start near one of them is that refused alignment found
    again and is skipped as a start near an accepted one is (the same test, the same
    ``SAME_START``), and each refusal of this call is appended. A similarity refusal does not
    stand for a per-axis start: an axis-scaled copy's similarity fit lands near the true pose
    and is refused for the stretch it cannot follow (bench/leaks/LEAKS_S12.md)."""
    maps = [(icp.AxisMap.from_matrix(np.linalg.inv(m), reference.centre), axes)
            for m, axes in starts]  # fmt: skip
    coarse: list[icp.Coarse | None] = [None] * len(maps)
    if continued is not None and len(maps) > continued:
        coarse = [icp.first_stage(reference.points, reference.normals, suspect.tree,
                                  suspect.sample.points, suspect.sample.normals, start, h, axes)
                  for start, axes in maps]  # fmt: skip
        order = sorted(range(len(maps)), key=lambda i: -coarse[i].presence)  # type: ignore[union-attr]
        kept = sorted(order[:continued])
        maps, coarse = [maps[i] for i in kept], [coarse[i] for i in kept]
    for (start, axes), first in zip(maps, coarse, strict=True):
        unit = float(np.cbrt(abs(np.linalg.det(start.linear))))
        image = start.apply(probe)
        if any(np.max(np.linalg.norm(image - f.map.apply(probe), axis=1)) < SAME_START * h * unit
               for f, _ in fits):  # fmt: skip
            continue  # the same alignment, found again from another view or size level
        barred = [image for image, by_axes in refused or () if by_axes or not axes]
        if barred and _near(start, probe, barred, h):
            continue  # a refused alignment, found again
        known = None if not barred else lambda m, b=barred: _near(m, probe, b, h)
        fit = icp.refine(reference.points, reference.normals, suspect.tree,
                         suspect.sample.points, suspect.sample.normals, start, h,
                         reference.radius, axes, first, known)  # fmt: skip
        accepted = _gated(reference, suspect, fit)
        if accepted is not None:
            fits.append((accepted, axes))
        elif refused is not None and np.isfinite(fit.rmse):  # every stage ran, then refused
            refused.append((fit.map.apply(probe), axes))


def _near(m: icp.AxisMap, probe: np.ndarray, images: list[np.ndarray], h: float) -> bool:
    """Whether ``m`` maps ``probe`` within ``SAME_START`` voxels (``h``, scaled by ``m``) of
    one of ``images``: a start of that alignment."""
    image = m.apply(probe)
    limit = SAME_START * h * float(np.cbrt(abs(np.linalg.det(m.linear))))
    return any(np.max(np.linalg.norm(image - r, axis=1)) < limit for r in images)


def _gated(reference: Reference, suspect: SuspectFeatures, fit: icp.Fit) -> icp.Fit | None:
    """``fit`` with its trimmed residual if it passes the coverage, stretch and residual
    gates, else None."""
    scales = fit.map.scales
    if not (fit.coverage >= MIN_COVERAGE and np.isfinite(fit.rmse)):
        return None
    if scales.max() > MAX_STRETCH * scales.min():
        return None
    rmse, rows = _trimmed_rmse(reference, suspect, fit)
    fit = replace(fit, rmse=rmse)
    if not fit.rmse <= max(MAX_RMSE, ROUGH_CEILING):
        return None  # above any gate the suspect's roughness could set: not worth measuring it
    if not fit.rmse <= _gate(reference, suspect, fit, rows):
        return None
    return fit


def _gate(
    reference: Reference, suspect: SuspectFeatures, fit: icp.Fit, rows: np.ndarray
) -> float:
    """The largest residual (reference radii) accepted for ``fit``: ``MAX_RMSE``, or for a
    rough suspect ``ROUGH_FACTOR`` times its roughness at the sample points ``rows`` the
    alignment reached (noise alone keeps the right alignment's residual above a fixed
    threshold), never above ``ROUGH_CEILING``."""
    if fit.rmse <= MAX_RMSE:
        return MAX_RMSE
    unit = float(np.cbrt(abs(np.linalg.det(fit.map.linear))))
    floor = _offsets(suspect).floor(rows, TRIMMED) / unit / reference.radius
    return max(MAX_RMSE, min(ROUGH_FACTOR * floor, ROUGH_CEILING))


def _trimmed_rmse(
    reference: Reference, suspect: SuspectFeatures, fit: icp.Fit
) -> tuple[float, np.ndarray]:
    """The point-to-plane residual (reference radii) of the best ``TRIMMED`` of the reference
    points ``fit`` found present, and the suspect sample points they were paired with."""
    X = np.asarray(reference.points, np.float64)[fit.present]
    if len(X) == 0:
        return float("inf"), np.zeros(0, np.int64)
    y = fit.map.apply(X)
    if fit.matched is not None:  # the refinement's own pairing: each present point's nearest
        idx = fit.matched[fit.present]
    else:
        _, idx = suspect.tree.query(y)
    r = np.abs(icp.row_dot(suspect.sample.normals[idx], y - suspect.sample.points[idx]))
    r = np.sort(r)[: max(1, int(TRIMMED * len(r)))]
    unit = float(np.cbrt(abs(np.linalg.det(fit.map.linear))))
    return float(np.sqrt(np.mean(r**2))) / unit / reference.radius, idx


def _in_place_starts(
    reference: Reference, suspect: SuspectFeatures
) -> list[tuple[np.ndarray, bool]]:
    """(suspect -> reference matrix, per-axis model) of the suspect left where it lies: as
    stored (the identity), and with its per-axis spreads and centroid matched to the
    reference's (the axis-aligned analogue of whitening). A crop changes the whole suspect's
    covariance, so its whitened keypoints do not repeat and its stretched descriptors do not
    match; the rotation of a copy cropped and stretched in place is still known
    (bench/paper/TABLE9.md, 2026-12-25)."""
    X = np.asarray(reference.points, np.float64)
    Y = suspect.sample.points
    spread_x, spread_y = X.std(axis=0), Y.std(axis=0)
    out = [(np.eye(4), True)]
    if np.all(spread_x > 0) and np.all(spread_y > 0):
        k = spread_x / spread_y  # suspect -> reference, per axis
        M = np.eye(4)
        M[:3, :3] = np.diag(k)
        M[:3, 3] = X.mean(axis=0) - k * Y.mean(axis=0)
        out.append((M, True))
    return out


def whitened_starts(
    reference: Reference, suspect: SuspectFeatures
) -> list[tuple[np.ndarray, bool]]:
    """(suspect -> reference matrix, per-axis model) of ``ROTATION_STARTS`` seeded rotations
    between the whitened suspect and the whitened reference (whitening turns an affine copy of
    the whole into a rotated one); [] when either has no whitened view."""
    if suspect.affine is None or not len(reference.affine_keypoints):
        return []
    to_white = np.eye(4)
    to_white[:3, :3] = suspect.whitening
    to_white[:3, 3] = -suspect.whitening @ suspect.centre
    from_white = np.eye(4)
    from_white[:3, :3] = np.linalg.inv(reference.whitening)
    from_white[:3, 3] = reference.centre
    X = np.asarray(reference.points, np.float64)
    X = X[:: max(1, len(X) // ROTATION_PROBE)]
    white_ref = (X - reference.centre) @ reference.whitening.T
    Q = _rotations()
    tree = _whitened_tree(suspect)
    # the rotations ranked on a quarter of the probe, the best ROTATIONS_RANKED again on all of
    # it: mostly the same nearest few (bench/leaks/SCAN_COST.md) for half the queries
    coarse = _landing(tree, white_ref[::4], Q)
    best = np.argsort(coarse, kind="stable")[:ROTATIONS_RANKED]
    fine = _landing(tree, white_ref, Q[best])
    scored = [(float(d), Q[i]) for d, i in zip(fine, best, strict=True)]
    scored.sort(key=lambda c: c[0])
    out = []
    for _, q in scored[:ROTATIONS_REFINED]:
        R = np.eye(4)
        R[:3, :3] = q
        out.append((from_white @ R @ to_white, True))
    return out


def _landing(tree: cKDTree, white_ref: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(len(Q),) mean distance (clipped at 0.5) from the whitened reference points, turned by
    each rotation, to the whitened suspect: q maps the whitened suspect onto the whitened
    reference, so the reference's points land on the suspect by its transpose (row vectors:
    white_ref @ q); every rotation in one query."""
    landed = np.einsum("pi,rij->rpj", white_ref, Q).reshape(-1, 3)
    distance = tree.query(landed, distance_upper_bound=0.5)[0]
    return np.minimum(distance, 0.5).reshape(len(Q), -1).mean(axis=1)


_ROTATIONS: list[np.ndarray] = []


def _rotations() -> np.ndarray:
    """(ROTATION_STARTS, 3, 3) the seeded rotations of the whitened search, made once."""
    if not _ROTATIONS:
        rng = np.random.default_rng(0)
        out = []
        for _ in range(ROTATION_STARTS):
            q, r = np.linalg.qr(rng.normal(size=(3, 3)))
            q = q * np.sign(np.diag(r))
            if np.linalg.det(q) < 0:
                q[:, 0] = -q[:, 0]
            out.append(q)
        _ROTATIONS.append(np.stack(out))
    return _ROTATIONS[0]


_WHITE_TREES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _whitened_tree(suspect: SuspectFeatures) -> cKDTree:
    """KD-tree of (at most ~8000 of) the suspect's whitened sample points, built once per
    suspect whatever the number of references it is registered to."""
    tree = _WHITE_TREES.get(suspect)
    if tree is None:
        S = suspect.sample.points
        S = S[:: max(1, len(S) // 8000)]
        tree = _WHITE_TREES[suspect] = cKDTree((S - suspect.centre) @ suspect.whitening.T)
    return tree


_OFFSETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _offsets(suspect: SuspectFeatures) -> roughness.Offsets:
    """The suspect's sample-point roughness, each point's computed once per scan and shared by
    every alignment and shortlisted asset that reaches it."""
    known = _OFFSETS.get(suspect)
    if known is None:
        known = _OFFSETS[suspect] = roughness.Offsets(suspect.sample.points, suspect.tree)
    return known


def _alignment(
    reference: Reference, suspect: SuspectFeatures, fit: icp.Fit, axes: bool
) -> Alignment:
    to_reference = np.linalg.inv(fit.map.matrix())
    P = suspect.sample.points
    if len(P) > OVERLAP_SAMPLES:
        P = P[np.random.default_rng(0).choice(len(P), OVERLAP_SAMPLES, replace=False)]
    mapped = P @ to_reference[:3, :3].T + to_reference[:3, 3]
    h = VOXEL * reference.radius
    dist, _ = reference.tree.query(mapped, distance_upper_bound=2.0 * h)
    overlap = float(np.mean(np.isfinite(dist)))
    model = "axes" if axes else "similarity"
    return Alignment(to_reference, overlap, fit.rmse, fit.coverage, model)
