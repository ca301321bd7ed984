"""Degenerate input gets a clear, typed error or a defined result, never a crash."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from meshmark.core import api
from meshmark.core.errors import (
    DegenerateMeshError,
    InvalidMeshError,
    MeshmarkError,
    MeshTooSmallError,
)
from meshmark.core.mesh import Mesh
from meshmark.testing.shapes import blob, icosphere


def flat_patch(n: int = 20) -> Mesh:
    s = np.linspace(0, 1, n)
    x, y = np.meshgrid(s, s)
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return Mesh.from_arrays(V, np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))


@pytest.mark.parametrize("profile", ["robust", "paper"])
def test_flat_patch_is_refused_as_degenerate(profile):
    with pytest.raises(DegenerateMeshError, match="flat"):
        api.analyze(flat_patch(), profile)


@pytest.mark.parametrize("profile", ["robust", "paper"])
def test_one_triangle_is_refused(profile):
    mesh = Mesh.from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(DegenerateMeshError):
        api.analyze(mesh, profile)


@pytest.mark.parametrize(
    ("vertices", "faces", "reason"),
    [
        ([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], [[0, 1, 2]], "NaN or infinite"),
        ([[0, 0, 0], [1, 0, np.inf], [0, 1, 0]], [[0, 1, 2]], "NaN or infinite"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], "out of range"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3), int), "no faces"),
        ([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], r"\(n, 3\)"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2, 3]], "triangles"),
    ],
)
def test_invalid_arrays_raise_a_one_line_reason(vertices, faces, reason):
    with pytest.raises(InvalidMeshError, match=reason) as info:
        Mesh.from_arrays(np.array(vertices, float), np.array(faces))
    assert "\n" not in str(info.value)


def test_zero_area_faces_everywhere_are_refused():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    with pytest.raises(DegenerateMeshError, match="zero area"):
        api.analyze(Mesh.from_arrays(V, [[0, 1, 2], [1, 2, 3]]))


@pytest.mark.parametrize("profile", ["robust", "paper"])
def test_isolated_vertices_and_zero_area_faces_do_not_disturb_a_good_mesh(profile):
    good = icosphere(4)
    V = np.vstack([good.vertices, [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]])  # two isolated vertices
    F = np.vstack([good.faces, [[0, 0, 1]]])  # a zero-area face
    analysis = api.analyze(Mesh.from_arrays(V, F), profile)
    assert analysis.mesh.n_vertices == len(V)


def test_non_manifold_edges_give_a_defined_result():
    a = icosphere(3)
    b = icosphere(3)
    # glue a second sphere sharing one edge: that edge now has four faces
    Vb = b.vertices + np.array([2.0, 0.0, 0.0])
    shift = len(a.vertices)
    Fb = b.faces + shift
    e0, e1 = a.faces[0][:2]
    Fb = np.where(Fb == shift + b.faces[0][0], e0, Fb)
    Fb = np.where(Fb == shift + b.faces[0][1], e1, Fb)
    mesh = Mesh.from_arrays(np.vstack([a.vertices, Vb]), np.vstack([a.faces, Fb]))
    for profile in ("robust", "paper"):
        analysis = api.analyze(mesh, profile)
        assert analysis.mesh is mesh


def test_fewer_vertices_than_the_payload_needs_is_a_clear_error():
    mesh = icosphere(2)  # 162 vertices
    with pytest.raises(MeshTooSmallError, match="cannot carry 256 bits"):
        api.create_key(api.analyze(mesh), 256)


def test_unknown_profile_is_a_clear_error():
    with pytest.raises(MeshmarkError, match="unknown profile"):
        api.analyze(icosphere(2), "nope")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(min_value=3, max_value=40),
    m=st.integers(min_value=1, max_value=60),
    seed=st.integers(min_value=0, max_value=10_000),
    scale=st.sampled_from([1e-12, 1.0, 1e12]),
)
def test_random_triangle_soups_never_crash(n, m, seed, scale):
    rng = np.random.default_rng(seed)
    V = rng.normal(size=(n, 3)) * scale
    F = rng.integers(0, n, size=(m, 3))
    mesh = Mesh.from_arrays(V, F)
    for profile in ("robust", "paper"):
        try:
            analysis = api.analyze(mesh, profile)
            key = api.create_key(analysis, 8, target_snr_db=40.0)
            assert key.n_bits == 8 and key.profile == profile
        except MeshmarkError as err:  # a typed refusal with a one-line reason is defined too
            assert str(err) and "\n" not in str(err)


def test_marking_a_copy_twice_with_the_same_key_is_idempotent_in_its_bits():
    from meshmark.core.hashing import owner_codeword

    mesh = blob(4, seed=5)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 16, target_snr_db=55.0)
    bits = owner_codeword(key.secret, "x", 16)
    once = mesh.with_vertices(api.embed(analysis, key, bits, 55.0).vertices)
    twice = once.with_vertices(api.embed(api.analyze(once), key, bits, 55.0).vertices)
    assert np.array_equal(api.extract(api.analyze(twice), key).bits, bits)
