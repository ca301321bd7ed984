"""Registration on a smoothed copy of a noisy suspect (core/registration/denoise.py, tried by
pipeline.registered.hypotheses when the suspect as it came registers nowhere)."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.core.registration import Reference, build_reference, describe_suspect, register
from meshmark.core.registration.denoise import smoothed
from meshmark.pipeline import registered
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import (
    Leak,
    crop_plane,
    radius_of,
    registration_error,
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


def test_a_noisy_axis_scaled_crop_registers_through_its_smoothed_copy(blob, blob_reference):
    """40 % crop, 1.5 x 1.5 x 1 stretch, 1 % noise: the alignment found on the smoothed copy
    maps the noisy suspect itself onto the original, near the noise level."""
    leak = _stretched_crop(blob, 21, 0.4, (1.5, 1.5, 1.0), 0.01)
    features = registered.describe(leak.mesh)
    assert features is not None
    calm = registered.smoothed_features(leak.mesh, features)
    assert calm is not None
    assert registered.smoothed_features(leak.mesh, features) is calm  # once per scan
    found = register(blob_reference, calm)
    assert found, "no alignment on the smoothed copy"
    best = min(registration_error(a.matrix, leak, blob) for a in found)
    assert best < 0.1  # a wrong alignment is off by the order of a radius


@pytest.mark.parametrize("seed", [5, 8])
def test_a_smoothed_noisy_foreign_crop_still_gives_no_alignment(blob_reference, seed):
    """The smoothed copy of an unrelated noisy, cropped, stretched blob registers nowhere: the
    gates still refuse a wrong alignment on the calmer surface."""
    other = shapes.blob(5, seed=seed)
    for level in (0.01, 0.02):
        leak = _stretched_crop(other, seed, 0.3, (1.5, 1.0, 1.0), level)
        assert register(blob_reference, describe_suspect(smoothed(leak.mesh))) == []
