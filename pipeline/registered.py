"""Reading a suspect registered to an asset's original: the plumbing around
:mod:`meshmark.core.registration` that the scan, verify and ingest share.

At ingest an asset gets a reference (:func:`reference_blobs`: the sealed reference and its
shortlist descriptors). At a scan the suspect is described once (:func:`describe`), registered
to each shortlisted asset's reference (when it registers only on its own roughness, or nowhere
and it looks noisy, the suspect smoothed for registration only is tried too:
:func:`smoothed_features`;
when still nothing does and the suspect is a scene sampled at the cap, its largest components
are described alone and tried: :func:`part_features`), and
each alignment found gives one hypothesis per pose
of a symmetric original (the alignment composed with each of the reference's self-symmetries:
a box registers as well upside down, and the key's cells sit in one pose only): the suspect's
vertices moved into the original's frame, the faces the original does not explain dropped (the
rest of a scene, which would only add noise to the key's cells;
:func:`meshmark.core.registration.registered_part`), read in the key's stored pose
(``robust.detect(..., in_original_frame=True)``). When none of those names an owner, a
scene's parts are registered alone even though the whole registered (:func:`apart`), a suspect
that fit only similarities is also tried stretched (:func:`stretched`), each alignment's part is
turned onto itself (a nearly symmetric crop registers turned over: :func:`turned`), and all of
those are read. Every hypothesis is one test in the false-alarm correction,
``MAX_ALIGNMENTS`` planned per asset whatever is found and read; an asset where no alignment is
found gives none.
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from meshmark.core import robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.mesh import Mesh
from meshmark.pipeline.shortlist import index_blob

if TYPE_CHECKING:  # the registration stack (scipy.spatial) loads when a scan first needs it
    from meshmark.core import registration

log = logging.getLogger(__name__)

MAX_ALIGNMENTS = 24  # readings per shortlisted asset: alignments, each also composed with the
# original's symmetries (a box: 4 rotations, 24 axis maps for an axis-scaled copy); each
# reading is one test in the correction, and the scan plans this many
REGISTERED = 3  # distinct alignments asked of the registration per asset
REGISTRATION_K = 3  # assets the partial-match shortlist may name per scan
MAX_PARTS = 3  # components of a capped scene described alone (:func:`part_features`)
MIN_PART = 0.05  # of the suspect's area or faces, for a component to be
SAME_POSE = 2.0  # readings whose images of the reference differ less (reference spacings) are one
MIN_TURNED_OVERLAP = 0.25  # of the suspect an alignment explains, for its part to be turned: a
# crop that registered turned over is mostly on the reference (0.37-0.99 on the L-bracket's),
# an alignment laid on some of a scene's boxes is not (0.03-0.12), and a scene that matches
# nothing should not pay the turns (bench/leaks/SYMMETRIC_PARTS.md)


@dataclass(frozen=True)
class Hypothesis:
    """One alignment of the suspect to an asset's original, ready to read."""

    asset_id: str
    index: int  # which of the asset's alignments
    analysis: robust.RobustAnalysis  # of the suspect in the original's frame
    overlap: float
    rmse: float


def reference_blobs(mesh: Mesh, *, seed: int = 0) -> tuple[bytes, bytes]:
    """(reference, shortlist descriptors) of an original, as the registry seals them."""
    from meshmark.core import registration

    reference = registration.build_reference(mesh, seed=seed)
    return reference.to_bytes(), index_blob(reference.descriptors, seed=seed)


def describe(mesh: Mesh) -> registration.SuspectFeatures | None:
    """The suspect's keypoints and descriptors, once per scan; None (logged) when it has none
    that could be registered (a sphere): no registration candidate, not an error."""
    try:
        from meshmark.core import registration

        return registration.describe_suspect(mesh)
    except MeshmarkError as exc:
        log.info("no registration features on the suspect: %s", exc)
        return None


def hypotheses(
    asset_id: str,
    reference_bytes: bytes,
    suspect_mesh: Mesh,
    features: registration.SuspectFeatures,
) -> list[Hypothesis]:
    """Every one of :func:`readings`, as a list."""
    return list(readings(asset_id, reference_bytes, suspect_mesh, features))


