"""The paper profile (Kuo et al. 2009): edge vertices where creases are, the same under any pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from meshmark.core import paper
from meshmark.core.paper import smallest_move
from meshmark.testing import attacks
from meshmark.testing.shapes import box, extruded_polygon, icosphere, rounded_box


def sharp_vertices(mesh, degrees: float = 20.0) -> np.ndarray:
    """Vertices on an edge whose two faces meet at more than ``degrees``."""
    F, N = mesh.faces, mesh.face_normals
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(len(F)), 3)
    order = np.lexsort((E[:, 1], E[:, 0]))
    E, face = E[order], face[order]
    pair = np.flatnonzero(np.all(E[1:] == E[:-1], axis=1))
    cos = np.sum(N[face[pair]] * N[face[pair + 1]], axis=1)
    sharp = pair[cos < np.cos(np.radians(degrees))]
    out = np.zeros(mesh.n_vertices, bool)
    out[E[sharp].ravel()] = True
    return out


def within(mesh, sources: np.ndarray, hops: int) -> np.ndarray:
    d = dijkstra(mesh.adjacency.astype(float), indices=np.flatnonzero(sources), unweighted=True,
                 min_only=True)  # fmt: skip
    return d <= hops


@pytest.mark.parametrize("mesh", [box(12), extruded_polygon()], ids=["box", "hexagonal-prism"])
def test_edge_vertices_lie_on_known_creases(mesh):
    edges = paper.analyze(mesh).is_edge
    creases = sharp_vertices(mesh)
    assert edges.sum() >= 10
    # every edge vertex is at most one neighbourhood radius (3 rings) from a crease
    assert within(mesh, creases, 3)[edges].mean() == 1.0
    # and most crease vertices have an edge vertex within 2 rings
    assert within(mesh, edges, 2)[creases].mean() >= 0.85


def test_edge_vertices_on_a_filleted_box_sit_on_the_fillets():
    mesh = rounded_box(5)
    edges = paper.analyze(mesh).is_edge
    rel = np.sort(np.abs(mesh.vertices) / np.array([1.0, 0.7, 0.5]), axis=1)
    on_fillet = rel[:, 1] > 0.7  # two coordinates near the extent: an edge or corner region
    assert edges.sum() >= 50
    assert on_fillet[edges].mean() >= 0.9  # measured 0.96
    assert on_fillet.mean() < 0.4  # while fillets are a third of the surface (0.35)


@pytest.mark.parametrize("subdivisions", [4, 5])
def test_smooth_sphere_has_almost_no_edge_vertices(subdivisions):
    edges = paper.analyze(icosphere(subdivisions)).is_edge
    assert edges.mean() < 0.03
    assert paper.analyze(box(12)).is_edge.mean() > 0.15  # the same detector does fire on creases


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edge_set_and_strength_do_not_change_under_similarity_transforms(seed):
    mesh = rounded_box(4)
    base = paper.analyze(mesh)
    moved = paper.analyze(attacks.random_rigid(mesh, seed=seed, scale=[0.01, 3.0, 700.0][seed]))
    assert np.array_equal(base.is_edge, moved.is_edge)
    valid = base.planes.valid
    # ES is scale-free: equal up to floating point (relative 1e-6)
    np.testing.assert_allclose(moved.es[valid], base.es[valid], rtol=1e-6, atol=1e-9)


def test_edge_set_follows_the_vertices_under_reordering():
    mesh = box(10)
    rng = np.random.default_rng(9)
    perm = rng.permutation(mesh.n_vertices)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    shuffled = mesh.from_arrays(
        mesh.vertices[perm], inverse[mesh.faces][rng.permutation(mesh.n_faces)]
    )
    base, other = paper.analyze(mesh), paper.analyze(shuffled)
    assert np.array_equal(base.is_edge[perm], other.is_edge)
    np.testing.assert_allclose(base.es[perm], other.es, rtol=1e-9, atol=1e-12)


def test_smallest_move_meets_condition_22_exactly():
    rng = np.random.default_rng(0)
    a1, b1, a2, b2 = rng.normal(size=(4, 1000))
    sign = np.where(rng.random(1000) < 0.5, 1.0, -1.0)
    alpha = 0.3
    beta = smallest_move(a1, b1, a2, b2, sign, alpha)
    ok = np.isfinite(beta)
    d = np.abs(a1 + b1 * beta) - np.abs(a2 + b2 * beta)
    # where no step is returned, none exists: a dense scan of steps never meets the condition
    grid = np.linspace(-50, 50, 20001)[:, None]
    scan = sign * (np.abs(a1 + b1 * grid) - np.abs(a2 + b2 * grid))
    assert not np.any(scan[:, ~ok] >= alpha + 1e-6)
    assert ok.mean() > 0.8
    np.testing.assert_allclose((sign * d)[ok], alpha, atol=1e-9)
    # where the condition does not hold yet (the only carriers that are moved), no smaller move
    # works: the scanned steps that meet it are never shorter than the one returned
    needs = sign * (np.abs(a1) - np.abs(a2)) < alpha
    meets = scan >= alpha - 1e-6
    shortest = np.where(meets, np.abs(grid), np.inf).min(axis=0)
    check = ok & needs & np.isfinite(shortest)
    assert np.all(np.abs(beta[check]) <= shortest[check] + 0.01)


@pytest.mark.slow
def test_one_pass_moves_only_edge_vertices_along_their_normal_to_meet_condition_22():
    """What the paper's embedding does (section 3.2): each edge vertex (a carrier) moves along its
    averaged normal n-bar by the smallest step that gives |H1| - |H2| its bit's sign with margin
    alpha (condition 22, in the planes of the original); nothing else moves. Whether the copy
    then reads its bits is measured in bench/paper, not promised here."""
    from meshmark.core import api
    from meshmark.core.hashing import prf_bits

    mesh = rounded_box(5)
    analysis = api.analyze(mesh, "paper")
    key = api.create_key(analysis, 64, secret=b"p" * 32, params={"passes": 1})
    bits = prf_bits(key.secret, "test", 64)
    marked = api.embed(analysis, key, bits, 50.0)
    assert marked.snr_db >= 50.0
    alpha = marked.strength
    assert paper.STRENGTH_RANGE[0] < alpha < paper.STRENGTH_RANGE[1]

    move = marked.vertices - mesh.vertices
    moved = np.linalg.norm(move, axis=1) > 0
    assert np.count_nonzero(moved) > 0 and not np.any(moved & ~analysis.is_edge)
    along = np.cross(move[moved], analysis.normals_bar[moved])
    assert np.allclose(along, 0.0, atol=1e-12)

    carriers, bit = paper.carrier_bits(analysis, key)
    want = np.where(bits[bit], 1.0, -1.0)
    h1, h2 = analysis.planes.distances(marked.vertices)
    margin = want * (np.abs(h1) - np.abs(h2))[carriers]
    assert np.all(margin[moved[carriers]] >= alpha - 1e-9)
    h1, h2 = analysis.planes.distances(mesh.vertices)
    before = want * (np.abs(h1) - np.abs(h2))[carriers]
    assert np.all(before[moved[carriers]] < alpha)  # only carriers that did not meet it moved


def test_omitted_bits_are_predicted_from_their_image_neighbours():
    """The paper's option: an erased bit of a square image takes its 4-neighbours' majority."""
    from meshmark.core.statistics import SoftBits

    image = np.zeros((4, 4), bool)
    image[:, 2:] = True  # left half 0, right half 1
    z = np.where(image.ravel(), 1.0, -1.0)
    erased = np.zeros(16, bool)
    erased[[5, 10]] = True  # one inside each half
    soft = SoftBits(z=np.where(erased, 0.0, z), erased=erased, carriers=np.ones(16, np.int64))
    np.testing.assert_array_equal(paper.predict_omitted(soft), image.ravel())
