"""Affine normalisation: a pose that undoes translation, rotation, and any scaling, uniform or not.

The surface is centred on its area-weighted centroid and whitened by its area-weighted covariance:
``u = W (v - c)`` with ``W = C^(-1/2)``. For ``v -> A v + t`` the whitened points change only by an
orthogonal matrix, so their norms (the radii the default profile modulates) are invariant to
rotation, translation, uniform scaling and the non-uniform axis scalings of Table 7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core.errors import DegenerateMeshError
from meshmark.core.mesh import Mesh


@dataclass(frozen=True)
class AffinePose:
    """``centroid`` (3,), ``whitening`` (3, 3) symmetric ``W``, ``radii`` (n,) ``|W (v - c)|``
    (dimensionless, about 1.7 for a typical closed surface), ``weights`` (n,) vertex weights."""

    centroid: np.ndarray
    whitening: np.ndarray
    radii: np.ndarray
    weights: np.ndarray


def vertex_weights(mesh: Mesh, weighting: str = "area") -> np.ndarray:
    """(n,) weights: barycentric vertex areas (resolution-independent means) or ones."""
    if weighting == "area":
        w = mesh.vertex_areas.copy()
    elif weighting == "uniform":
        w = mesh.referenced.astype(np.float64)
    else:
        raise ValueError(f"unknown weighting {weighting!r}")
    w[~mesh.referenced] = 0.0
    return w


def affine_pose(vertices: np.ndarray, weights: np.ndarray) -> AffinePose:
    """Whitening pose of ``vertices`` (n, 3) under ``weights`` (n,)."""
    total = weights.sum()
    if not total > 0:
        raise DegenerateMeshError("the surface has zero area")
    c = (weights[:, None] * vertices).sum(axis=0) / total
    X = vertices - c
    C = (weights[:, None] * X).T @ X / total
    vals, vecs = np.linalg.eigh(C)
    if vals[0] <= 1e-12 * vals[2]:
        raise DegenerateMeshError("the surface is flat: no 3D pose")
    W = (vecs / np.sqrt(vals)) @ vecs.T
    radii = np.linalg.norm(X @ W, axis=1)
    return AffinePose(c, W, radii, weights)