def readings(
    asset_id: str,
    reference_bytes: bytes,
    suspect_mesh: Mesh,
    features: registration.SuspectFeatures,
) -> Iterator[Hypothesis]:
    """The asset's readings of the suspect (:func:`poses`), each the suspect's part on the
    original, in the original's frame, analysed for reading (every vertex kept: vertex indices
    are the suspect's); the alignments as found first, then, computed only if the caller reads
    on (none of those named an owner), their parts turned onto themselves (:func:`turned`).
    A reference this version cannot read raises MeshmarkError (the caller skips the asset); a
    reading that leaves nothing to analyse is dropped (logged)."""
    from meshmark.core import registration
    from meshmark.core.registration import align

    reference = registration.Reference.from_bytes(reference_bytes)
    alignments = registration.register(reference, features, max_alignments=REGISTERED)
    found_on = dict.fromkeys(alignments, features)  # the features each alignment was found on
    alignments = also_smoothed(registration.register, reference, suspect_mesh, features,
                               alignments, found_on)  # fmt: skip
    parts_tried = not alignments
    if not alignments:
        for piece in part_features(suspect_mesh, features):
            alignments = registration.register(reference, piece, max_alignments=REGISTERED)
            found_on.update(dict.fromkeys(alignments, piece))
            if alignments:
                break
    if not alignments:  # the last resort (align.register_in_place says why last)
        alignments = align.register_in_place(reference, features, max_alignments=REGISTERED)
        found_on.update(dict.fromkeys(alignments, features))
        alignments = also_smoothed(align.register_in_place, reference, suspect_mesh, features,
                                   alignments, found_on)  # fmt: skip
    direct = poses(reference, alignments)
    yield from _analysed(asset_id, suspect_mesh, reference, direct, 0)
    if not direct or len(direct) >= MAX_ALIGNMENTS:
        return
    alone = [] if parts_tried else apart(reference, suspect_mesh, features, found_on)
    alone += stretched(reference, features, alignments, found_on)
    done = direct
    if alone:
        done = poses(reference, alignments, alone)
        yield from _analysed(asset_id, suspect_mesh, reference, done[len(direct):], len(direct))
        if len(done) >= MAX_ALIGNMENTS:
            return
    turns = alone + turned(reference, alignments + alone, found_on)
    more = poses(reference, alignments, turns)
    yield from _analysed(asset_id, suspect_mesh, reference, more[len(done):], len(done))
    if len(more) >= MAX_ALIGNMENTS:
        return
    again = poses(reference, alignments,
                  turns + runners(reference, features, alignments, found_on)
                  + polished(reference, suspect_mesh, alignments, found_on, features))
    yield from _analysed(asset_id, suspect_mesh, reference, again[len(more):], len(more))


def _analysed(
    asset_id: str,
    suspect_mesh: Mesh,
    reference: registration.Reference,
    planned: list[tuple[registration.Alignment, np.ndarray]],
    first: int,
) -> Iterator[Hypothesis]:
    """Each of ``planned`` read: the suspect's part on the original, analysed; numbered from
    ``first``."""
    from meshmark.core import registration

    for i, (alignment, matrix) in enumerate(planned, first):
        part = registration.registered_part(suspect_mesh, reference,
                                            replace(alignment, matrix=matrix),
                                            keep_vertices=True)  # fmt: skip
        try:
            if part is None:
                raise MeshmarkError("no face of the suspect lies on the original")
            analysis = robust.analyze(part)
        except MeshmarkError as exc:
            log.info("reading %d of asset %s left nothing to read: %s", i, asset_id, exc)
            continue
        yield Hypothesis(asset_id, i, analysis, float(alignment.overlap), float(alignment.rmse))


_PARTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_SMOOTHED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


_NOISY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def looks_noisy(mesh: Mesh, features: registration.SuspectFeatures) -> bool:
    """:func:`meshmark.core.registration.denoise.noise_dominates` for the suspect, once per scan
    (kept with ``features``)."""
    if features not in _NOISY:
        from meshmark.core.registration.denoise import noise_dominates

        _NOISY[features] = noise_dominates(mesh)
    return bool(_NOISY[features])


