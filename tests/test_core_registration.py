"""Registration of attacked copies to their original's reference (meshmark.core.registration)."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.errors import CorruptReferenceError
from meshmark.core.mesh import Mesh
from meshmark.core.registration import (
    Reference,
    align,
    build_reference,
    describe_suspect,
    register,
    registered_part,
)
from meshmark.core.registration.descriptors import DIM
from meshmark.core.registration.reference import MAX_BYTES
from meshmark.testing import attacks, shapes
from meshmark.testing.leak_attacks import make_leak, registration_error, with_noise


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


def _best_error(found, leak, original) -> float:
    return min(registration_error(a.matrix, leak, original) for a in found)


@pytest.mark.parametrize(
    ("kind", "seed", "fraction"),
    [("a", 1, 0.3), ("a", 2, 0.5), ("b", 3, 0.4), ("c", 4, 0.0), ("d", 5, 0.3)],
)
def test_cropped_moved_or_merged_copies_are_registered(blob, blob_reference, kind, seed, fraction):
    leak = make_leak(blob, kind, seed, fraction, other=shapes.rounded_box(4))
    found = register(blob_reference, describe_suspect(leak.mesh))
    assert found, f"{leak.name}: no alignment"
    assert _best_error(found, leak, blob) < TOLERANCE, leak.name
    assert found[0].model == "similarity"


def test_crop_alignment_explains_the_crop_and_part_of_the_reference(blob, blob_reference):
    cropped = attacks.crop(blob, 0.3, np.array([0.3, -0.5, 0.8]))
    suspect, truth = _moved(cropped, seed=1, scale=3.0)
    found = register(blob_reference, describe_suspect(suspect))
    assert found, "no alignment"
    best = found[0]
    assert _error(best.matrix, truth, suspect.vertices, blob_reference.radius) < TOLERANCE
    assert best.overlap > 0.9  # all of the crop is the asset
    assert 0.5 < best.coverage < 0.85  # about 70 % of the original is there
    assert best.rmse < 1e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_axis_scaled_and_reposed_copy_is_registered_with_per_axis_scales(
    blob, blob_reference, seed
):
    leak = make_leak(blob, "e", seed)
    found = register(blob_reference, describe_suspect(leak.mesh))
    assert found, "no alignment"
    assert _best_error(found, leak, blob) < TOLERANCE
    assert found[0].model == "axes"


@pytest.mark.parametrize(
    ("direction", "factors", "noise"),
    [((1.0, 0.0, 0.0), (0.5, 1.0, 1.0), 0.0), ((0.4, -0.8, 0.3), (1.5, 1.5, 0.8), 0.005)],
)
def test_a_crop_stretched_in_place_is_registered_with_per_axis_scales(
    blob, blob_reference, direction, factors, noise
):
    """A crop's whitened view does not repeat the whole's and its stretched descriptors do not
    match: the last resort, the in-place starts, finds it (bench/paper/TABLE9.md)."""
    cropped = attacks.crop(blob, 0.5, np.asarray(direction) / np.linalg.norm(direction))
    k = np.asarray(factors)
    about = cropped.vertices.mean(axis=0) + 0.2 * blob_reference.radius
    suspect = cropped.with_vertices((cropped.vertices - about) * k + about)
    if noise:
        suspect = attacks.add_noise(suspect, noise, seed=1)
    truth = np.eye(4)
    truth[:3, :3] = np.diag(1.0 / k)
    truth[:3, 3] = about - about / k
    features = describe_suspect(suspect)
    assert register(blob_reference, features) == []  # neither descriptors nor whitening
    found = align.register_in_place(blob_reference, features)
    assert found, "no alignment"
    tolerance = TOLERANCE if not noise else 3 * TOLERANCE  # 0.5 % noise: 2.3e-3 measured
    points = (cropped.vertices - about) * k + about  # the suspect before the noise
    assert _error(found[0].matrix, truth, points, blob_reference.radius) < tolerance
    assert found[0].model == "axes"


def test_noisy_copy_is_registered(blob, blob_reference):
    leak = with_noise(make_leak(blob, "a", 6, 0.3), 0.003, 0, blob)
    found = register(blob_reference, describe_suspect(leak.mesh))
    assert found and _best_error(found, leak, blob) < TOLERANCE


@pytest.mark.parametrize(
    "suspect",
    [
        lambda: shapes.blob(5, seed=5),  # another organic shape
        lambda: make_leak(shapes.blob(5, seed=5), "c", 1, other=shapes.box(8)).mesh,
        lambda: shapes.icosphere(5),  # no keypoints at all
        lambda: make_leak(shapes.extruded_polygon(6, 20, 12), "a", 2, 0.3).mesh,
    ],
    ids=["blob", "blob-scene", "sphere", "prism-crop"],
)
def test_an_unrelated_suspect_gives_no_alignment(blob_reference, suspect):
    assert register(blob_reference, describe_suspect(suspect())) == []


def test_registered_part_leaves_the_scene_out(blob, blob_reference):
    leak = make_leak(blob, "c", 7, other=shapes.rounded_box(4))
    found = register(blob_reference, describe_suspect(leak.mesh))
    assert found
    part = registered_part(leak.mesh, blob_reference, found[0])
    assert part is not None
    assert abs(part.n_vertices - blob.n_vertices) <= 0.01 * blob.n_vertices
    assert float(np.max(np.abs(part.vertices))) < 1.1 * float(np.max(np.abs(blob.vertices)))


def test_a_registered_marked_copy_names_its_owner():
    """The acceptance measure: the key read on the registered part of a cropped, re-posed marked
    copy names the owner; the unregistered copy names nobody."""
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword

    original = shapes.blob(4, seed=11)
    analysis = api.analyze(original)
    key = api.create_key(analysis, n_bits=64, secret=bytes(range(32)))
    owners = {o: owner_codeword(key.secret, o, 64) for o in ("alice", "bob")}
    marked = original.with_vertices(api.embed(analysis, key, owners["alice"]).vertices)
    leak = make_leak(marked, "a", 3, 0.3)
    reference = build_reference(original)
    found = register(reference, describe_suspect(leak.mesh))
    assert found
    unregistered = api.detect(api.analyze(leak.mesh), key, owners, n_candidates=2)
    assert unregistered["alice"].false_alarm_probability > 1e-2
    part = registered_part(leak.mesh, reference, found[0])
    assert part is not None
    scores = api.detect(api.analyze(part), key, owners, n_candidates=2 * len(found))
    assert scores["alice"].false_alarm_probability < 1e-6
    assert scores["bob"].false_alarm_probability > 1e-2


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


@pytest.mark.slow  # a 1M-vertex mesh and two references of it: ~20 s on a quiet machine
def test_reference_is_bounded_and_deterministic_on_a_million_vertices():
    """A 1M-vertex asset (a bumpy torus, 1000 x 1000) gets a reference under MAX_BYTES, the same
    bytes twice."""
    n = 1000
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False),
                       np.linspace(0, 2 * np.pi, n, endpoint=False), indexing="ij")  # fmt: skip
    r = 0.35 + 0.03 * np.sin(5 * u) * np.cos(3 * v)
    V = np.stack([(1 + r * np.cos(v)) * np.cos(u), (1 + r * np.cos(v)) * np.sin(u),
                  r * np.sin(v)], axis=-1).reshape(-1, 3)  # fmt: skip
    i = np.arange(n)[:, None] * n + np.arange(n)[None, :]
    right = ((np.arange(n)[:, None] + 1) % n) * n + np.arange(n)[None, :]
    up = np.arange(n)[:, None] * n + (np.arange(n)[None, :] + 1) % n
    diag = ((np.arange(n)[:, None] + 1) % n) * n + (np.arange(n)[None, :] + 1) % n
    F = np.concatenate([np.stack([i, right, diag], -1).reshape(-1, 3),
                        np.stack([i, diag, up], -1).reshape(-1, 3)])  # fmt: skip
    mesh = Mesh.from_arrays(V, F)
    assert mesh.n_vertices == 1_000_000
    data = build_reference(mesh).to_bytes()
    assert len(data) <= MAX_BYTES
    assert build_reference(mesh).to_bytes() == data


def test_an_unknown_format_version_is_refused(blob_reference):
    import struct
    import zlib

    data = bytearray(blob_reference.to_bytes())
    data[5] = 99  # the version byte, after the magic
    body = bytes(data[:-4])
    data[-4:] = struct.pack("<I", zlib.crc32(body))
    with pytest.raises(CorruptReferenceError, match="format 99"):
        Reference.from_bytes(bytes(data))


def _as_format_1(reference: Reference) -> bytes:
    """``reference``'s bytes as format 1 wrote them (no symmetry section)."""
    import struct
    import zlib

    data = reference.to_bytes()[:-4]
    data = data[: len(data) - 4 - 2 * DIM * len(reference.wide_descriptors)]  # format 3's
    n = struct.unpack_from("<I", data, len(data) - 4 - 96 * len(reference.symmetries))[0]
    assert n == len(reference.symmetries)
    body = bytearray(data[: len(data) - 4 - 96 * n])
    body[5] = 1  # the version byte, after the magic
    return bytes(body) + struct.pack("<I", zlib.crc32(bytes(body)))


