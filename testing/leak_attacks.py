"""Leaked copies as they are found (issue 9), with the ground truth a benchmark or test needs:
cropped by a random plane, re-posed by a random similarity, merged into a scene, stretched along
the original's axes, plus noise or simplification.

Every function returns a :class:`Leak`: the suspect mesh, the affine map ``truth`` (4 x 4) from
the original's frame to the suspect's for the asset's part, and ``kept`` the original's vertices
that are still in the suspect (before noise or simplification), on which a registration's error
is measured.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.testing import attacks, shapes


@dataclass(frozen=True)
class Leak:
    mesh: Mesh
    truth: np.ndarray
    kept: np.ndarray
    name: str


def radius_of(mesh: Mesh) -> float:
    V = mesh.vertices
    return float(np.sqrt(np.mean(np.sum((V - V.mean(axis=0)) ** 2, axis=1))))


def transformed(mesh: Mesh, M: np.ndarray) -> Mesh:
    return mesh.with_vertices(mesh.vertices @ M[:3, :3].T + M[:3, 3])


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def similarity(rng: np.random.Generator, radius: float, scales=(0.2, 5.0)) -> np.ndarray:
    """A random rotation, a log-uniform scale in ``scales``, a translation of 10 radii."""
    M = np.eye(4)
    scale = float(np.exp(rng.uniform(np.log(scales[0]), np.log(scales[1]))))
    M[:3, :3] = scale * rotation(rng)
    direction = rng.normal(size=3)
    M[:3, 3] = 10.0 * radius * direction / np.linalg.norm(direction)
    return M


def crop_plane(mesh: Mesh, fraction: float, direction: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """:func:`attacks.crop` along ``direction``, and the indices of the vertices it kept."""
    V = mesh.vertices
    height = V @ direction
    keep = height >= np.quantile(height, fraction)
    faces = mesh.faces[keep[mesh.faces].all(axis=1)]
    used = np.unique(faces)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return Mesh.from_arrays(V[used], remap[faces]), used


def merged(parts: list[Mesh]) -> Mesh:
    """One mesh holding every part (disconnected), the first part's vertices first."""
    V, F, offset = [], [], 0
    for p in parts:
        V.append(p.vertices)
        F.append(p.faces + offset)
        offset += p.n_vertices
    return Mesh.from_arrays(np.vstack(V), np.vstack(F))


def scene_around(asset: Mesh, rng: np.random.Generator, other: Mesh | None = None) -> Mesh:
    """``asset`` on a ground slab with two boxes beside it (and ``other``, scaled to the asset's
    size, if given), in one mesh; the asset's vertices first, unchanged."""
    V = asset.vertices
    lo, hi = V.min(axis=0), V.max(axis=0)
    size = float(np.max(hi - lo))
    centre = 0.5 * (lo + hi)
    slab = shapes.box(8, (2.5 * size, 2.5 * size, 0.05 * size))
    slab = slab.with_vertices(slab.vertices + [centre[0], centre[1], lo[2] - 0.05 * size])
    parts = [asset, slab]
    for _ in range(2):
        b = shapes.box(6, tuple(rng.uniform(0.15, 0.35, 3) * size))
        angle = rng.uniform(0, 2 * np.pi)
        where = centre + 0.9 * size * np.array([np.cos(angle), np.sin(angle), 0.0])
        where[2] = lo[2] + 0.5 * float(np.ptp(b.vertices[:, 2]))
        parts.append(b.with_vertices(b.vertices + where))
    if other is not None:
        W = other.vertices - other.vertices.mean(axis=0)
        W = W * (0.5 * size / max(float(np.max(np.ptp(W, axis=0))), 1e-12))
        angle = rng.uniform(0, 2 * np.pi)
        where = centre + 1.1 * size * np.array([np.cos(angle), np.sin(angle), 0.0])
        parts.append(other.with_vertices(W + where))
    return merged(parts)


def with_noise(leak: Leak, level: float, seed: int, original: Mesh) -> Leak:
    """Uniform noise per coordinate, amplitude ``level`` x the asset's mean vertex distance to its
    centroid in the suspect (so a scene's size does not change it)."""
    V = original.vertices
    spread = float(np.mean(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    amplitude = level * spread * float(np.cbrt(abs(np.linalg.det(leak.truth[:3, :3]))))
    rng = np.random.default_rng(seed)
    noisy = leak.mesh.vertices + rng.uniform(-amplitude, amplitude, leak.mesh.vertices.shape)
    return replace(leak, mesh=leak.mesh.with_vertices(noisy), name=leak.name + "+noise")


def simplified(leak: Leak, fraction: float) -> Leak:
    return replace(leak, mesh=attacks.simplify(leak.mesh, fraction), name=leak.name + "+simplify")


def make_leak(
    original: Mesh, kind: str, seed: int, fraction: float = 0.3, other: Mesh | None = None
) -> Leak:
    """One leak of ``original``: ``kind`` one of 'a' (crop, then similarity), 'b' (similarity,
    then crop), 'c-place' (merged into a scene in place), 'c' (merged, then similarity), 'd'
    (cropped, merged, then similarity), 'e' (axis scaling 0.5-2, then similarity); ``fraction``
    the share of vertices a crop removes; ``other`` a model the scene holds too."""
    rng = np.random.default_rng(seed)
    R = radius_of(original)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    everything = np.arange(original.n_vertices)
    if kind == "a":
        part, kept = crop_plane(original, fraction, direction)
        M = similarity(rng, R)
        return Leak(transformed(part, M), M, kept, f"a crop {fraction:.0%}")
    if kind == "b":
        M = similarity(rng, R)
        part, kept = crop_plane(transformed(original, M), fraction, direction)
        return Leak(part, M, kept, f"b crop {fraction:.0%} after")
    if kind == "c-place":
        return Leak(scene_around(original, rng, other), np.eye(4), everything, "c in place")
    if kind == "c":
        M = similarity(rng, R)
        return Leak(transformed(scene_around(original, rng, other), M), M, everything, "c scene")
    if kind == "d":
        part, kept = crop_plane(original, fraction, direction)
        M = similarity(rng, R)
        scene = scene_around(part, rng, other)
        return Leak(transformed(scene, M), M, kept, f"d crop {fraction:.0%} scene")
    if kind == "e":
        factors = np.exp(rng.uniform(np.log(0.5), np.log(2.0), 3))
        D = np.diag([*factors, 1.0])
        M = similarity(rng, R) @ D
        return Leak(transformed(original, M), M, everything, "e axes")
    raise ValueError(f"unknown leak kind {kind!r}")


def registration_error(matrix: np.ndarray, leak: Leak, original: Mesh) -> float:
    """Largest distance, over the original's vertices the leak kept, between where ``matrix``
    (suspect -> original) puts their image in the suspect and where they are, in the original's
    RMS radii."""
    P = original.vertices[leak.kept]
    S = P @ leak.truth[:3, :3].T + leak.truth[:3, 3]
    back = S @ matrix[:3, :3].T + matrix[:3, 3]
    return float(np.max(np.linalg.norm(back - P, axis=1))) / radius_of(original)
