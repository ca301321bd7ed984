"""The attacks of the paper's Table 3 and of Wang et al. 2010's benchmark, for the demo, tests and
benchmarks.

Noise follows Wang et al. 2010 (uniform per coordinate, amplitude = level x mean distance from the
vertices to their centroid); simplification is MeshLab's quadric edge collapse; cropping removes
the given fraction of vertices on one side of a plane; scaling multiplies world axes. Wang et al.
2010's smoothing is the uniform Laplacian with a deformation factor lambda, its quantisation
rounds each coordinate to 2^bits levels over the bounding box, its subdivisions are one step of
Loop's and of the midpoint scheme (MeshLab's). Resampling attacks that replace the connectivity:
MeshLab's isotropic explicit remeshing and the re-extraction of the surface from a signed distance
field (MeshLab's uniform resampling, marching cubes), both at the input's mean edge length so the
copy keeps its resolution.
"""

from __future__ import annotations

import numpy as np
import pymeshlab

from meshmark.core.mesh import Mesh


def add_noise(mesh: Mesh, level: float, seed: int = 0) -> Mesh:
    """Uniform noise in [-A, A] per coordinate, A = ``level`` x mean vertex-centroid distance."""
    V = mesh.vertices
    amplitude = level * np.linalg.norm(V - V.mean(axis=0), axis=1).mean()
    rng = np.random.default_rng(seed)
    return mesh.with_vertices(V + rng.uniform(-amplitude, amplitude, V.shape))


def simplify(mesh: Mesh, fraction_removed: float) -> Mesh:
    """Quadric edge collapse (MeshLab) down to (1 - ``fraction_removed``) of the faces."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces))
    target = max(4, int(round(mesh.n_faces * (1.0 - fraction_removed))))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target, preservenormal=True, preservetopology=True, qualitythr=0.3
    )
    ms.meshing_remove_unreferenced_vertices()
    out = ms.current_mesh()
    return Mesh.from_arrays(out.vertex_matrix(), out.face_matrix())


def crop(mesh: Mesh, fraction_removed: float, axis: int | np.ndarray = 0) -> Mesh:
    """Cut by a plane normal to ``axis`` (an index or a direction) so that ``fraction_removed`` of
    the vertices go; keeps the faces whose three corners stay, renumbers the vertices."""
    V = mesh.vertices
    direction = np.asarray(axis, float) if np.ndim(axis) else np.eye(3)[int(axis)]
    height = V @ direction
    cut = np.quantile(height, fraction_removed)
    keep = height >= cut
    faces = mesh.faces[keep[mesh.faces].all(axis=1)]
    used = np.unique(faces)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return Mesh.from_arrays(V[used], remap[faces])


def scale_axes(mesh: Mesh, factors: tuple[float, float, float]) -> Mesh:
    """Multiply x, y, z by ``factors`` (about the origin)."""
    return mesh.with_vertices(mesh.vertices * np.asarray(factors, float))


def random_rigid(mesh: Mesh, seed: int = 0, scale: float = 1.0) -> Mesh:
    """A random rotation, translation and uniform scale (for invariance tests)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    t = rng.normal(size=3) * 10.0
    return mesh.with_vertices(scale * mesh.vertices @ q.T + t)


def shuffle_order(mesh: Mesh, seed: int = 0) -> Mesh:
    """Same surface, vertices and faces listed in a random order."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(mesh.n_vertices)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    faces = inverse[mesh.faces][rng.permutation(mesh.n_faces)]
    return Mesh.from_arrays(mesh.vertices[perm], faces)


LAPLACIAN_LAMBDA = 0.03  # Wang et al. 2010's deformation factor


def _meshset(mesh: Mesh) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces))
    return ms


def _current(ms: pymeshlab.MeshSet) -> Mesh:
    out = ms.current_mesh()
    return Mesh.from_arrays(out.vertex_matrix(), out.face_matrix())


def mean_edge_length(mesh: Mesh) -> float:
    """Mean length of the faces' edges (each interior edge counted twice, as its two faces)."""
    V, F = mesh.vertices, mesh.faces
    return float(np.mean(np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2)))