@pytest.fixture(scope="module")
def box_reference() -> Reference:
    return build_reference(shapes.rounded_box(4))


def test_a_boxs_half_turns_are_its_symmetries_and_a_blob_has_none(blob_reference, box_reference):
    assert blob_reference.symmetries is not None and len(blob_reference.symmetries) == 0
    from meshmark.core.registration.symmetry import is_rigid

    S = box_reference.symmetries
    assert S is not None
    rigid = [M for M in S if is_rigid(M)]
    assert len(rigid) == 3  # 2 x 1.4 x 1: a half-turn about each axis
    assert len(S) == 23  # and the axis maps: 6 axis permutations x 4 signs, less the identity
    P = np.asarray(box_reference.points, np.float64)
    for M in S:
        moved = P @ M[:3, :3].T + M[:3, 3]
        assert np.median(box_reference.tree.query(moved)[0]) < box_reference.spacing
    for M in rigid:
        np.testing.assert_allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-2)
        assert np.trace(M[:3, :3]) == pytest.approx(-1.0, abs=0.05)  # a half-turn


def test_symmetries_round_trip_and_a_format_1_reference_still_reads(box_reference):
    back = Reference.from_bytes(box_reference.to_bytes())
    np.testing.assert_allclose(back.symmetries, box_reference.symmetries)
    old = Reference.from_bytes(_as_format_1(box_reference))
    assert old.symmetries is None  # not recorded: the scan finds them (registered.symmetries)
    np.testing.assert_array_equal(old.points, box_reference.points)
    from meshmark.pipeline.registered import symmetries

    # found again from the stored (float16) normals: the same rotations to rounding
    np.testing.assert_allclose(symmetries(old), box_reference.symmetries, atol=1e-4)


