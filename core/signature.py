"""An invariant shape signature, to shortlist registry assets before testing any key."""

from __future__ import annotations

import numpy as np

from meshmark.core.canonical import canonical_pose, vertex_weights
from meshmark.core.mesh import Mesh

SIGNATURE_BINS = 24
SIGNATURE_MAX_RADIUS = 3.0


def shape_signature(mesh: Mesh) -> np.ndarray:
    """(24,) float32: area-weighted histogram of whitened radii, as a cumulative distribution.

    Invariant to rotation, translation and scale (``meshmark.core.canonical``), nearly so to
    noise and simplification; a cumulative histogram keeps L2 distances meaningful when the
    distribution shifts a little. Not the mark: two models with the same signature are merely
    tested first.
    """
    w = vertex_weights(mesh)
    radii = np.linalg.norm(canonical_pose(mesh.vertices, w).coordinates(mesh.vertices), axis=1)
    hist, _ = np.histogram(radii, bins=SIGNATURE_BINS, range=(0.0, SIGNATURE_MAX_RADIUS), weights=w)
    cdf = np.cumsum(hist) / max(hist.sum(), 1e-300)
    return cdf.astype(np.float32)
