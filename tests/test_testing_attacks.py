"""Each benchmark attack of meshmark.testing.attacks does what its name says."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.testing import attacks, shapes
from meshmark.testing.meshlab_metrics import hausdorff_distance


@pytest.fixture(scope="module")
def sphere() -> Mesh:
    return shapes.icosphere(3)


@pytest.fixture(scope="module")
def rough(sphere) -> Mesh:
    """The unit sphere with a little radial noise: something for smoothing to remove."""
    rng = np.random.default_rng(3)
    V = sphere.vertices * (1.0 + 0.02 * rng.standard_normal(sphere.n_vertices))[:, None]
    return sphere.with_vertices(V)


def roughness(mesh: Mesh) -> float:
    """Relative spread of the radii: the noise left on a (once) unit sphere."""
    r = np.linalg.norm(mesh.vertices, axis=1)
    return float(np.std(r) / np.mean(r))


def diagonal(mesh: Mesh) -> float:
    return float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))


def n_edges(mesh: Mesh) -> int:
    return len(mesh.edges)


def test_laplacian_one_step_is_the_umbrella_operator(rough):
    out = attacks.laplacian_smooth(rough, 1, lam=0.03)
    A = rough.adjacency
    deg = np.asarray(A.sum(axis=1)).ravel()
    expected = rough.vertices + 0.03 * (A @ rough.vertices / deg[:, None] - rough.vertices)
    np.testing.assert_allclose(out.vertices, expected, atol=1e-12)
    assert np.array_equal(out.faces, rough.faces)


def test_laplacian_smooths_more_with_more_iterations(rough):
    levels = [roughness(attacks.laplacian_smooth(rough, n)) for n in (0, 10, 30, 50)]
    assert levels[0] == pytest.approx(roughness(rough))
    assert all(b < 0.9 * a for a, b in zip(levels, levels[1:], strict=False))


def test_taubin_smooths_without_shrinking(rough):
    out = attacks.taubin_smooth(rough)
    assert np.array_equal(out.faces, rough.faces)
    assert roughness(out) < 0.5 * roughness(rough)
    radius = np.linalg.norm(out.vertices, axis=1).mean()
    assert radius == pytest.approx(np.linalg.norm(rough.vertices, axis=1).mean(), rel=0.01)
    # plain Laplacian steps of the same lambda shrink the sphere far more
    shrunk = attacks.laplacian_smooth(rough, 10, lam=0.5)
    assert 1.0 - np.linalg.norm(shrunk.vertices, axis=1).mean() > 5 * abs(1.0 - radius)


@pytest.mark.parametrize("bits", [7, 8])
def test_quantise_rounds_each_coordinate_to_the_levels(rough, bits):
    out = attacks.quantise(rough, bits)
    lo, hi = rough.vertices.min(axis=0), rough.vertices.max(axis=0)
    level = (hi - lo) / (2**bits - 1)
    for axis in range(3):
        assert len(np.unique(out.vertices[:, axis])) <= 2**bits
    assert np.all(np.abs(out.vertices - rough.vertices) <= 0.5 * level + 1e-12)
    np.testing.assert_allclose(out.vertices.min(axis=0), lo)
    np.testing.assert_allclose(out.vertices.max(axis=0), hi)
    assert not np.allclose(out.vertices, rough.vertices)


def test_quantise_keeps_a_flat_axis(sphere):
    flat = sphere.with_vertices(sphere.vertices * np.array([1.0, 1.0, 0.0]))
    assert np.all(np.isfinite(attacks.quantise(flat, 8).vertices))


def test_midpoint_subdivision_splits_every_edge_and_keeps_the_surface(sphere):
    out = attacks.subdivide_midpoint(sphere)
    assert out.n_vertices == sphere.n_vertices + n_edges(sphere)
    assert out.n_faces == 4 * sphere.n_faces
    assert hausdorff_distance(sphere, out)["max"] < 1e-9 * diagonal(sphere)
    # the old vertices stay where they were
    old = {tuple(v) for v in np.round(sphere.vertices, 12)}
    assert old <= {tuple(v) for v in np.round(out.vertices, 12)}


def test_loop_subdivision_splits_every_edge_and_moves_the_old_vertices(sphere):
    out = attacks.subdivide_loop(sphere)
    assert out.n_vertices == sphere.n_vertices + n_edges(sphere)
    assert out.n_faces == 4 * sphere.n_faces
    r = np.linalg.norm(out.vertices, axis=1)
    assert np.all(r < 1.0 + 1e-9) and np.all(r > 0.97)  # pulled inside the convex sphere
    old = {tuple(v) for v in np.round(sphere.vertices, 9)}
    assert not old & {tuple(v) for v in np.round(out.vertices, 9)}
    assert hausdorff_distance(sphere, out)["max"] < 0.02 * diagonal(sphere)


def test_isotropic_remeshing_replaces_the_vertices_near_the_surface():
    mesh = shapes.blob(3)
    target = attacks.mean_edge_length(mesh)
    out = attacks.remesh_isotropic(mesh)
    assert out.n_vertices != mesh.n_vertices
    assert abs(out.n_vertices - mesh.n_vertices) < 0.5 * mesh.n_vertices  # same resolution
    assert attacks.mean_edge_length(out) == pytest.approx(target, rel=0.3)
    shared = {tuple(v) for v in np.round(mesh.vertices, 9)}
    kept = sum(tuple(v) in shared for v in np.round(out.vertices, 9))
    assert kept < 0.1 * out.n_vertices
    assert hausdorff_distance(mesh, out)["max"] < 0.01 * diagonal(mesh)


def test_sdf_resampling_reextracts_a_closed_surface_near_the_original():
    mesh = shapes.blob(3)
    h = attacks.mean_edge_length(mesh)
    out = attacks.sdf_resample(mesh)
    assert out.n_vertices != mesh.n_vertices
    shared = {tuple(v) for v in np.round(mesh.vertices, 9)}
    assert not shared & {tuple(v) for v in np.round(out.vertices, 9)}
    # closed: every edge borders exactly two faces
    F = out.faces
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    d = hausdorff_distance(mesh, out)
    assert d["max"] < h and d["rms"] < 0.25 * h


def test_sdf_resampling_follows_the_cell_size():
    mesh = shapes.blob(3)
    h = attacks.mean_edge_length(mesh)
    coarse, fine = attacks.sdf_resample(mesh, 2 * h), attacks.sdf_resample(mesh, h)
    assert coarse.n_vertices < 0.5 * fine.n_vertices


def test_average_is_the_vertex_mean(sphere, rough):
    out = attacks.average([sphere, rough])
    np.testing.assert_allclose(out.vertices, 0.5 * (sphere.vertices + rough.vertices))
    assert np.array_equal(out.faces, sphere.faces)