def test_a_symmetric_copy_is_read_in_every_pose_and_one_is_the_true_one(box_reference):
    """A cropped, re-posed rounded box: among the readings (alignments composed with the
    symmetries) one maps it where it was cut from."""
    from meshmark.pipeline.registered import MAX_ALIGNMENTS, poses

    original = shapes.rounded_box(4)
    errors = []
    for seed in (1, 2, 3):
        leak = make_leak(original, "a", seed, 0.3)
        found = register(box_reference, describe_suspect(leak.mesh))
        assert found
        readings = poses(box_reference, found)
        assert len(found) < len(readings) <= MAX_ALIGNMENTS
        errors.append(min(registration_error(M, leak, original) for _, M in readings))
    assert max(errors) < TOLERANCE


def test_an_axis_scaled_box_is_read_with_its_axes_swapped_too():
    """A stretched box fits as well with its axes permuted: one of the readings is the true
    map."""
    from meshmark.pipeline.registered import poses

    original = shapes.box(20)
    reference = build_reference(original)
    for seed in (0, 2):
        leak = make_leak(original, "e", seed)
        readings = poses(reference, register(reference, describe_suspect(leak.mesh)))
        assert min(registration_error(M, leak, original) for _, M in readings) < TOLERANCE


def test_registered_part_can_keep_the_suspects_vertex_indices(blob, blob_reference):
    leak = make_leak(blob, "c", 7, other=shapes.rounded_box(4))
    (alignment, *_) = register(blob_reference, describe_suspect(leak.mesh))
    whole = registered_part(leak.mesh, blob_reference, alignment, keep_vertices=True)
    part = registered_part(leak.mesh, blob_reference, alignment)
    assert whole is not None and part is not None
    assert whole.n_vertices == leak.mesh.n_vertices and whole.n_faces == part.n_faces
    assert np.unique(whole.faces).size == part.n_vertices