def wants_smoothed(
    mesh: Mesh,
    features: registration.SuspectFeatures,
    alignments: list[registration.Alignment],
) -> bool:
    """Whether the suspect's smoothed copy is registered too: each of ``alignments`` passed
    only on the suspect's roughness, or there are none and the suspect looks noisy."""
    from meshmark.core.registration import align

    if alignments:
        return all(a.rmse > align.MAX_RMSE for a in alignments)
    return looks_noisy(mesh, features)


def also_smoothed(
    register: Callable[..., list[registration.Alignment]],
    reference: registration.Reference,
    mesh: Mesh,
    features: registration.SuspectFeatures,
    alignments: list[registration.Alignment],
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
) -> list[registration.Alignment]:
    """``alignments`` merged (:func:`merged`) with what ``register`` (the descriptor
    registration or the in-place last resort) finds on the smoothed copy, when
    :func:`wants_smoothed` asks for it (denoise.py says why not always;
    bench/paper/TABLE9_ORACLE.md for the last resort); ``found_on`` records the copy."""
    if not wants_smoothed(mesh, features, alignments):
        return alignments
    calm = smoothed_features(mesh, features)
    if calm is None:
        return alignments
    found = register(reference, calm, max_alignments=REGISTERED)
    found_on.update(dict.fromkeys(found, calm))
    return merged(reference, alignments, found)


def smoothed_features(
    mesh: Mesh, features: registration.SuspectFeatures
) -> registration.SuspectFeatures | None:
    """The suspect's features described on its smoothed copy
    (:func:`meshmark.core.registration.denoise.smoothed`: noise that broke the descriptors
    filtered out, the suspect's frame kept, so an alignment found maps the suspect as it came);
    None when the copy has none. Described once per scan (kept with ``features``)."""
    if features in _SMOOTHED:
        return _SMOOTHED[features]
    from meshmark.core.registration.denoise import smoothed

    out = describe(smoothed(mesh))
    _SMOOTHED[features] = out
    return out


def merged(
    reference: registration.Reference,
    alignments: list[registration.Alignment],
    calm: list[registration.Alignment],
) -> list[registration.Alignment]:
    """``alignments`` in their order, each replaced by the same alignment found on the smoothed
    copy (``calm``: found on the calmer surface, it is the nearer one, bench/paper/DENOISE.md),
    then the rest of ``calm``. The same: images of the reference within ``SAME_POSE`` spacings,
    as :func:`poses` counts one reading."""
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 200)]

    def same(a: registration.Alignment, b: registration.Alignment) -> bool:
        M = np.asarray(a.matrix, np.float64) @ np.linalg.inv(np.asarray(b.matrix, np.float64))
        return _shift(M, probe) < SAME_POSE * reference.spacing

    out: list[registration.Alignment] = []
    for a in alignments:
        twin = next((c for c in calm if same(a, c) and all(c is not o for o in out)), None)
        out.append(a if twin is None else twin)
    return out + [c for c in calm if all(c is not o for o in out)]


def part_features(
    mesh: Mesh, features: registration.SuspectFeatures
) -> list[registration.SuspectFeatures]:
    """The suspect's largest connected components (at most ``MAX_PARTS``, each at least
    ``MIN_PART`` of the area or of the faces, the larger share first, a component with the face
    count and area of one already taken skipped), each described alone, when the whole suspect's
    sample hit the sampling cap: a model in a large scene then got fewer samples than it would
    alone, and its keypoints repeat less. Faces count as well as area because a finely
    tessellated model can be a small part of a scene's area beside a coarse ground slab and its
    props (two identical boxes are one prop described once): bench/leaks/SCENE_CROPS.md.
    Described once per scan (kept with ``features``); [] otherwise, and for a suspect of one
    component (it would be described again as it was)."""
    if features in _PARTS:
        return _PARTS[features]
    from meshmark.core import registration
    from meshmark.core.registration.sampling import MAX_DENSE, face_areas
    from meshmark.core.registration.suspect import face_components

    out: list[registration.SuspectFeatures] = []
    if len(features.sample.points) >= MAX_DENSE:
        label = face_components(mesh)
        if label.max(initial=0) == 0:  # one component: described alone it is the whole again
            _PARTS[features] = out
            return out
        area = np.bincount(label, weights=face_areas(mesh))
        count = np.bincount(label)
        share = np.maximum(area / area.sum(), count / count.sum())
        seen: set[tuple[int, float]] = set()
        for c in np.argsort(-share, kind="stable"):
            if share[c] < MIN_PART or len(seen) >= MAX_PARTS:
                break
            twin = (int(count[c]), round(float(area[c] / area.sum()), 9))
            if twin in seen:  # a copy of a component already described (a scene's props)
                continue
            seen.add(twin)
            faces = mesh.faces[label == c]
            used = np.unique(faces)
            remap = -np.ones(mesh.n_vertices, np.int64)
            remap[used] = np.arange(len(used))
            try:
                out.append(registration.describe_suspect(
                    Mesh.from_arrays(mesh.vertices[used], remap[faces])))  # fmt: skip
            except MeshmarkError as exc:
                log.info("component %d of the suspect has no registration features: %s", c, exc)
    _PARTS[features] = out
    return out


