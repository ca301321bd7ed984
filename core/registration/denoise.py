"""A smoothed copy of a suspect, for registration only: noise that breaks the descriptors.

Noise of 1-2 % of a model's radius on every vertex turns the suspect's normals, and so its FPFH
descriptors and the whitened view's keypoints, into ones the original's do not repeat: a cropped,
axis-scaled noisy copy then gives RANSAC no hypothesis near the truth, and ICP against the noisy
surface ends at a residual set by the noise. The noise is per vertex, so a low-pass filter on the
mesh's own graph (Taubin's lambda/mu smoothing: it does not shrink the surface as plain umbrella
steps do) takes it out while the shape, which spans many vertices, stays where it was. The copy
keeps the suspect's frame, so an alignment found on it maps the suspect itself: the suspect is
read as it came, only the registration sees the smoothed copy (``pipeline.registered``, tried
when the suspect as it came registers nowhere). Every alignment found this way is one more
candidate read inside the readings the scan already plans (``registered.MAX_ALIGNMENTS``), so the
false-alarm correction is unchanged. Measured in ``bench/paper/TABLE9.md`` and
``bench/paper/DENOISE.md``.

The smoothed copy is described and registered only for a suspect that looks noisy
(:func:`noise_dominates`) or that registered only on its own roughness: for a clean suspect that
registers nowhere (a model never registered, the common file of a crawl) it would double the
registration's cost for nothing (``bench/paper/NOISE_TEST.md``).
"""

from __future__ import annotations

import numpy as np

from meshmark.core.kernels import umbrella_smooth
from meshmark.core.mesh import Mesh

TAUBIN_PAIRS = 5  # (lambda, mu) step pairs: the pass-band of the filter, in graph steps
LAMBDA = 0.5  # Taubin's smoothing step
MU = -0.53  # and its inflating one (1/LAMBDA + 1/MU = 0.11: the pass-band edge, Taubin 1995)


def noise_correlation(mesh: Mesh) -> float:
    """Correlation, over the vertices, of each vertex's normal offset from the mean of its
    neighbours (the umbrella Laplacian along the vertex normal) with the mean of its neighbours'
    offsets. Surface detail spans several vertices, so neighbouring offsets agree (positive);
    noise drawn per vertex pushes a vertex out and its neighbours' offsets the other way
    (negative). 0 for a mesh with too few vertices to say."""
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    n = len(v)
    if n < 4 or len(f) == 0:
        return 0.0
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    pairs = np.unique(i * n + j)  # each directed edge once
    i, j = pairs // n, pairs % n
    degree = np.bincount(i, minlength=n).astype(np.float64)
    used = degree > 0
    mean = np.stack([np.bincount(i, weights=v[j, k], minlength=n) for k in range(3)],
                    axis=1).astype(np.float64)
    mean[used] /= degree[used, None]
    normals = mesh.vertex_normals
    offset = np.where(used, np.sum((mean - v) * normals, axis=1), 0.0)
    around = np.bincount(i, weights=offset[j], minlength=n).astype(np.float64)
    around[used] /= degree[used]
    a, b = offset[used] - offset[used].mean(), around[used] - around[used].mean()
    norm = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
    return float(np.sum(a * b) / norm) if norm > 0 else 0.0


def noise_dominates(mesh: Mesh) -> bool:
    """Whether per-vertex noise outweighs the surface's own detail: neighbouring vertices'
    offsets anti-correlate (:func:`noise_correlation` below 0, the sign alone)."""
    return noise_correlation(mesh) < 0.0


def smoothed(mesh: Mesh, pairs: int = TAUBIN_PAIRS) -> Mesh:
    """``mesh`` with its vertices low-pass filtered by ``pairs`` Taubin step pairs (faces and
    vertex order kept; vertices in no face stay)."""
    v = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    for _ in range(pairs):
        v = umbrella_smooth(v, faces, 1, LAMBDA)
        v = umbrella_smooth(v, faces, 1, MU)
    return mesh.with_vertices(v)
