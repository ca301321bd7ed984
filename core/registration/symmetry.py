"""The self-symmetries of an original: rotations that map its surface onto itself.

A copy of a symmetric model (a box, a CAD part) registers as well in each symmetric pose as in
the true one, and the key's cells sit in the true one only. The scan therefore reads each
alignment composed with each symmetry (every reading one more test in the correction).

Any rotation that maps a surface onto itself preserves its second moments, so about the centre
it permutes the principal axes among axes of equal moment (and may flip their signs). The
candidates are those signed permutations of the principal axes (a half-turn about each axis
for a model whose moments differ; quarter turns where two are equal; the cube's rotations where
all three are), each refined by ICP of the reference onto itself and kept if it explains nearly
all of it within the registration's residual gate. Continuous symmetries (a surface of
revolution) and symmetries outside that set (a hexagonal prism's sixth turns) are not found.
"""

from __future__ import annotations

import itertools

import numpy as np

from meshmark.core.registration import icp
from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import Reference

EQUAL_MOMENTS = 0.05  # principal moments within this relative difference may be permuted
MIN_COVERAGE = 0.8  # fraction of the reference a symmetry must map onto the reference (its
# own sparse sample: a symmetric pose lands between samples)
MAX_RMSE = 0.004  # its residual, in reference radii (the registration's gate)
MAX_SCALE_ERROR = 0.01  # a symmetry keeps the size
MAX_SYMMETRIES = 23  # the cube's rotations besides the identity (or a box's axis maps)
ALIGNED_AXES = 0.05  # largest off-diagonal covariance (of the diagonal's) for axis maps


def candidate_rotations(points: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """(centre, rotations other than the identity that permute the principal axes of
    ``points`` among axes of equal moment, with any signs; determinant +1)."""
    X = np.asarray(points, np.float64)
    centre = X.mean(axis=0)
    vals, vecs = np.linalg.eigh(np.cov((X - centre).T))
    return centre, signed_permutations(vals, vecs)


def signed_permutations(vals: np.ndarray, vecs: np.ndarray) -> list[np.ndarray]:
    """Rotations other than the identity that permute the axes ``vecs`` (columns) among axes of
    equal ``vals`` (within ``EQUAL_MOMENTS`` of the largest), with any signs."""
    scale = max(float(vals.max()), 1e-300)
    out = []
    for perm in itertools.permutations(range(3)):
        if any(abs(vals[perm[i]] - vals[i]) > EQUAL_MOMENTS * scale for i in range(3)):
            continue
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[np.arange(3), perm] = signs
            if np.linalg.det(Q) < 0 or np.allclose(Q, np.eye(3)):
                continue
            out.append(vecs @ Q @ vecs.T)
    return out


def candidate_axis_maps(points: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """(centre, linear maps ``Q @ diag(k)`` that permute the original's coordinate axes (``Q`` a
    signed permutation, not the identity's) with the per-axis scales ``k`` that carry the
    second moments along): the maps under which an axis-scaled copy of a box-like original
    fits as well as under the true one; none unless the moments are diagonal in the original's
    axes."""
    X = np.asarray(points, np.float64)
    centre = X.mean(axis=0)
    C = np.cov((X - centre).T)
    d = np.diag(C)
    if not (np.all(d > 0) and np.max(np.abs(C - np.diag(d))) <= ALIGNED_AXES * d.max()):
        return centre, []
    out = []
    for perm in itertools.permutations(range(3)):
        if perm == (0, 1, 2):
            continue
        k = np.sqrt(d[list(perm)] / d)
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[list(perm), np.arange(3)] = signs
            if np.linalg.det(Q) > 0:
                out.append(Q * k[None, :])
    return centre, out


def self_symmetries(reference: Reference) -> np.ndarray:
    """(s, 4, 4) the reference's self-maps (original's frame -> itself), refined: rotations
    (:func:`candidate_rotations`), then axis maps (:func:`candidate_axis_maps`, with scales
    other than 1: read only on axis-scaled alignments); (0, 4, 4) for an asymmetric model."""
    P = np.asarray(reference.points, np.float64)
    N = np.asarray(reference.normals, np.float64)
    if len(P) < 100:
        return np.zeros((0, 4, 4))
    h = VOXEL * reference.radius
    centre, rotations = candidate_rotations(P)
    _, stretches = candidate_axis_maps(P)
    found: list[np.ndarray] = []
    starts = [icp.AxisMap(R, np.ones(3), centre, centre) for R in rotations]
    starts += [icp.AxisMap.from_matrix(_affine(L, centre), centre) for L in stretches]
    for i, start in enumerate(starts):
        rigid = i < len(rotations)
        fit = icp.refine(P, N, reference.tree, P, N, start, h, reference.radius, not rigid)
        if not (fit.coverage >= MIN_COVERAGE and fit.rmse <= MAX_RMSE):
            continue
        if rigid and np.max(np.abs(fit.map.scales - 1.0)) > MAX_SCALE_ERROR:
            continue
        M = fit.map.matrix()
        moved = P @ M[:3, :3].T + M[:3, 3]
        if np.max(np.linalg.norm(moved - P, axis=1)) < 2.0 * h:
            continue  # refined back to the identity
        if any(np.max(np.linalg.norm(moved - (P @ F[:3, :3].T + F[:3, 3]), axis=1)) < 2.0 * h
               for F in found):  # fmt: skip
            continue  # an axis map refined onto a rotation already found
        found.append(M)
    return np.asarray(found[: 2 * MAX_SYMMETRIES]).reshape(-1, 4, 4)


def is_rigid(M: np.ndarray) -> bool:
    """Whether the self-map ``M`` (4, 4) is a rotation (else an axis map)."""
    L = np.asarray(M, np.float64)[:3, :3]
    return bool(np.max(np.abs(L @ L.T - np.eye(3))) < 2 * MAX_SCALE_ERROR)


def _affine(L: np.ndarray, centre: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = L
    M[:3, 3] = centre - L @ centre
    return M
