"""3D moment preservation: each neighbourhood represented by two points (docs/PAPER.md eqs. 1-16).

The paper takes the moments in world axes, which makes ``k``, ``v1`` and ``v2`` depend on the
model's orientation. Here they are taken in a local frame per neighbourhood:

* ``z`` = the averaged neighbourhood normal (orientation from the face winding);
* ``x`` = the tangent direction in which the vertex normals vary most (across a crease), its sign
  chosen so that the third moment of the coordinates along it is non-negative;
* ``y`` = ``z`` x ``x``.

so the edge set does not change when the model is rotated (docs/DESIGN.md, "The paper profile").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from meshmark.core.mesh import Mesh, normalize_rows

if TYPE_CHECKING:  # scipy is imported where it is used: commands without a mesh skip it
    import scipy.sparse as sp


@dataclass(frozen=True)
class NeighbourhoodPairs:
    """COO listing of every (centre i, member j) pair of the neighbourhoods.

    ``centre``, ``member`` : (nnz,) int64; ``count`` : (n,) float64 members per neighbourhood.
    """

    centre: np.ndarray
    member: np.ndarray
    count: np.ndarray

    @classmethod
    def from_rings(cls, rings: sp.csr_matrix) -> NeighbourhoodPairs:
        coo = rings.tocoo()
        count = np.bincount(coo.row, minlength=rings.shape[0]).astype(np.float64)
        return cls(coo.row.astype(np.int64), coo.col.astype(np.int64), count)

    def mean(self, values: np.ndarray) -> np.ndarray:
        """Neighbourhood mean of per-pair ``values`` (nnz,) or (nnz, k)."""
        n = len(self.count)
        if values.ndim == 1:
            return np.bincount(self.centre, values, n) / self.count
        return (
            np.column_stack(
                [np.bincount(self.centre, values[:, c], n) for c in range(values.shape[1])]
            )
            / self.count[:, None]
        )


@dataclass(frozen=True)
class MomentFit:
    """The two-point representation of every neighbourhood, in world coordinates.

    ``frames`` : (n, 3, 3) rows x, y, z of each local frame; ``centroid`` : (n, 3);
    ``k`` : (n,) ratio p1/p2 (eq. 9); ``p1``, ``p2`` : (n,) (eq. 10);
    ``v1``, ``v2`` : (n, 3) representative points (world); ``valid`` : (n,) bool, False where the
    neighbourhood is degenerate (no real root of eq. 13, vanishing moments, k near 1).
    ``local`` : (nnz, 3) member coordinates in the centre's frame (kept for classification).
    """

    frames: np.ndarray
    centroid: np.ndarray
    k: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    valid: np.ndarray
    local: np.ndarray


def local_frames(
    mesh: Mesh, pairs: NeighbourhoodPairs, normals_bar: np.ndarray, local_xyz: np.ndarray | None
) -> np.ndarray:
    """(n, 3, 3) local frames (rows x, y, z) as described in the module docstring."""
    z = normals_bar
    N = mesh.vertex_normals[pairs.member]
    zc = z[pairs.centre]
    tangent = N - np.sum(N * zc, axis=1, keepdims=True) * zc
    outer = np.einsum("pi,pj->pij", tangent, tangent).reshape(-1, 9)
    cov = pairs.mean(outer).reshape(-1, 3, 3)
    _, vecs = np.linalg.eigh(cov)
    x = vecs[:, :, 2]
    x = x - np.sum(x * z, axis=1, keepdims=True) * z  # numerical hygiene
    x = normalize_rows(x)
    # A neighbourhood whose normals do not vary (flat) has no preferred x: take any tangent.
    flat = np.linalg.norm(x, axis=1) < 0.5
    if np.any(flat):
        helper = np.where(np.abs(z[flat, 0:1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        x[flat] = normalize_rows(
            helper - np.sum(helper * z[flat], axis=1, keepdims=True) * z[flat]
        )
    rel = (
        mesh.vertices[pairs.member]
        - (local_xyz if local_xyz is not None else pairs.mean(mesh.vertices[pairs.member]))[
            pairs.centre
        ]
    )
    skew = pairs.mean(np.sum(rel * x[pairs.centre], axis=1) ** 3)
    x = np.where(skew[:, None] < 0, -x, x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def moment_fit(mesh: Mesh, pairs: NeighbourhoodPairs, normals_bar: np.ndarray) -> MomentFit:
    """Solve eqs. (9)-(16) for every neighbourhood in its local frame, vectorised."""
    V = mesh.vertices
    centroid = pairs.mean(V[pairs.member])
    frames = local_frames(mesh, pairs, normals_bar, centroid)
    rel = V[pairs.member] - centroid[pairs.centre]
    local = np.einsum("pij,pj->pi", frames[pairs.centre], rel)
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    m_xy = pairs.mean(x * y)  # eq. (2)
    m_yz = pairs.mean(y * z)
    m_zx = pairs.mean(z * x)
    m_xyz = pairs.mean(x * y * z)  # eq. (3)

    scale = pairs.mean(np.sum(local**2, axis=1))  # second-moment scale, for relative thresholds
    prod = m_xy * m_yz * m_zx
    tiny = 1e-12 * np.maximum(scale, 1e-300) ** 3
    ok = np.abs(prod) > tiny
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        c = np.where(ok, m_xyz**2 / np.where(ok, prod, 1.0) + 2.0, 0.0)  # eq. (13)
        disc = c * c - 4.0
        ok &= disc > 0
        root = np.sqrt(np.where(ok, disc, 0.0))
        # eq. (16): the larger class is where most coordinates are positive
        positive = pairs.mean((local > 0).sum(axis=1).astype(np.float64))
        negative = pairs.mean((local < 0).sum(axis=1).astype(np.float64))
        larger_first = positive >= negative
        k = np.where(larger_first, (c + root) / 2.0, (c - root) / 2.0)  # eqs. (14), (15)
        ok &= (k > 0) & (np.abs(1.0 - k) > 1e-6)
        one_minus_k = np.where(ok, 1.0 - k, 1.0)
        x1 = m_xyz / (np.where(ok, m_yz, 1.0) * one_minus_k)  # eq. (12)
        y1 = m_xyz / (np.where(ok, m_zx, 1.0) * one_minus_k)
        z1 = m_xyz / (np.where(ok, m_xy, 1.0) * one_minus_k)
    v1_local = np.column_stack([x1, y1, z1])
    ok &= np.all(np.isfinite(v1_local), axis=1)
    v1_local = np.where(ok[:, None], v1_local, 0.0)
    k = np.where(ok, k, 1.0)
    v2_local = -k[:, None] * v1_local  # eq. (9)
    p1 = k / (1.0 + k)  # eq. (10)
    p2 = 1.0 / (1.0 + k)
    to_world = np.transpose(frames, (0, 2, 1))
    v1 = centroid + np.einsum("nij,nj->ni", to_world, v1_local)
    v2 = centroid + np.einsum("nij,nj->ni", to_world, v2_local)
    return MomentFit(frames, centroid, k, p1, p2, v1, v2, ok, local)
