"""The attacks of the paper's Table 3, for the demo, tests and benchmarks.

Noise follows Wang et al. 2010 (uniform per coordinate, amplitude = level x mean distance from the
vertices to their centroid); simplification is MeshLab's quadric edge collapse; cropping removes
the given fraction of vertices on one side of a plane; scaling multiplies world axes.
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
