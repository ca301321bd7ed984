"""Registration on a smoothed copy of a noisy suspect (core/registration/denoise.py, tried by
pipeline.registered.hypotheses when the suspect as it came registers nowhere)."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.core.registration import Reference, build_reference, describe_suspect, register
from meshmark.core.registration.denoise import smoothed
from meshmark.pipeline import registered
from meshmark.testing import attacks, shapes
from meshmark.testing.leak_attacks import (
    Leak,
    crop_plane,
    radius_of,
    similarity,
    transformed,
    with_noise,
)


@pytest.fixture(scope="module")
def blob() -> Mesh:
    return shapes.blob(5, seed=3)


@pytest.fixture(scope="module")
def blob_reference(blob) -> Reference:
    return build_reference(blob)


def _stretched_crop(original: Mesh, seed: int, fraction: float, factors, level: float) -> Leak:
    """``original`` cropped by a random plane, scaled by ``factors`` along its axes, moved by a
    random similarity, then given uniform noise of ``level`` x its mean radius."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=3)
    part, kept = crop_plane(original, fraction, direction / np.linalg.norm(direction))
    M = similarity(rng, radius_of(original)) @ np.diag([*factors, 1.0])
    leak = Leak(transformed(part, M), M, kept, "crop + axes")
    return with_noise(leak, level, seed, original)


def test_smoothing_keeps_faces_order_and_frame(blob):
    calm = smoothed(blob)
    assert np.array_equal(calm.faces, blob.faces)
    moved = np.linalg.norm(calm.vertices - blob.vertices, axis=1)
    assert float(np.max(moved)) < 0.05 * radius_of(blob)  # a low-pass filter, not a shrink
    assert np.allclose(calm.vertices.mean(axis=0), blob.vertices.mean(axis=0), atol=1e-2)


def _table9_cell(mesh: Mesh, level: float) -> tuple[Mesh, Mesh]:
    """(suspect, where the crop left its vertices) for bench/paper Table 9's 40 % / 1.5XY cell:
    40 % cropped along +x, x and y scaled by 1.5 about the origin, uniform noise of ``level``."""
    truth = attacks.crop(mesh, 0.4, axis=0)
    suspect = attacks.scale_axes(truth, (1.5, 1.5, 1.0))
    return (attacks.add_noise(suspect, level, seed=7) if level else suspect), truth


def _error(alignment, suspect: Mesh, truth: Mesh) -> float:
    """RMS distance of the suspect's vertices mapped back from where the crop left them, over the
    original's bounding-box diagonal (as bench/paper/table9_registered.py)."""
    M = np.asarray(alignment.matrix)
    moved = suspect.vertices @ M[:3, :3].T + M[:3, 3]
    diagonal = float(np.linalg.norm(np.ptp(truth.vertices, axis=0)))
    return float(np.sqrt(np.mean(np.sum((moved - truth.vertices) ** 2, axis=1)))) / diagonal


@pytest.fixture(scope="module")
def table9_blob() -> tuple[Mesh, Reference]:
    mesh = shapes.blob(seed=0)
    return mesh, build_reference(mesh)


def test_a_noisy_axis_scaled_crop_registers_through_its_smoothed_copy(table9_blob):
    """Where the noiseless crop registers, the same crop with 1 % noise registers on its
    smoothed copy, and the alignment maps the noisy suspect itself near the noise level."""
    mesh, reference = table9_blob
    clean, truth = _table9_cell(mesh, 0.0)
    assert any(_error(a, clean, truth) < 1e-3 for a in register(reference, describe_suspect(clean)))
    noisy, _ = _table9_cell(mesh, 0.01)
    features = registered.describe(noisy)
    assert features is not None
    calm = registered.smoothed_features(noisy, features)
    assert calm is not None
    assert registered.smoothed_features(noisy, features) is calm  # described once per scan
    found = register(reference, calm)
    assert found, "no alignment on the smoothed copy"
    # the noise alone puts the vertices ~3e-3 of the diagonal off; a wrong alignment 5e-2-4e-1
    assert min(_error(a, noisy, truth) for a in found) < 5e-3


def test_a_foreign_noisy_crop_gives_no_reading_through_the_smoothed_copy(table9_blob):
    """The scan's whole path (raw, then smoothed, then parts) on another blob's noisy Table 9
    crops gives no hypothesis for this blob's reference."""
    mesh, _ = table9_blob
    reference_bytes, _ = registered.reference_blobs(mesh)
    other = shapes.blob(seed=1)
    for level in (0.01, 0.02):
        suspect, _ = _table9_cell(other, level)
        features = registered.describe(suspect)
        assert features is not None
        assert registered.hypotheses("asset", reference_bytes, suspect, features) == []


@pytest.mark.parametrize("seed", [5, 8])
def test_a_smoothed_noisy_foreign_crop_still_gives_no_alignment(blob_reference, seed):
    """The smoothed copy of an unrelated noisy, cropped, stretched blob registers nowhere: the
    gates still refuse a wrong alignment on the calmer surface."""
    other = shapes.blob(5, seed=seed)
    for level in (0.01, 0.02):
        leak = _stretched_crop(other, seed, 0.3, (1.5, 1.0, 1.0), level)
        assert register(blob_reference, describe_suspect(smoothed(leak.mesh))) == []


def test_merged_keeps_the_suspects_order_with_the_smoothed_twins_in_place(blob_reference):
    """A smoothed alignment within ``SAME_POSE`` of one found on the suspect takes its place; the
    other smoothed ones come after; none is read twice."""
    from meshmark.core.registration import Alignment

    def moved(dx: float) -> Alignment:
        M = np.eye(4)
        M[0, 3] = dx * blob_reference.spacing
        return Alignment(M, 1.0, 0.01)

    raw_a, raw_b = moved(0.0), moved(50.0)
    twin, other = moved(0.5), moved(-50.0)
    out = registered.merged(blob_reference, [raw_a, raw_b], [other, twin])
    assert out == [twin, raw_b, other]
    assert registered.merged(blob_reference, [], [other, twin]) == [other, twin]
    assert registered.merged(blob_reference, [raw_a], []) == [raw_a]


@pytest.mark.parametrize("make", [lambda: shapes.blob(5, seed=3), shapes.rounded_box,
                                  lambda: shapes.box(40), shapes.l_bracket, shapes.tube])
def test_clean_surfaces_do_not_look_noisy_and_two_percent_noise_does(make) -> None:
    from meshmark.core.registration.denoise import noise_dominates

    mesh = make()
    assert not noise_dominates(mesh)
    assert not noise_dominates(attacks.simplify(mesh, 0.5))
    assert noise_dominates(attacks.add_noise(mesh, 0.02, seed=4))


def test_a_clean_suspect_that_registers_nowhere_is_not_smoothed(
    blob_reference, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A model never registered (the common file of a crawl) pays one registration, not two."""
    stranger = shapes.blob(5, seed=41)
    features = registered.describe(stranger)
    assert features is not None
    from meshmark.core.registration import denoise

    asked: list[int] = []  # smoothed copies made (each then described once)
    real = denoise.smoothed
    monkeypatch.setattr(denoise, "smoothed", lambda m: asked.append(1) or real(m))
    assert registered.hypotheses("b", blob_reference.to_bytes(), stranger, features) == []
    assert asked == []
    noisy = attacks.add_noise(stranger, 0.02, seed=5)
    noisy_features = registered.describe(noisy)
    assert noisy_features is not None
    registered.hypotheses("b", blob_reference.to_bytes(), noisy, noisy_features)
    assert asked == [1]
