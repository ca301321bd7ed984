"""A nearly symmetric part registered turned over: each accepted alignment's part is also turned
onto itself and refined (core/registration/symmetric.py ``part_turns``, pipeline/registered.py
``turned``), so the true pose is read even where RANSAC proposed only the turned one."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.registration import build_reference, describe_suspect, register
from meshmark.core.registration.symmetric import part_turns
from meshmark.pipeline import registered
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import (
    Leak,
    crop_plane,
    make_leak,
    registration_error,
    similarity,
    transformed,
)

TOLERANCE = 2e-3  # of the original's RMS radius, as in test_core_registration


@pytest.fixture(scope="module")
def bracket():
    mesh = shapes.l_bracket()
    return mesh, build_reference(mesh)


def test_a_turned_part_is_read_in_its_true_pose(bracket) -> None:
    """An L-bracket cut 40 % and re-posed whose every alignment found is a wrong one (its arms
    swapped or its plate turned over: bench/leaks/SYMMETRIC_PARTS.md); the readings the scan
    plans include the true pose, each counted in the correction's ``MAX_ALIGNMENTS``."""
    mesh, reference = bracket
    leak = make_leak(mesh, "a", 2, 0.4)
    features = describe_suspect(leak.mesh)
    found = register(reference, features, max_alignments=registered.REGISTERED)
    assert found
    extra = registered.turned(reference, found, dict.fromkeys(found, features))
    readings = registered.poses(reference, found, extra)
    assert len(readings) <= registered.MAX_ALIGNMENTS
    assert min(registration_error(M, leak, mesh) for _, M in readings) < TOLERANCE


def test_a_plate_turned_over_is_turned_back_by_one_of_its_part_turns(bracket) -> None:
    """The L-bracket's plate with a stub of its upright (the upper half cut off), registered
    upside down (turned about the plate's long axis: only the stub, off the reference, differs):
    one of the part's turns is the true pose, to be refined next."""
    mesh, reference = bracket
    part, kept = crop_plane(mesh, 0.5, np.array([0.0, 0.0, -1.0]))
    truth = similarity(np.random.default_rng(5), 1.0)
    leak = Leak(transformed(part, truth), truth, kept, "plate")
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    flip[:3, 3] = [0.0, 1.2, 0.25]  # the plate's half-turn about its long axis, onto itself
    wrong = flip @ np.linalg.inv(truth)
    assert registration_error(wrong, leak, mesh) > 0.5
    starts = part_turns(reference, leak.mesh.vertices, wrong)
    assert len(starts) >= 3  # the half-turns about the part's principal axes at least
    assert min(registration_error(M, leak, mesh) for M in starts) < 0.05


def test_a_suspect_nowhere_on_the_reference_has_no_turns(bracket) -> None:
    _, reference = bracket
    far = np.random.default_rng(0).normal(size=(500, 3)) + 100.0
    assert part_turns(reference, far, np.eye(4)) == []