def apart(
    reference: registration.Reference,
    mesh: Mesh,
    features: registration.SuspectFeatures,
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
) -> list[registration.Alignment]:
    """What the registration finds on each of a capped scene's parts described alone
    (:func:`part_features`), asked only when the whole scene registered but no reading named an
    owner (``found_on`` records the part each was found on): on the whole scene a flat-faced
    crop's keypoints are outnumbered by the slab's and the boxes', RANSAC's best hypotheses lay
    the crop's planes on theirs (alignments explaining a tenth of the scene), and the crop
    described alone registers (bench/leaks/CAD_S11.md). A suspect that registers nowhere, or
    whose parts were already registered alone, costs nothing more."""
    from meshmark.core import registration

    out: list[registration.Alignment] = []
    for piece in part_features(mesh, features):
        found = registration.register(reference, piece, max_alignments=REGISTERED)
        found_on.update(dict.fromkeys(found, piece))
        out += found
    return sorted(out, key=lambda a: -a.coverage)


def stretched(
    reference: registration.Reference,
    features: registration.SuspectFeatures,
    alignments: list[registration.Alignment],
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
) -> list[registration.Alignment]:
    """The axis-scaled alignments refined from rotations of the whitened suspect
    (``align.whitened_starts``), asked only when the whole suspect registered with similarity
    alignments alone and no reading named an owner: the registration tries those rotations
    only when nothing else registers, and a copy stretched along its axes and simplified can fit
    part of the original with a wrong similarity (a box's face on another face), which then
    hides the right stretched fit (bench/leaks/CAD_S11.md). A suspect that registers nowhere,
    or already with an axis-scaled alignment, costs nothing more."""
    from meshmark.core.registration import align

    whole = [a for a in alignments if found_on[a] is features]
    if features.affine is None or not whole or any(a.model == "axes" for a in whole):
        return []
    found = align.refined(reference, features, align.whitened_starts(reference, features))
    found_on.update(dict.fromkeys(found, features))
    return sorted(found, key=lambda a: -a.coverage)


def runners(
    reference: registration.Reference,
    features: registration.SuspectFeatures,
    alignments: list[registration.Alignment],
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
) -> list[registration.Alignment]:
    """The alignments refined from RANSAC's runners-up on the whole suspect
    (``align.runners_up``), asked only when the whole suspect registered and no reading named
    an owner: ``register`` refines runners-up only when every best hypothesis failed, and a
    wrong best one that passes the gates hides a right runner-up (bench/leaks/LEAKS_S14.md). A
    suspect that registers nowhere costs nothing more."""
    from meshmark.core.registration import align

    if not any(found_on[a] is features for a in alignments):
        return []
    found = align.runners_up(reference, features)
    found_on.update(dict.fromkeys(found, features))
    return sorted(found, key=lambda a: -a.coverage)


