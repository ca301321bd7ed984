"""The watermarking algorithm: pure functions over numpy arrays.

Nothing in here touches files, databases or logging set-up, so it can be benchmarked, fuzzed and
reused alone. The public surface is :mod:`meshmark.core.api`. The package reads as:

* shared mesh data and geometry: :mod:`.mesh`, :mod:`.canonical`, :mod:`.lattice`,
  :mod:`.quadrature`, :mod:`.kernels` (the fused loops), :mod:`.signature`;
* keys and keyed randomness: :mod:`.keys`, :mod:`.hashing`;
* the profiles, behind the interface of :mod:`.profile`: :mod:`.robust` (the default) and
  :mod:`.paper` (the seed paper's scheme);
* statistics and measures: :mod:`.statistics`, :mod:`.metrics`.

Why each choice was made: docs/DESIGN.md; the paper's equations the modules cite: docs/PAPER.md.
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
