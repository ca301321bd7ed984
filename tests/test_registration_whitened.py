"""The whitened rotation search settles its seeds onto the suspect, and a similarity refusal
does not bar a per-axis start (core/registration/whitened.py, align.whitened_starts,
align._refine_all's ``refused``; bench/leaks/LEAKS_S12.md)."""

from __future__ import annotations

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.core.registration import align, build_reference, describe_suspect, icp, whitened
from meshmark.core.registration.features import VOXEL
from meshmark.testing import shapes


def _turn(axis: np.ndarray, degrees: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    t = np.radians(degrees)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _degrees(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def test_a_seed_off_the_true_rotation_settles_near_it():
    suspect = describe_suspect(shapes.l_bracket())
    white = (suspect.sample.points - suspect.centre) @ suspect.whitening.T
    tree = align.cKDTree(white)
    truth = _turn(np.array([0.3, -1.0, 0.5]), 70.0)
    white_ref = white[::25] @ truth.T  # landed as white_ref @ q: q = truth lands it on white
    seed = truth @ _turn(np.array([1.0, 0.4, -0.2]), 20.0)
    settled = whitened.settled(tree, white_ref, seed[None])[0]
    assert _degrees(settled, truth) < 8  # near enough for the refinement to finish
    assert abs(np.linalg.det(settled) - 1) < 1e-9


def test_distinct_keeps_one_of_nearly_equal_rotations():
    a = np.eye(3)
    Q = np.stack([a, _turn(np.array([0, 0, 1.0]), 5.0), _turn(np.array([0, 0, 1.0]), 30.0)])
    assert whitened.distinct(Q, np.arange(3), 8) == [0, 2]
    assert whitened.distinct(Q, np.arange(3), 1) == [0]


def test_the_whitened_search_starts_near_an_axis_scaled_copy():
    mesh = shapes.stepped_block()
    reference = build_reference(mesh, seed=0)
    V = mesh.vertices
    c = V.mean(axis=0)
    R = _turn(np.array([0.7, 0.2, -0.5]), 130.0)
    moved = ((V - c) * np.array([1.6, 0.7, 1.2])) @ R.T + 3.0
    suspect = describe_suspect(Mesh.from_arrays(moved, mesh.faces))
    X = np.asarray(reference.points, np.float64)
    forward = ((X - c) * np.array([1.6, 0.7, 1.2])) @ R.T + 3.0  # the original's points as moved
    starts = align.whitened_starts(reference, suspect)
    errors = []
    for m, axes in starts:
        back = forward @ m[:3, :3].T + m[:3, 3]
        errors.append(float(np.sqrt(((back - X) ** 2).sum(axis=1).mean())) / reference.radius)
        assert axes
    assert min(errors) < 0.1  # the nearest seed alone: a fifth of a radius off


def test_a_similarity_refusal_does_not_bar_a_per_axis_start(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))  # matches nothing
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    h = VOXEL * reference.radius
    calls = []
    real = icp.refine
    monkeypatch.setattr(icp, "refine", lambda *a, **k: calls.append(1) or real(*a, **k))
    image = icp.AxisMap.from_matrix(np.eye(4), reference.centre).apply(probe)
    align._refine_all(reference, suspect, [(np.eye(4), True)], [], probe, h,
                      refused=[(image, False)])  # fmt: skip
    assert len(calls) == 1  # refined: the similarity refusal says nothing of the stretch
    calls.clear()
    for axes in (True, False):  # a per-axis refusal bars both models' starts, as before
        align._refine_all(reference, suspect, [(np.eye(4), axes)], [], probe, h,
                          refused=[(image, True)])  # fmt: skip
    align._refine_all(reference, suspect, [(np.eye(4), False)], [], probe, h,
                      refused=[(image, False)])  # fmt: skip
    assert calls == []
