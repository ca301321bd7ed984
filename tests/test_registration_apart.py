"""A capped scene that registers as a whole, but wrongly (a flat-faced crop's planes laid on the
slab's), has each of its parts registered alone too before the scan gives up on the asset
(``registered.apart``; bench/leaks/CAD_S11.md)."""

from __future__ import annotations

import numpy as np

from meshmark.core import registration
from meshmark.core.mesh import Mesh
from meshmark.core.registration import Alignment, build_reference, describe_suspect
from meshmark.core.registration.sampling import MAX_DENSE
from meshmark.pipeline import registered
from meshmark.testing import attacks, shapes

TOLERANCE = 0.01  # of the radius: largest displacement of the crop's vertices by a right pose


def _scene() -> tuple[Mesh, Mesh, Mesh, float]:
    blob = shapes.blob(5, seed=3)
    direction = np.array([0.3, 1.0, 0.2])
    part = attacks.crop(blob, 0.3, direction / np.linalg.norm(direction))
    V = blob.vertices
    r = float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    slab = shapes.box(12, (6.0 * r, 6.0 * r, 0.1 * r))
    slab = slab.with_vertices(slab.vertices + [0.0, 0.0, V[:, 2].min() - 0.2 * r])
    scene = Mesh.from_arrays(np.vstack([part.vertices, slab.vertices]),
                             np.vstack([part.faces, slab.faces + part.n_vertices]))  # fmt: skip
    return blob, part, scene, r


def test_a_scene_registered_wrongly_as_a_whole_is_registered_part_by_part(monkeypatch) -> None:
    blob, part, scene, r = _scene()
    reference = build_reference(blob)
    features = describe_suspect(scene)
    assert len(features.sample.points) >= MAX_DENSE  # capped: its parts are described alone
    wrong = np.eye(4)
    wrong[:3, 3] = [3.0 * r, 0.0, 0.0]  # the whole scene's one alignment: 3 radii off
    real_register, real_part = registration.register, registration.registered_part

    def register(ref, suspect, **kw):
        if suspect is features:
            return [Alignment(wrong, overlap=0.08, rmse=0.003, coverage=0.5)]
        return real_register(ref, suspect, **kw)

    read: list[np.ndarray] = []

    def registered_part(mesh, ref, alignment, **kw):
        read.append(np.asarray(alignment.matrix))
        return real_part(mesh, ref, alignment, **kw)

    monkeypatch.setattr(registration, "register", register)
    monkeypatch.setattr(registration, "registered_part", registered_part)
    found = registered.hypotheses("a", reference.to_bytes(), scene, features)
    assert 0 < len(found) <= registered.MAX_ALIGNMENTS
    P = part.vertices  # in place in the scene: a right pose moves them by nearly nothing
    errors = [np.max(np.linalg.norm(P @ M[:3, :3].T + M[:3, 3] - P, axis=1)) / r for M in read]
    assert min(errors) < TOLERANCE  # the crop registered alone, read in place


def test_a_capped_suspect_of_one_component_is_not_described_again(monkeypatch) -> None:
    """Described alone, the one component would be the whole suspect again (the same sample):
    :func:`registered.part_features` gives nothing for it, so :func:`registered.apart` adds no
    work to a capped crop."""
    from meshmark.core.registration import sampling

    blob = shapes.blob(4, seed=3)
    features = describe_suspect(blob)
    monkeypatch.setattr(sampling, "MAX_DENSE", len(features.sample.points))  # as if capped
    assert registered.part_features(blob, features) == []


def test_a_stretched_copy_fit_by_a_wrong_similarity_is_also_tried_stretched(monkeypatch) -> None:
    """A copy scaled along its axes that registered only with a wrong similarity (a simplified
    box's face on another face): the whitened rotations are refined too before the scan gives
    up on the asset (``registered.stretched``), and one of the readings is the true pose."""
    from meshmark.testing.leak_attacks import make_leak, registration_error

    original = shapes.blob(4, seed=3)
    reference = build_reference(original)
    leak = make_leak(original, "e", 0)
    features = describe_suspect(leak.mesh)
    real_part = registration.registered_part
    wrong = np.eye(4)
    wrong[:3, 3] = [5.0, 0.0, 0.0]  # about 3 of the original's radii off

    def register(ref, suspect, **kw):  # the whole copy fits only a wrong similarity
        return [Alignment(wrong, overlap=0.1, rmse=0.001, coverage=0.3)]

    read: list[np.ndarray] = []

    def registered_part(mesh, ref, alignment, **kw):
        read.append(np.asarray(alignment.matrix))
        return real_part(mesh, ref, alignment, **kw)

    monkeypatch.setattr(registration, "register", register)
    monkeypatch.setattr(registration, "registered_part", registered_part)
    found = registered.hypotheses("a", reference.to_bytes(), leak.mesh, features)
    assert 0 < len(found) <= registered.MAX_ALIGNMENTS
    assert min(registration_error(M, leak, original) for M in read) < 2e-3
