"""Registration of attacked copies to their original's reference (meshmark.core.registration)."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.errors import CorruptReferenceError
from meshmark.core.mesh import Mesh
from meshmark.core.registration import (
    Reference,
    build_reference,
    describe_suspect,
    register,
)
from meshmark.core.registration.reference import MAX_BYTES
from meshmark.testing import attacks, shapes


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _moved(mesh: Mesh, seed: int, scale: float) -> tuple[Mesh, np.ndarray]:
    """``mesh`` under a random similarity, and the 4x4 matrix that undoes it."""
    R = _rotation(seed)
    t = np.random.default_rng(seed + 100).normal(size=3) * 10.0
    forward = np.eye(4)
    forward[:3, :3] = scale * R
    forward[:3, 3] = t
    return mesh.with_vertices(mesh.vertices @ (scale * R).T + t), np.linalg.inv(forward)


def _error(matrix: np.ndarray, truth: np.ndarray, points: np.ndarray, radius: float) -> float:
    """Largest distance between the two maps' images of ``points``, in reference radii."""
    a = points @ matrix[:3, :3].T + matrix[:3, 3]
    b = points @ truth[:3, :3].T + truth[:3, 3]
    return float(np.max(np.linalg.norm(a - b, axis=1)) / radius)


TOLERANCE = 2e-3  # of the reference's radius: far below a lattice cell (~0.3 radii)


@pytest.fixture(scope="module")
def blob() -> Mesh:
    return shapes.blob(5, seed=3)


@pytest.fixture(scope="module")
def blob_reference(blob) -> Reference:
    return build_reference(blob)


def test_cropped_and_reposed_copy_is_registered(blob, blob_reference):
    cropped = attacks.crop(blob, 0.3, np.array([0.3, -0.5, 0.8]))
    suspect, truth = _moved(cropped, seed=1, scale=3.0)
    found = register(blob_reference, describe_suspect(suspect))
    assert found, "no alignment"
    best = found[0]
    assert _error(best.matrix, truth, suspect.vertices, blob_reference.radius) < TOLERANCE
    assert best.overlap > 0.9  # all of the crop is the asset
    assert 0.5 < best.coverage < 0.85  # about 70 % of the original is there


def test_reference_round_trips_through_bytes(blob_reference):
    data = blob_reference.to_bytes()
    assert len(data) <= MAX_BYTES
    back = Reference.from_bytes(data)
    np.testing.assert_array_equal(back.points, blob_reference.points)
    np.testing.assert_allclose(back.descriptors, blob_reference.descriptors, atol=1e-3)
    assert back.radius == blob_reference.radius


@pytest.mark.parametrize(
    "garbage",
    [b"", b"not a reference at all", b"MMREF" + bytes(200)],
)
def test_garbage_is_refused(garbage):
    with pytest.raises(CorruptReferenceError):
        Reference.from_bytes(garbage)


def test_a_flipped_byte_is_refused(blob_reference):
    data = bytearray(blob_reference.to_bytes())
    data[len(data) // 2] ^= 0x40
    with pytest.raises(CorruptReferenceError):
        Reference.from_bytes(bytes(data))


def test_edge_strength_kernel_is_the_paper_profiles_formulas():
    """The compiled ES on sample neighbourhoods equals the paper profile's numpy code run on the
    same neighbourhoods (core/paper/moments.py, edges.py)."""
    from dataclasses import dataclass
    from typing import cast

    from scipy.spatial import cKDTree

    from meshmark.core.paper.edges import edge_strength, two_planes
    from meshmark.core.paper.moments import NeighbourhoodPairs, moment_fit
    from meshmark.core.registration.kernels import edge_strength as compiled
    from meshmark.core.registration.sampling import area_sample, voxel_thin

    @dataclass(frozen=True)
    class Cloud:  # what the paper's fits read of a mesh
        vertices: np.ndarray
        vertex_normals: np.ndarray

        @property
        def n_vertices(self) -> int:
            return len(self.vertices)

    for mesh in (shapes.box(12), shapes.blob(4)):
        s = area_sample(mesh, 6000, 0)
        keep = voxel_thin(s.points, 0.08)
        P, N = s.points[keep], s.normals[keep]
        _, nbr = cKDTree(P).query(P, k=16)
        n, k = nbr.shape
        pairs = NeighbourhoodPairs(np.repeat(np.arange(n), k), nbr.ravel(), np.full(n, float(k)))
        cloud = cast(Mesh, Cloud(P, N))
        nbar = N[nbr].mean(axis=1)
        nbar /= np.linalg.norm(nbar, axis=1, keepdims=True)
        planes = two_planes(cloud, pairs, moment_fit(cloud, pairs, nbar), np.full(n, 0.08))
        es, valid = compiled(P, N, nbr, 0.08)
        agree = valid == planes.valid
        assert agree.mean() > 0.995  # a fit on the edge of degeneracy may flip
        both = valid & planes.valid
        assert both.sum() > 100
        np.testing.assert_allclose(es[both], edge_strength(cloud, planes)[both], atol=1e-6)