def test_a_scene_sampled_at_the_cap_is_also_described_part_by_part(blob, blob_reference):
    """A crop of the blob on a ground slab 12 radii square: the whole scene's sample hits the
    cap, so its largest components are described alone, and the blob's part registers."""
    from meshmark.core.registration.sampling import MAX_DENSE
    from meshmark.pipeline.registered import part_features

    direction = np.array([0.3, 1.0, 0.2])
    part = attacks.crop(blob, 0.3, direction / np.linalg.norm(direction))
    V = blob.vertices
    r = float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    slab = shapes.box(12, (6.0 * r, 6.0 * r, 0.1 * r))
    slab = slab.with_vertices(slab.vertices + [0.0, 0.0, V[:, 2].min() - 0.2 * r])
    suspect = Mesh.from_arrays(np.vstack([part.vertices, slab.vertices]),
                               np.vstack([part.faces, slab.faces + part.n_vertices]))
    features = describe_suspect(suspect)
    assert len(features.sample.points) >= MAX_DENSE
    parts = part_features(suspect, features)
    assert 1 <= len(parts) <= 2
    assert part_features(suspect, features) is parts  # once per scan
    found = [a for p in parts for a in register(blob_reference, p)]
    assert found
    P = part.vertices
    errors = [np.max(np.linalg.norm(P @ a.matrix[:3, :3].T + a.matrix[:3, 3] - P, axis=1)) / r
              for a in found]
    assert min(errors) < TOLERANCE
    small = describe_suspect(blob)
    assert part_features(blob, small) == []  # not capped: nothing more to describe


def test_a_noisy_cropped_moved_copy_registers_past_the_fixed_residual_gate(blob, blob_reference):
    """Noise of 2 % of the radius alone keeps the right alignment's residual above MAX_RMSE: the
    gate relative to the suspect's own roughness accepts it; an unrelated noisy mesh gives none."""
    from meshmark.core.registration import align

    leak = with_noise(make_leak(blob, "a", 13, 0.3), 0.02, 0, blob)
    suspect = describe_suspect(leak.mesh)
    found = register(blob_reference, suspect)
    assert found, "no alignment"
    best = min(found, key=lambda a: registration_error(a.matrix, leak, blob))
    assert registration_error(best.matrix, leak, blob) < 0.1  # a wrong alignment is off ~2 radii
    assert best.rmse > align.MAX_RMSE  # the fixed gate alone refused it
    other = shapes.blob(5, seed=5)
    unrelated = with_noise(make_leak(other, "a", 2, 0.3), 0.02, 0, other)
    assert register(blob_reference, describe_suspect(unrelated.mesh)) == []


def test_cached_roughness_equals_the_direct_floor() -> None:
    """The per-suspect offsets cache gives the gate exactly the roughness the direct
    computation does, whichever rows earlier alignments reached."""
    from scipy.spatial import cKDTree

    from meshmark.core.registration import roughness

    rng = np.random.default_rng(0)
    P = rng.normal(size=(3000, 3))
    P = P / np.linalg.norm(P, axis=1, keepdims=True) + rng.normal(scale=0.01, size=P.shape)
    tree = cKDTree(P)
    cached = roughness.Offsets(P, tree)
    for _ in range(4):
        rows = rng.integers(0, len(P), 600)
        assert cached.floor(rows, 0.95) == roughness.floor(P, tree, rows, 0.95)
    assert cached.floor(np.zeros(0, np.int64), 0.95) == 0.0
