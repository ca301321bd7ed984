"""Generated meshes: the demo's model and the tests' fixtures, so nothing has to be downloaded."""

from __future__ import annotations

import numpy as np

from meshmark.core.mesh import Mesh


def icosphere(subdivisions: int = 4) -> Mesh:
    """Unit sphere: an icosahedron split ``subdivisions`` times (10 * 4^s + 2 vertices)."""
    t = (1.0 + 5**0.5) / 2.0
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float,
    )  # fmt: skip
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], np.int64,
    )  # fmt: skip
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        V, F = _split(V, F)
        V /= np.linalg.norm(V, axis=1, keepdims=True)
    return Mesh.from_arrays(V, F)


def _split(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at its edge midpoints (shared midpoints merged)."""
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = len(V) + inverse.reshape(3, -1).T  # midpoint index of edges 01, 12, 20 per face
    V = np.vstack([V, 0.5 * (V[unique[:, 0]] + V[unique[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    F = np.vstack(
        [np.column_stack(x) for x in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))]
    )
    return V, F


def blob(subdivisions: int = 5, seed: int = 7) -> Mesh:
    """An asymmetric, organic closed surface (a sphere with smooth random bumps), 10k+ vertices at
    ``subdivisions=5``: the demo's stand-in for a sculpted asset."""
    sphere = icosphere(subdivisions)
    V = sphere.vertices
    rng = np.random.default_rng(seed)
    radius = np.ones(len(V))
    for _ in range(12):
        centre = rng.normal(size=3)
        centre /= np.linalg.norm(centre)
        width = rng.uniform(0.25, 0.7)
        radius += rng.uniform(-0.25, 0.35) * np.exp(-np.sum((V - centre) ** 2, axis=1) / width**2)
    stretched = V * radius[:, None] * np.array([1.6, 1.0, 0.8])
    return Mesh.from_arrays(stretched, sphere.faces)


def box(divisions: int = 10, size: tuple[float, float, float] = (2.0, 1.4, 1.0)) -> Mesh:
    """A closed box with sharp creases, each face a ``divisions`` x ``divisions`` grid (welded)."""
    n = divisions
    s = np.linspace(-1.0, 1.0, n + 1)
    verts, faces = [], []
    offset = 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = np.meshgrid(s, s, indexing="ij")
            P = np.zeros((n + 1, n + 1, 3))
            P[..., axis] = sign
            P[..., (axis + 1) % 3] = u
            P[..., (axis + 2) % 3] = v
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + offset
            q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(
                -1, 4
            )
            tri = np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            if sign < 0:
                tri = tri[:, ::-1]
            verts.append(P.reshape(-1, 3))
            faces.append(tri)
            offset += (n + 1) ** 2
    V = np.vstack(verts)
    F = np.vstack(faces)
    key = np.round(V * 1e6).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    V = V[first] * (np.asarray(size) / 2.0)
    return Mesh.from_arrays(V, inverse.ravel()[F])


def extruded_polygon(
    sides: int = 6, rings: int = 8, per_side: int = 6, height: float = 1.0
) -> Mesh:
    """A closed prism over a regular polygon: sharp creases around both caps and up each corner.

    The side wall is a grid of ``rings`` x (``sides`` x ``per_side``) vertices; each cap is a fan
    around its centre.
    """
    k = sides * per_side
    corners = np.exp(2j * np.pi * np.arange(sides) / sides)
    t = np.arange(per_side) / per_side
    ring = (corners[:, None] * (1 - t) + np.roll(corners, -1)[:, None] * t).ravel()
    z = np.linspace(0.0, height, rings)
    wall = np.column_stack([np.tile(ring.real, rings), np.tile(ring.imag, rings), np.repeat(z, k)])
    V = np.vstack([wall, [[0.0, 0.0, 0.0], [0.0, 0.0, height]]])
    bottom, top = len(wall), len(wall) + 1
    faces = []
    for j in range(rings - 1):
        a = j * k + np.arange(k)
        b = j * k + (np.arange(k) + 1) % k
        faces += [np.column_stack([a, b, b + k]), np.column_stack([a, b + k, a + k])]
    i = np.arange(k)
    faces.append(np.column_stack([np.full(k, bottom), (i + 1) % k, i]))
    last = (rings - 1) * k
    faces.append(np.column_stack([np.full(k, top), last + i, last + (i + 1) % k]))
    return Mesh.from_arrays(V, np.vstack(faces))


def rounded_box(subdivisions: int = 5, exponent: float = 8.0) -> Mesh:
    """A CAD-like box with filleted edges: a superellipsoid |x|^p + |y|^p + |z|^p = 1 on an
    icosphere's tessellation, stretched to 2 x 1.4 x 1."""
    sphere = icosphere(subdivisions)
    V = sphere.vertices
    norm = np.sum(np.abs(V) ** exponent, axis=1) ** (1.0 / exponent)
    return Mesh.from_arrays(V / norm[:, None] * np.array([1.0, 0.7, 0.5]), sphere.faces)


def _welded_quads(quads: np.ndarray) -> Mesh:
    """A mesh from (q, 4, 3) quads (corners counter-clockwise seen from outside), two triangles
    each, coincident corners welded."""
    V = quads.reshape(-1, 3)
    key = np.round(V * 1e6).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    idx = inverse.ravel().reshape(-1, 4)
    F = np.vstack([idx[:, [0, 1, 2]], idx[:, [0, 2, 3]]])
    return Mesh.from_arrays(V[first], F)


def voxel_solid(occupied: np.ndarray, cell: float = 0.05) -> Mesh:
    """The closed surface of a union of cubes (``occupied`` (nx, ny, nz) bool, cube side
    ``cell``): a CAD-like part with flat faces and sharp creases, every face a grid of
    ``cell`` squares. Cubes must not touch along an edge only (that edge would be non-manifold)."""
    occ = np.pad(np.asarray(occupied, bool), 1)
    quads = []
    unit = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    for a in range(3):
        u, v = (a + 1) % 3, (a + 2) % 3
        for sign in (1, -1):
            nbr = np.roll(occ, -sign, axis=a)
            cells = np.argwhere(occ & ~nbr)
            if len(cells) == 0:
                continue
            corners = np.zeros((len(cells), 4, 3))
            corners[:, :, a] = (cells[:, a] + (sign > 0))[:, None]
            corners[:, :, u] = cells[:, u][:, None] + unit[:, 0]
            corners[:, :, v] = cells[:, v][:, None] + unit[:, 1]
            quads.append(corners if sign > 0 else corners[:, ::-1])
    Q = (np.concatenate(quads) - 1.0) * cell
    return _welded_quads(Q)


def l_bracket(cell: float = 0.05) -> Mesh:
    """An L-bracket: a 2 x 1.2 base plate 0.25 thick with a 0.25 x 1.2 upright 1.1 tall at one
    end, as a :func:`voxel_solid`."""
    nx, ny, nz = round(2.0 / cell), round(1.2 / cell), round(1.1 / cell)
    occ = np.zeros((nx, ny, nz), bool)
    t = round(0.25 / cell)
    occ[:, :, :t] = True
    occ[:t, :, :] = True
    return voxel_solid(occ, cell)


def stepped_block(cell: float = 0.05) -> Mesh:
    """A block of three steps (2 x 1.2 footprint, heights 0.4, 0.8, 1.2 along its length) with a
    slot cut into the top step, as a :func:`voxel_solid`: no symmetry."""
    nx, ny = round(2.0 / cell), round(1.2 / cell)
    occ = np.zeros((nx, ny, round(1.2 / cell)), bool)
    for i, height in enumerate((0.4, 0.8, 1.2)):
        occ[i * nx // 3:(i + 1) * nx // 3, :, :round(height / cell)] = True
    slot = slice(round(0.3 / cell), round(0.6 / cell))
    occ[2 * nx // 3 + round(0.15 / cell):nx - round(0.15 / cell), slot,
        round(0.9 / cell):] = False  # fmt: skip
    return voxel_solid(occ, cell)


def tube(segments: int = 96, rings: int = 24, radial: int = 8, inner: float = 0.4,
         offset: float = 0.3, height: float = 1.2) -> Mesh:  # fmt: skip
    """A cylinder of radius 1, ``height`` tall, with an axial hole of radius ``inner`` whose axis
    is ``offset`` off the cylinder's (0: a surface of revolution, whose turn about its axis no
    geometry fixes; else one half-turn symmetry): walls ``segments`` x ``rings``, caps
    ``segments`` x ``radial`` between the two circles (nested, so the cap's grid never folds)."""
    u = 2 * np.pi * np.arange(segments + 1) / segments
    z = np.linspace(0.0, height, rings + 1)
    t = np.linspace(0.0, 1.0, radial + 1)

    def grid(X: np.ndarray) -> np.ndarray:  # (a, b, 3) -> quads (a-1)(b-1) x 4 x 3
        return np.stack([X[:-1, :-1], X[1:, :-1], X[1:, 1:], X[:-1, 1:]], 2).reshape(-1, 4, 3)

    A, Z = np.meshgrid(u, z, indexing="ij")
    outer = np.stack([np.cos(A), np.sin(A), Z], -1)
    hole = np.stack([offset + inner * np.cos(A), inner * np.sin(A), Z], -1)
    Ac, T = np.meshgrid(u, t, indexing="ij")
    r = (1 - T) * inner + T  # circle t: radius r about (1 - t) * offset, inside circle t' > t
    cx = (1 - T) * offset
    top = np.stack([cx + r * np.cos(Ac), r * np.sin(Ac), np.full_like(Ac, height)], -1)
    bottom = np.stack([cx + r * np.cos(Ac), r * np.sin(Ac), np.zeros_like(Ac)], -1)
    quads = [grid(outer), grid(hole)[:, ::-1], grid(top)[:, ::-1], grid(bottom)]
    return _welded_quads(np.concatenate(quads))
