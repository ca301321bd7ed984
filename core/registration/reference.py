"""The compact reference of an asset's original (what the registry keeps to register copies to),
and its versioned byte format.

Made from a sample, never from every vertex, so its cost and size are bounded whatever the mesh:
surface points with normals on a voxel grid (for the refinement), and keypoints with descriptors
in two views: the original as it is (for similarity transforms) and whitened (its covariance
made the identity, for copies stretched along axes: whitening turns any affine copy of the whole
into a rotated one).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.errors import CorruptReferenceError, DegenerateMeshError
from meshmark.core.mesh import Mesh
from meshmark.core.registration import features
from meshmark.core.registration.descriptors import DIM
from meshmark.core.registration.sampling import (
    area_sample,
    face_areas,
    rms_radius,
    volume_moments,
)

FORMAT = 3  # 2: the self-symmetries appended; 3: the wide descriptors appended
READS = (1, 2, 3)  # format 1 reads without symmetries, 1 and 2 without wide descriptors
MAGIC = b"MMREF"
MAX_BYTES = 256 * 1024
REFERENCE_KEYPOINTS = 300  # most keypoints per view
LADDER = (1.0, 1.26, 1.59)  # the original is also described as the part of a model this much larger
STORED_POINTS = 5000  # most surface points kept
PILOT = 2000  # samples that measure the size before the dense sample is drawn
DENSITY = 3.0  # dense samples per voxel of the thinned sample
_HEADER = struct.Struct("<5sBIIII d 3d 9d")


@dataclass(frozen=True, eq=False)
class Reference:
    """A compact reference of an asset's original, in the original's own frame.

    ``points``/``normals`` (n, 3) float32 surface samples; ``keypoints`` (k, 3) float32 and
    ``descriptors`` (k, DIM) float32 (FPFH, rotation- and scale-invariant); ``radius`` the
    samples' RMS distance to ``centre``: the size every scale of the view is a fraction of;
    ``whitening`` (3, 3): ``whitening @ (x - centre)`` has identity covariance;
    ``affine_keypoints`` (k2, 3) (in whitened coordinates) and ``affine_descriptors`` (k2, DIM):
    the whitened view (empty for a reference whose covariance is singular); ``keypoint_level``
    (k,) the :data:`LADDER` step each keypoint was described at (sizes ``radius / LADDER[l]``:
    a crop of the original, smaller than it, is described at its own size and meets the level
    that fits); ``symmetries`` (s, 4, 4) the maps of the original's surface onto itself other
    than the identity: rotations, and axis maps for axis-scaled copies (:mod:`.symmetry`), or
    None for a reference stored before they were recorded (format 1); ``wide_descriptors``
    (k, DIM) float32 each keypoint's wide FPFH (:func:`features.wide_fpfh`), or (0, DIM) for a
    reference stored before they were (formats 1 and 2: registered with the fine ones alone).
    """

    points: np.ndarray
    normals: np.ndarray
    keypoints: np.ndarray
    descriptors: np.ndarray
    radius: float = 1.0
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    whitening: np.ndarray = field(default_factory=lambda: np.eye(3))
    affine_keypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    affine_descriptors: np.ndarray = field(
        default_factory=lambda: np.zeros((0, DIM), np.float32)
    )
    keypoint_level: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    symmetries: np.ndarray | None = None
    wide_descriptors: np.ndarray = field(
        default_factory=lambda: np.zeros((0, DIM), np.float32)
    )

    def level_size(self, level: int) -> float:
        """The size (reference units) the keypoints of ``level`` were described at."""
        return self.radius / LADDER[level]

    def descriptors_of(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fine, wide) descriptors of keypoints ``rows``; wide (0, DIM) when not stored."""
        wide = self.wide_descriptors
        return self.descriptors[rows], wide[rows] if len(wide) else wide

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree of ``points`` (made once per reference object)."""
        return cKDTree(np.asarray(self.points, np.float64))

    @cached_property
    def spacing(self) -> float:
        """The samples' spacing: their median nearest-neighbour distance, at least the thinning
        voxel (a reference of a large surface keeps a random subset of the thinned sample)."""
        h = features.VOXEL * float(self.radius)
        if len(self.points) < 2:
            return h
        d = self.tree.query(np.asarray(self.points, np.float64), k=2)[0][:, 1]
        return max(h, float(np.median(d)))

    def to_bytes(self) -> bytes:
        """Versioned bytes (points and keypoints float32, normals and descriptors float16, the
        symmetries' 3 x 4 float64 rows after a uint32 count, the wide descriptors float16 after a
        uint32 count (0 or k), a CRC-32 at the end); at most ``MAX_BYTES`` by construction (at
        most 2 x ``symmetry.MAX_SYMMETRIES`` symmetries, ``len(LADDER)`` x
        ``REFERENCE_KEYPOINTS`` keypoints, 248,454 bytes at most)."""
        n, k, k2 = len(self.points), len(self.keypoints), len(self.affine_keypoints)
        header = _HEADER.pack(MAGIC, FORMAT, n, k, k2, DIM, float(self.radius),
                              *np.asarray(self.centre, float).ravel(),
                              *np.asarray(self.whitening, float).ravel())  # fmt: skip
        body = b"".join(
            np.ascontiguousarray(a, dtype).tobytes()
            for a, dtype in (
                (self.points, "<f4"),
                (self.normals, "<f2"),
                (self.keypoints, "<f4"),
                (self.descriptors, "<f2"),
                (self.affine_keypoints, "<f4"),
                (self.affine_descriptors, "<f2"),
                (np.asarray(self.keypoint_level).reshape(-1, 1), "<u1"),
            )
        )
        sym = np.zeros((0, 4, 4)) if self.symmetries is None else np.asarray(self.symmetries)
        body += struct.pack("<I", len(sym)) + np.ascontiguousarray(sym[:, :3, :], "<f8").tobytes()
        wide = np.asarray(self.wide_descriptors).reshape(-1, DIM)
        body += struct.pack("<I", len(wide)) + np.ascontiguousarray(wide, "<f2").tobytes()
        data = header + body
        return data + struct.pack("<I", zlib.crc32(data))

    @classmethod
    def from_bytes(cls, data: bytes) -> Reference:
        """The reference :meth:`to_bytes` wrote; :class:`CorruptReferenceError` for anything
        else (wrong magic, unknown version, wrong length, failed checksum, non-finite values)."""
        data = bytes(data)
        if len(data) < _HEADER.size + 4 or data[:5] != MAGIC:
            raise CorruptReferenceError("not a registration reference")
        if zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
            raise CorruptReferenceError("registration reference damaged (checksum)")
        magic, version, n, k, k2, dim, radius, *rest = _HEADER.unpack_from(data)
        if version not in READS:
            raise CorruptReferenceError(
                f"registration reference format {version}, this meshmark reads "
                + " and ".join(map(str, READS))
            )
        if dim != DIM:
            raise CorruptReferenceError(f"descriptor length {dim}, expected {DIM}")
        sizes = [(n, 3, "<f4"), (n, 3, "<f2"), (k, 3, "<f4"), (k, dim, "<f2"),
                 (k2, 3, "<f4"), (k2, dim, "<f2"), (k, 1, "<u1")]  # fmt: skip
        arrays_end = _HEADER.size + sum(r * c * np.dtype(t).itemsize for r, c, t in sizes)
        n_sym = 0
        if version >= 2:
            if len(data) < arrays_end + 8:
                raise CorruptReferenceError("registration reference truncated")
            (n_sym,) = struct.unpack_from("<I", data, arrays_end)
        wide_at = arrays_end + (4 + 96 * n_sym if version >= 2 else 0)
        n_wide = 0
        if version >= 3:
            if len(data) < wide_at + 8:
                raise CorruptReferenceError("registration reference truncated")
            (n_wide,) = struct.unpack_from("<I", data, wide_at)
            if n_wide not in (0, k):
                raise CorruptReferenceError(
                    f"registration reference has {n_wide} wide descriptors for {k} keypoints"
                )
        expected = wide_at + 4 + (4 + 2 * dim * n_wide if version >= 3 else 0)
        if len(data) != expected:
            raise CorruptReferenceError(
                f"registration reference of {len(data)} bytes, its header says {expected}"
            )
        arrays, offset = [], _HEADER.size
        for rows, cols, dtype in sizes:
            count = rows * cols
            a = np.frombuffer(data, dtype, count, offset).reshape(rows, cols)
            offset += count * np.dtype(dtype).itemsize
            arrays.append(a.astype(np.float32) if dtype != "<u1" else a.ravel().astype(np.int64))
        centre, whitening = np.array(rest[:3]), np.array(rest[3:]).reshape(3, 3)
        symmetries = None
        if version >= 2:
            rows = np.frombuffer(data, "<f8", 12 * n_sym, arrays_end + 4).reshape(n_sym, 3, 4)
            symmetries = np.zeros((n_sym, 4, 4))
            symmetries[:, :3, :] = rows
            symmetries[:, 3, 3] = 1.0
        wide = np.zeros((0, DIM), np.float32)
        if version >= 3:
            wide = np.frombuffer(data, "<f2", dim * n_wide, wide_at + 4).reshape(n_wide, dim)
            wide = wide.astype(np.float32)
        if not (np.isfinite(radius) and radius > 0 and all(np.isfinite(a).all() for a in arrays)
                and np.isfinite(wide).all()
                and np.isfinite(centre).all() and np.isfinite(whitening).all()
                and (symmetries is None or np.isfinite(symmetries).all())):  # fmt: skip
            raise CorruptReferenceError("registration reference holds non-finite values")
        P, N, K, D, K2, D2, level = arrays
        if np.any(level >= len(LADDER)):
            raise CorruptReferenceError("registration reference names an unknown size level")
        return cls(P, N, K, D, float(radius), centre, whitening, K2, D2, level, symmetries, wide)


CLOSED = 0.05  # |volume| / radius^3 above which the solid's moments are used for whitening


def whitening_of(mesh: Mesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(centre, ``C^(-1/2)``) that whiten the model: of the solid's moments for a closed mesh
    (affine-covariant: a stretched copy whitens to a rotation of the original), else of the
    area sample's; None if the covariance is near singular."""
    c, R = rms_radius(points)
    volume, centre, C = volume_moments(mesh)
    if not abs(volume) > CLOSED * R**3:
        X = points - c
        centre, C = c, X.T @ X / len(X)
    vals, vecs = np.linalg.eigh(C)
    if not vals[0] > 1e-8 * vals[2]:
        return None
    return centre, (vecs / np.sqrt(vals)) @ vecs.T


