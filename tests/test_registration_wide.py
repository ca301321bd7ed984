"""Wide descriptors beside the fine ones (core/registration/features.py) and the reference's
format 3 that stores them; bench/leaks/CAD_DESCRIPTORS.md measures what they change."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from meshmark.core.errors import CorruptReferenceError
from meshmark.core.registration import (
    Reference,
    build_reference,
    describe_suspect,
    features,
    register,
)
from meshmark.core.registration.descriptors import DIM
from meshmark.core.registration.reference import (
    FORMAT,
    LADDER,
    MAX_BYTES,
    REFERENCE_KEYPOINTS,
    STORED_POINTS,
)
from meshmark.core.registration.symmetry import MAX_SYMMETRIES
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak, registration_error, with_noise

TOLERANCE = 2e-3  # RMS radii, as bench/leaks/registration.py


@pytest.fixture(scope="module")
def bracket():
    return shapes.l_bracket()


@pytest.fixture(scope="module")
def bracket_reference(bracket) -> Reference:
    return build_reference(bracket)


def as_format_2(reference: Reference) -> bytes:
    """``reference``'s bytes as format 2 wrote them (no wide-descriptor section)."""
    data = reference.to_bytes()[:-4]
    wide = 4 + 2 * DIM * len(reference.wide_descriptors)
    (n,) = struct.unpack_from("<I", data, len(data) - wide)
    assert n == len(reference.wide_descriptors)
    body = bytearray(data[: len(data) - wide])
    body[5] = 2  # the version byte, after the magic
    return bytes(body) + struct.pack("<I", zlib.crc32(bytes(body)))


def test_every_keypoint_has_a_wide_descriptor_that_differs_from_its_fine_one(bracket_reference):
    ref = bracket_reference
    assert ref.wide_descriptors.shape == ref.descriptors.shape
    np.testing.assert_allclose(np.linalg.norm(ref.wide_descriptors, axis=1), 1.0, atol=1e-3)
    cos = np.sum(ref.wide_descriptors * ref.descriptors, axis=1)
    assert np.median(cos) < 0.99  # a wider support: not the same histogram


def test_format_3_round_trips_its_wide_descriptors(bracket_reference):
    data = bracket_reference.to_bytes()
    assert data[5] == FORMAT == 3
    assert len(data) <= MAX_BYTES
    back = Reference.from_bytes(data)
    np.testing.assert_allclose(back.wide_descriptors, bracket_reference.wide_descriptors,
                               atol=1e-3)  # fmt: skip
    np.testing.assert_allclose(back.symmetries, bracket_reference.symmetries)


def test_a_format_2_reference_still_reads_and_registers_with_the_fine_descriptors(
    bracket, bracket_reference
):
    old = Reference.from_bytes(as_format_2(bracket_reference))
    assert old.wide_descriptors.shape == (0, DIM)
    np.testing.assert_array_equal(old.points, bracket_reference.points)
    np.testing.assert_allclose(old.descriptors, bracket_reference.descriptors, atol=1e-3)
    fine, wide = old.descriptors_of(np.arange(3))
    assert len(fine) == 3 and len(wide) == 0
    leak = make_leak(bracket, "b", 3, 0.5)  # registered by the fine descriptors alone too
    found = register(old, describe_suspect(leak.mesh))
    assert min(registration_error(a.matrix, leak, bracket) for a in found) < TOLERANCE


def test_a_wide_count_other_than_the_keypoints_is_refused(bracket_reference):
    data = bytearray(bracket_reference.to_bytes()[:-4])
    at = len(data) - 4 - 2 * DIM * len(bracket_reference.wide_descriptors)
    data[at:at + 4] = struct.pack("<I", 7)
    data += struct.pack("<I", zlib.crc32(bytes(data)))
    with pytest.raises(CorruptReferenceError, match="wide descriptors"):
        Reference.from_bytes(bytes(data))


def test_the_largest_reference_fits_the_size_limit():
    k = len(LADDER) * REFERENCE_KEYPOINTS
    f = np.float32
    ref = Reference(
        np.zeros((STORED_POINTS, 3), f), np.zeros((STORED_POINTS, 3), f), np.zeros((k, 3), f),
        np.zeros((k, DIM), f), affine_keypoints=np.zeros((REFERENCE_KEYPOINTS, 3), f),
        affine_descriptors=np.zeros((REFERENCE_KEYPOINTS, DIM), f),
        keypoint_level=np.zeros(k, np.int64),
        symmetries=np.tile(np.eye(4), (2 * MAX_SYMMETRIES, 1, 1)),
        wide_descriptors=np.zeros((k, DIM), f),
    )  # fmt: skip
    assert len(ref.to_bytes()) <= MAX_BYTES


@pytest.mark.parametrize("noise", [0.0, 0.003])
def test_an_l_bracket_crop_re_posed_registers(bracket, bracket_reference, noise):
    """Dev-set leaks (seed 3: crop 50 % + re-pose, crop 30 % + re-pose + noise 0.3 %) the fine
    descriptors alone did not register (bench/leaks/CAD_DESCRIPTORS.md)."""
    leak = make_leak(bracket, "a", 3, 0.3 if noise else 0.5)
    if noise:
        leak = with_noise(leak, noise, 3, bracket)
    found = register(bracket_reference, describe_suspect(leak.mesh))
    assert found and min(registration_error(a.matrix, leak, bracket) for a in found) < TOLERANCE


def test_the_fine_correspondences_are_kept_and_the_wide_ones_added_apart():
    rng = np.random.default_rng(0)

    def unit(n):
        x = np.abs(rng.normal(size=(n, DIM))).astype(np.float32)
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    fine, wide, ref_fine, ref_wide = unit(20), unit(20), unit(30), unit(30)
    from meshmark.core.registration import ransac

    sets = features.correspondences(fine, wide, ref_fine, ref_wide)
    assert len(sets) == 2
    for (i, j), (i0, j0) in zip(sets, [ransac.correspondences(fine, ref_fine),
                                       ransac.correspondences(wide, ref_wide)], strict=True):
        np.testing.assert_array_equal(i, i0)
        np.testing.assert_array_equal(j, j0)
    (i1, j1), = features.correspondences(fine, wide, ref_fine, ref_wide[:0])  # none stored
    np.testing.assert_array_equal(i1, sets[0][0])
    np.testing.assert_array_equal(j1, sets[0][1])