def laplacian_smooth(mesh: Mesh, iterations: int, lam: float = LAPLACIAN_LAMBDA) -> Mesh:
    """Uniform (umbrella) Laplacian smoothing: v += lam (mean of neighbours - v), repeated."""
    import scipy.sparse as sp

    F, n = mesh.faces, mesh.n_vertices
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    A.data[:] = 1.0  # duplicate edges summed: back to adjacency
    deg = np.asarray(A.sum(axis=1)).ravel()
    deg[deg == 0] = 1.0
    V = mesh.vertices.copy()
    for _ in range(iterations):
        V = V + lam * (A @ V / deg[:, None] - V)
    return mesh.with_vertices(V)


def taubin_smooth(mesh: Mesh, steps: int = 10, lam: float = 0.5, mu: float = -0.53) -> Mesh:
    """MeshLab's Taubin smoothing (its defaults: lambda 0.5, mu -0.53, 10 steps)."""
    ms = _meshset(mesh)
    ms.apply_coord_taubin_smoothing(lambda_=lam, mu=mu, stepsmoothnum=steps)
    return mesh.with_vertices(ms.current_mesh().vertex_matrix())


def quantise(mesh: Mesh, bits: int) -> Mesh:
    """Each coordinate rounded to 2^bits levels over the bounding box (Wang et al. 2010)."""
    V = mesh.vertices
    lo, hi = V.min(axis=0), V.max(axis=0)
    levels = 2**bits - 1
    span = np.where(hi > lo, hi - lo, 1.0)
    q = np.rint((V - lo) / span * levels)
    return mesh.with_vertices(lo + q * span / levels)


def subdivide_loop(mesh: Mesh) -> Mesh:
    """One step of Loop subdivision (MeshLab; every edge split, old vertices moved)."""
    ms = _meshset(mesh)
    ms.meshing_surface_subdivision_loop(iterations=1, threshold=pymeshlab.PureValue(0.0))
    return _current(ms)


def subdivide_midpoint(mesh: Mesh) -> Mesh:
    """One step of midpoint subdivision (MeshLab; every edge split at its midpoint)."""
    ms = _meshset(mesh)
    ms.meshing_surface_subdivision_midpoint(iterations=1, threshold=pymeshlab.PureValue(0.0))
    return _current(ms)


def remesh_isotropic(mesh: Mesh, iterations: int = 10) -> Mesh:
    """MeshLab's isotropic explicit remeshing at the input's mean edge length (new vertices and
    faces everywhere; the surface kept within MeshLab's default 1 % of the diagonal)."""
    ms = _meshset(mesh)
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations, targetlen=pymeshlab.PureValue(mean_edge_length(mesh))
    )
    ms.meshing_remove_unreferenced_vertices()
    return _current(ms)


def sdf_resample(mesh: Mesh, cell_size: float | None = None) -> Mesh:
    """Re-extraction from a signed distance field: MeshLab's uniform resampling (marching cubes
    on a grid of ``cell_size``, default the input's mean edge length; no offset), the largest
    connected piece kept."""
    ms = _meshset(mesh)
    h = mean_edge_length(mesh) if cell_size is None else float(cell_size)
    ms.generate_resampled_uniform_mesh(
        cellsize=pymeshlab.PureValue(h), offset=pymeshlab.PureValue(0.0),
        mergeclosevert=True,
    )
    ms.meshing_remove_connected_component_by_face_number(mincomponentsize=25)
    ms.meshing_remove_unreferenced_vertices()
    return _current(ms)


def average(meshes: list[Mesh]) -> Mesh:
    """Vertex-wise mean of copies of one mesh (a collusion: the colluders average their copies)."""
    V = np.mean([m.vertices for m in meshes], axis=0)
    return meshes[0].with_vertices(V)
