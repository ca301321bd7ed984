"""Canonical pose: the frame in which the default profile's cells are laid out.

Centred on the area-weighted centroid, axes along the principal directions of the surface, each
scaled to unit variance and signed so that its third moment is positive. Rotation, translation and
uniform scale drop out; the sign rule leaves a suspect's pose ambiguous only for axes whose skew is
near zero, which the detector covers by trying every sign pattern.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from meshmark.core import kernels
from meshmark.core.errors import DegenerateMeshError
from meshmark.core.mesh import Mesh

AMBIGUOUS_SKEW = 0.15  # |third moment| of a unit-variance axis below which its sign is unsure
MAX_RESTORE = 0.02  # a marked copy's pose differs from the original's by far less than this
SIGN_PATTERNS = [np.array(s, float) for s in itertools.product((1.0, -1.0), repeat=3)]


@dataclass(frozen=True)
class CanonicalPose:
    """``origin`` (3,) centroid; ``frame`` (3, 3) rows = principal axes / sqrt(variance);
    ``axis_variance`` (3,) variances along the world axes (for rescaling hypotheses)."""

    origin: np.ndarray
    frame: np.ndarray
    axis_variance: np.ndarray
    skew: np.ndarray | None = None  # (3,) third moment along each canonical axis (unit variance)

    def coordinates(self, vertices: np.ndarray) -> np.ndarray:
        """(n, 3) canonical coordinates ``frame @ (v - origin)``, dimensionless."""
        return kernels.affine(vertices, self.origin, self.frame, np.zeros(3))

    def to_params(self) -> dict:
        return {
            "origin": self.origin.tolist(),
            "frame": self.frame.tolist(),
            "axis_variance": self.axis_variance.tolist(),
        }

    @classmethod
    def from_params(cls, p: dict) -> CanonicalPose:
        return cls(np.array(p["origin"]), np.array(p["frame"]), np.array(p["axis_variance"]))


def vertex_weights(mesh: Mesh) -> np.ndarray:
    """(n,) barycentric vertex areas, 0 where unreferenced: means that ignore resolution."""
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    faces = np.ascontiguousarray(mesh.faces)
    return kernels.vertex_areas(faces, kernels.face_areas(V, faces), len(V))


def canonical_pose(vertices: np.ndarray, weights: np.ndarray) -> CanonicalPose:
    """Pose of ``vertices`` (n, 3) under ``weights`` (n,); DegenerateMeshError if flat. The
    moments are taken in two fused passes (``kernels.pose_moments``, ``pose_skew``)."""
    total, c, C = kernels.pose_moments(vertices, weights)
    if not total > 0:
        raise DegenerateMeshError("the surface has zero area")
    vals, vecs = np.linalg.eigh(C)
    if vals[0] <= 1e-12 * vals[2]:
        raise DegenerateMeshError("the surface is flat: no 3D pose")
    frame = (vecs / np.sqrt(vals)).T[::-1]  # largest axis first
    skew = kernels.pose_skew(vertices, weights, c, frame, total)
    frame = frame * np.where(skew < 0, -1.0, 1.0)[:, None]
    return CanonicalPose(c, frame, np.diag(C).copy(), np.abs(skew))


def ambiguous_sign_patterns(pose: CanonicalPose, threshold: float = AMBIGUOUS_SKEW) -> list:
    """The axis sign patterns worth trying for a suspect read in its own pose: the identity, and
    every flip of axes whose skew is too small for the sign rule to be trusted (a model symmetric
    along an axis). Decided from the suspect alone, so the count is a fixed hypothesis set."""
    if pose.skew is None:
        return SIGN_PATTERNS
    unsure = pose.skew < threshold
    return [s for s in SIGN_PATTERNS if np.all((s > 0) | unsure)]


def restore_pose(
    V: np.ndarray, weights: np.ndarray, target: CanonicalPose, out: np.ndarray | None = None
) -> np.ndarray:
    """The affine image of ``V`` whose canonical pose is exactly ``target`` (written to ``out``
    if given; ``V`` itself is returned where there is no stable pose).

    Marking moves the centroid and covariance a little; re-posed copies are read in their own
    pose, so the marked mesh must have the original's pose to the last digit.
    """
    own = canonical_pose(V, weights)
    A = np.linalg.solve(target.frame, own.frame)  # F_t (v' - c_t) = F_o (v - c_o)
    if np.linalg.norm(A - np.eye(3)) > MAX_RESTORE:
        # axes with (nearly) equal variance or skew have no stable direction: a sphere's "pose"
        # turns freely, and restoring it would rotate the whole model; leave it as it is
        return V
    return kernels.affine(V, own.origin, A, target.origin, out=out)


def undo_axis_scaling(
    mesh: Mesh, original: CanonicalPose, iterations: int = 4, own: CanonicalPose | None = None
):
    """World-axis factors (3,) that give ``mesh`` the original's axis variances, and the pose of
    the rescaled mesh in the original's axes; None if undefined.

    A fixed point: area weights change with the scaling, so the variances are re-weighed and the
    factors refined; exact for an uncropped copy scaled along the world axes. Only the weighted
    moments are needed (no eigenvectors), taken in fused loops: a scan computes this for every
    key it tries. ``own``: the mesh's own canonical pose, if known: its centroid and axis
    variances are the first iteration's. Stops early at the fixed point (factors that change by
    less than 1e-12: the unscaled original itself stops at once).
    """
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    faces = np.ascontiguousarray(mesh.faces)
    factors = np.ones(3)
    for i in range(iterations + 1):
        if i == 0 and own is not None:
            total, centre, variance = 1.0, own.origin, own.axis_variance
        else:
            total, centre, C = kernels.scaled_pose_moments(V, factors, faces)
            variance = np.diag(C).copy()
        if not (total > 0 and np.all(np.isfinite(variance)) and np.all(variance > 0)):
            return None
        if i == iterations:
            break
        with np.errstate(invalid="ignore", divide="ignore"):
            update = np.sqrt(original.axis_variance / variance)
        if not (np.all(np.isfinite(update)) and np.all(update > 0)):
            return None
        if np.all(np.abs(update - 1.0) <= 1e-12):
            break
        factors = factors * update
    return factors, CanonicalPose(centre, original.frame, variance)
