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
"""

from __future__ import annotations

import numpy as np

from meshmark.core.kernels import umbrella_smooth
from meshmark.core.mesh import Mesh

TAUBIN_PAIRS = 5  # (lambda, mu) step pairs: the pass-band of the filter, in graph steps
LAMBDA = 0.5  # Taubin's smoothing step
MU = -0.53  # and its inflating one (1/LAMBDA + 1/MU = 0.11: the pass-band edge, Taubin 1995)


def smoothed(mesh: Mesh, pairs: int = TAUBIN_PAIRS) -> Mesh:
    """``mesh`` with its vertices low-pass filtered by ``pairs`` Taubin step pairs (faces and
    vertex order kept; vertices in no face stay)."""
    v = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    for _ in range(pairs):
        v = umbrella_smooth(v, faces, 1, LAMBDA)
        v = umbrella_smooth(v, faces, 1, MU)
    return mesh.with_vertices(v)
