"""What the crawl's fork server imports before it forks scan workers: the scan stack, and numba's
compiled kernels of the shape signature loaded from their cache once (a first signature of an
octahedron), so that each worker starts warm instead of paying both itself (bench/scan/RESULTS.md,
"Where one file's time goes"). Nothing here touches a file, the registry or pymeshlab's filters:
forked children inherit none of their state.
"""

from __future__ import annotations

import logging

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.core.signature import shape_signature
from meshmark.pipeline import scan  # noqa: F401 - imported for the workers

log = logging.getLogger(__name__)

_OCTAHEDRON = Mesh.from_arrays(
    np.array([[1, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -2, 0], [0, 0, 3], [0, 0, -3]], np.float64),
    np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
              [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]),  # fmt: skip
)

try:
    shape_signature(_OCTAHEDRON)
except Exception as exc:  # noqa: BLE001 - a warm-up only: the first scan pays instead
    log.debug("warm-up of the scan kernels failed: %s", exc)