def build_reference(mesh: Mesh, *, seed: int = 0) -> Reference:
    """The reference of ``mesh`` (the original): a seeded area sample, thinned and described in
    both views. Cost bounded by ``features.MAX_POINTS`` and ``sampling.MAX_DENSE``, not by the
    mesh's size (beyond one pass over its faces)."""
    from meshmark.core.registration.sampling import MAX_DENSE

    areas = face_areas(mesh)
    area = float(areas.sum())
    if not area > 0:
        raise DegenerateMeshError("every face has zero area")
    _, R = rms_radius(area_sample(mesh, PILOT, seed + 1, areas=areas).points)
    if not R > 0:
        raise DegenerateMeshError("the surface has no extent")
    finest = features.VOXEL * R / max(LADDER)
    count = int(np.clip(DENSITY * area / finest**2, PILOT, MAX_DENSE))
    dense = area_sample(mesh, count, seed, areas=areas)
    centre, R = rms_radius(dense.points)
    views = [features.describe(dense.points, dense.normals, R / f, REFERENCE_KEYPOINTS, seed)
             for f in LADDER]  # fmt: skip
    view = views[0]
    keep = np.arange(len(view.points))
    if len(keep) > STORED_POINTS:
        keep = np.sort(np.random.default_rng(seed).choice(keep, STORED_POINTS, replace=False))
    whitened = whitening_of(mesh, dense.points)
    W = None
    if whitened is None:
        K2, D2 = np.zeros((0, 3)), np.zeros((0, DIM))
        white_centre = centre
    else:
        white_centre, W = whitened
        white = dense.transformed(W, -W @ white_centre)
        aff = features.describe(white.points, white.normals, float(np.sqrt(3.0)),
                                REFERENCE_KEYPOINTS, seed)  # fmt: skip
        K2, D2 = aff.keypoints, aff.descriptors
        W = np.asarray(W)
    f32 = np.float32
    reference = Reference(
        view.points[keep].astype(f32),
        view.normals[keep].astype(f32),
        np.concatenate([v.keypoints for v in views]).astype(f32),
        np.concatenate([v.descriptors for v in views]).astype(f32),
        R,
        white_centre,
        np.eye(3) if W is None else W,
        K2.astype(f32),
        D2.astype(f32),
        np.concatenate([np.full(len(v.keypoints), i) for i, v in enumerate(views)]),
        wide_descriptors=np.concatenate([v.wide for v in views]).astype(f32),
    )
    from meshmark.core.registration.symmetry import self_symmetries  # it refines with icp

    return replace(reference, symmetries=self_symmetries(reference))
