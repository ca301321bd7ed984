"""Scene parts ranked by faces as well as area, and RANSAC's runners-up refined when every best
hypothesis failed (pipeline/registered.part_features, core/registration/align._runners_up;
bench/leaks/SCENE_CROPS.md)."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.core.registration import align, build_reference, describe_suspect, register
from meshmark.core.registration.sampling import MAX_DENSE
from meshmark.pipeline.registered import MAX_PARTS, part_features
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import crop_plane, make_leak, merged, registration_error

TOLERANCE = 2e-3  # of the original's RMS radius, as in test_core_registration


def _placed(mesh: Mesh, centre: np.ndarray, size: float) -> Mesh:
    V = mesh.vertices
    return mesh.with_vertices((V - V.mean(axis=0)) / np.ptp(V, axis=0).max() * size + centre)


def test_a_fine_model_that_is_little_of_a_capped_scenes_area_is_described_alone() -> None:
    """A finely tessellated crop (about 3 % of the scene's area, most of its faces) beside a
    large coarse slab, two identical coarse boxes and a coarse blob: it is one of the parts
    described, and the two boxes count once. By area alone it was below ``MIN_PART`` and ranked
    after both boxes."""
    model, _ = crop_plane(shapes.blob(5, seed=7), 0.3, np.array([0.0, 0.0, 1.0]))
    slab = _placed(shapes.box(12, (4.0, 4.0, 0.2)), np.array([0.0, 0.0, -1.2]), 9.0)
    boxes = [_placed(shapes.box(6), np.array([3.0, s, 0.0]), 1.4) for s in (-2.0, 2.0)]
    other = _placed(shapes.blob(3, seed=23), np.array([-3.0, 0.0, 0.0]), 2.0)
    scene = merged([_placed(model, np.zeros(3), 1.2), slab, *boxes, other])
    features = describe_suspect(scene)
    assert len(features.sample.points) >= MAX_DENSE  # the fallback's condition
    parts = part_features(scene, features)
    assert 1 <= len(parts) <= MAX_PARTS
    sizes = [round(float(np.ptp(p.sample.points, axis=0).max()), 3) for p in parts]
    assert len(set(sizes)) == len(sizes)  # each box's twin not described again
    lo, hi = np.array([-0.7, -0.7, -0.7]), np.array([0.7, 0.7, 0.7])
    assert any(np.all((p.sample.points >= lo) & (p.sample.points <= hi)) for p in parts)


def test_runners_up_are_distinct_supported_and_most_supported_first() -> None:
    reference = build_reference(shapes.blob(4, seed=7))
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    far = np.eye(4)
    far[:3, 3] = 10.0 * reference.radius

    def shifted(by: float) -> np.ndarray:
        M = far.copy()
        M[0, 3] += by * reference.radius
        return M

    starts = [(far, False)]
    low = align.RUNNER_UP_SUPPORT - 1
    others = [(20, shifted(1e-4)),  # the same pose as a start already refined
              (15, shifted(0.5)), (30, shifted(1.0)), (29, shifted(1.0 + 1e-4)),  # twin of 30's
              (low, shifted(2.0))]  # too weakly supported
    out = align._runners_up(reference, starts, others, probe)
    assert [m[0, 3] for m, _ in out] == [shifted(1.0)[0, 3], shifted(0.5)[0, 3]]
    assert all(axes is False for _, axes in out)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_boxs_half_crop_rounded_as_a_file_stores_it_registers(seed: int) -> None:
    """Half a box cropped and re-posed, its vertices rounded to float32 as a PLY stores them: a
    right alignment (up to the box's symmetries). A guard, not the bench's failing cell (these
    seeds register without the runners-up too): the runners-up must not displace it."""
    mesh = shapes.box(30)
    reference = build_reference(mesh)
    leak = make_leak(mesh, "a", seed, 0.5)
    stored = leak.mesh.with_vertices(leak.mesh.vertices.astype(np.float32).astype(np.float64))
    found = register(reference, describe_suspect(stored))
    assert found
    poses = [np.eye(4), *reference.symmetries]
    error = min(registration_error(S @ a.matrix, leak, mesh) for a in found for S in poses)
    assert error < TOLERANCE
