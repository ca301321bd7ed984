"""Registration of a suspect to an asset's original: what lets a scan read a copy that was
cropped, re-posed, rescaled, stretched along axes or merged into a scene (issue 9).

The interface (stable; ``meshmark.core.registration``)::

    @dataclass(frozen=True)
    class Reference:            # compact reference of an asset's original, in its own frame
        points: np.ndarray      # (n, 3) float32 surface samples (voxel-thinned)
        normals: np.ndarray     # (n, 3) float32
        keypoints: np.ndarray   # (k, 3) float32
        descriptors: np.ndarray # (k, d) float32 FPFH, rotation- and scale-invariant
        ...                     # radius, centre, whitening, affine_keypoints/descriptors
        symmetries: np.ndarray | None  # (s, 4, 4) self-symmetries; None: format 1, not recorded
        tree: cKDTree; spacing: float  # of points (made once per object)
        def to_bytes(self) -> bytes: ...        # <= 256 KB whatever the mesh size
        @classmethod
        def from_bytes(cls, data) -> Reference  # versioned; CorruptReferenceError on garbage
    def build_reference(mesh: Mesh, *, seed: int = 0) -> Reference

    @dataclass(frozen=True)
    class SuspectFeatures:      # computed once per scan, reused for every reference
        sample; views; affine; ...
        keypoints: np.ndarray   # (k, 3) every view's keypoints (property)
        descriptors: np.ndarray # (k, d) float32, rows match keypoints (for a shortlist index)
    def describe_suspect(mesh: Mesh) -> SuspectFeatures

    @dataclass(frozen=True)
    class Alignment:
        matrix: np.ndarray      # (4, 4) float64 affine: suspect coordinates -> original's frame
        overlap: float          # fraction of the suspect's sample the reference explains
        rmse: float             # point-to-plane residual after refinement, reference radii
        coverage: float         # fraction of the reference's points present in the suspect
        model: str              # 'similarity' or 'axes' (rotation x per-axis scales)
    def register(reference, suspect, *, max_alignments=3) -> list[Alignment]   # [] = no match

    def registered_part(mesh, reference, alignment, *, keep_vertices=False) -> Mesh | None
        # the suspect's faces the reference explains, mapped into the original's frame
        # (keep_vertices: every vertex kept, so indices stay the suspect's)

To read the key in the registered frame, read ``registered_part(...)`` as a copy in place (the
robust profile's stored pose, its first hypothesis): the scene's other geometry is left out.

How (docs/DESIGN.md, "Registration"): area samples thinned on a voxel grid a fixed fraction of
the model's size (:mod:`.sampling`); keypoints by the paper's edge-vertex detector on sample
neighbourhoods, curvature extrema where a smooth shape has too few (:mod:`.keypoints`); FPFH
descriptors (:mod:`.descriptors`); the suspect described at several size hypotheses and whitened
(:mod:`.suspect`); RANSAC over similarities (:mod:`.ransac`); trimmed point-to-plane ICP with one
or per-axis scales (:mod:`.icp`); :mod:`.align` ties them. A symmetric original's rotations onto
itself (:mod:`.symmetry`) are found at ingest: an alignment of its copy is read in each.
"""

from meshmark.core.registration.align import Alignment, register
from meshmark.core.registration.part import registered_part
from meshmark.core.registration.reference import Reference, build_reference
from meshmark.core.registration.suspect import SuspectFeatures, describe_suspect

__all__ = [
    "Alignment",
    "Reference",
    "SuspectFeatures",
    "build_reference",
    "describe_suspect",
    "register",
    "registered_part",
]