def polished(
    reference: registration.Reference,
    mesh: Mesh,
    alignments: list[registration.Alignment],
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
    features: registration.SuspectFeatures,
) -> list[registration.Alignment]:
    """Every similarity alignment found on the whole of a capped scene refined again from where
    it is on each of the scene's parts described alone (:func:`part_features`), kept if it
    passes the registration's gates: on the whole scene, sampled at the cap, a crop lying on
    the slab can converge a little off, and on its component alone it does not
    (bench/leaks/SCENE_CROPS.md). Only computed when no
    reading named an owner, and only from accepted alignments: a suspect that registers
    nowhere costs nothing more."""
    from meshmark.core.registration import align

    out: list[registration.Alignment] = []
    whole = [a for a in alignments if a.model == "similarity" and found_on[a] is features]
    for piece in part_features(mesh, features) if whole else []:
        for a in whole:
            out += align.refined(reference, piece, [(a.matrix, False)])
    return sorted(out, key=lambda a: -a.coverage)


def symmetries(reference: registration.Reference) -> np.ndarray:
    """(s, 4, 4) the original's self-symmetries: as stored, or found now for a reference stored
    before they were (format 1)."""
    if reference.symmetries is not None:
        return np.asarray(reference.symmetries, np.float64).reshape(-1, 4, 4)
    from meshmark.core.registration.symmetry import self_symmetries

    return self_symmetries(reference)


def turned(
    reference: registration.Reference,
    alignments: list[registration.Alignment],
    found_on: dict[registration.Alignment, registration.SuspectFeatures],
) -> list[registration.Alignment]:
    """Every similarity alignment's part turned onto itself
    (:func:`meshmark.core.registration.symmetric.part_turns`), refined on the features it was
    found on and kept if it passes the registration's gates: a nearly symmetric part registers
    turned over as well as in the true pose, and RANSAC may propose only the wrong one
    (bench/leaks/SYMMETRIC_PARTS.md). Only accepted alignments are turned, so a suspect that
    registers nowhere costs nothing more."""
    from meshmark.core.registration import align, symmetric

    out: list[registration.Alignment] = []
    for a in alignments:
        if a.model != "similarity" or a.overlap < MIN_TURNED_OVERLAP:
            continue
        features = found_on[a]
        for start in symmetric.part_turns(reference, features.sample.points, a.matrix,
                                          features.sample.normals):  # fmt: skip
            out += align.refined(reference, features, [(start, False)])  # each apart: turns
            # near one another would otherwise be refined once, from the first
    return sorted(out, key=lambda a: -a.coverage)  # read within MAX_ALIGNMENTS, best first


def poses(
    reference: registration.Reference,
    alignments: list[registration.Alignment],
    turned: list[registration.Alignment] | tuple = (),
) -> list[tuple[registration.Alignment, np.ndarray]]:
    """(alignment, suspect -> original matrix) of every reading: each alignment as found and
    composed with each rotation onto itself, then each axis-scaled alignment composed with each
    axis map (a stretched box fits as well with its axes swapped), then each of ``turned``
    (:func:`turned`) and its rotations; the same pose found twice read once, at most
    ``MAX_ALIGNMENTS``."""
    from meshmark.core.registration.symmetry import is_rigid

    S = symmetries(reference)
    rigid = [s for s in S if is_rigid(s)]
    stretch = [s for s in S if not is_rigid(s)]
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 200)]
    out: list[tuple[registration.Alignment, np.ndarray]] = []
    order = [(a, [np.eye(4), *rigid]) for a in alignments]  # every alignment's rotations first
    order += [(a, stretch) for a in alignments if a.model == "axes"]
    order += [(a, [np.eye(4), *rigid]) for a in turned]
    for alignment, maps in order:
        A = np.asarray(alignment.matrix, np.float64)
        for M in (s @ A for s in maps):
            if any(_shift(M @ np.linalg.inv(K), probe) < SAME_POSE * reference.spacing
                   for _, K in out):  # fmt: skip
                continue
            out.append((alignment, M))
            if len(out) >= MAX_ALIGNMENTS:
                return out
    return out


def _shift(M: np.ndarray, points: np.ndarray) -> float:
    """Largest distance the 4x4 ``M`` moves ``points`` (the original's frame onto itself)."""
    moved = points @ M[:3, :3].T + M[:3, 3]
    return float(np.max(np.linalg.norm(moved - points, axis=1)))
