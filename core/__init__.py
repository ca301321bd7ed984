"""The watermarking algorithm: pure functions over numpy arrays.

Nothing in here touches files, databases or logging set-up, so it can be benchmarked, fuzzed and
reused alone. The public surface is re-exported from :mod:`meshmark.core.scheme`.
"""

from meshmark.core.errors import (
    DegenerateMeshError,
    InvalidMeshError,
    MeshmarkError,
    MeshTooSmallError,
)
from meshmark.core.mesh import Mesh

__all__ = [
    "DegenerateMeshError",
    "InvalidMeshError",
    "Mesh",
    "MeshTooSmallError",
    "MeshmarkError",
]
