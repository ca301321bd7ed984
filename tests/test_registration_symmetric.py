"""Correspondences widened by a symmetric original's rotations (core/registration/symmetric.py):
a box's crops and scenes, whose correct correspondences split among its symmetric poses."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.registration import build_reference, describe_suspect, register
from meshmark.core.registration.symmetric import MAX_WIDENED, rigid_rotations, widen
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak, registration_error

TOLERANCE = 2e-3  # of the original's RMS radius, as in test_core_registration


@pytest.fixture(scope="module")
def box():
    mesh = shapes.box(30)
    return mesh, build_reference(mesh)


def test_widening_repeats_each_correspondence_under_every_rotation(box) -> None:
    _, reference = box
    R = rigid_rotations(reference.symmetries)
    assert len(R) == 3  # the box's half-turns; its axis maps are left out
    i_s = np.arange(400)
    targets = np.random.default_rng(0).normal(size=(400, 3))
    wide_i, wide_t = widen(i_s, targets, R)
    assert len(wide_i) == len(wide_t) <= MAX_WIDENED
    keep = MAX_WIDENED // 4
    np.testing.assert_array_equal(wide_i, np.tile(i_s[:keep], 4))
    S = R[1]
    np.testing.assert_allclose(wide_t[2 * keep:3 * keep], targets[:keep] @ S[:3, :3].T + S[:3, 3])
    same_i, same_t = widen(i_s, targets, rigid_rotations(None))
    assert same_i is i_s and same_t is targets


@pytest.mark.parametrize(("kind", "seed", "fraction"), [("a", 0, 0.5), ("c", 1, 0.0)])
def test_a_boxs_half_crop_and_scene_register_up_to_a_symmetry(box, kind, seed, fraction) -> None:
    """Both gave no right alignment before the widening (bench/leaks/BOX.md)."""
    mesh, reference = box
    leak = make_leak(mesh, kind, seed, fraction, other=shapes.blob(4, seed=23))
    found = register(reference, describe_suspect(leak.mesh))
    assert found, leak.name
    poses = [np.eye(4), *reference.symmetries]
    error = min(registration_error(S @ a.matrix, leak, mesh) for a in found for S in poses)
    assert error < TOLERANCE, leak.name
