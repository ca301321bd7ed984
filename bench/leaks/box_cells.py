"""Why each cell of bench/leaks/run.py registers or not: its own suspects (the same cases, the
same rng, on the unmarked original), with and without the correspondences widened by the
reference's rotations (core/registration/symmetric.py), in one process.

    python bench/leaks/box_cells.py box 0,1

Per case: the most correct correspondences (within 2 voxels of the truth) of any one pose and
over all symmetric poses, in the best (view, size level); then for each variant the number of
RANSAC starts, the error of the nearest start, and each alignment's (error, coverage, residual).
Errors are the largest distance of the kept original vertices from where they belong, in RMS
radii, the least over the original's symmetries (a reading is made in each).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.registration import (
    align,
    build_reference,
    describe_suspect,
    ransac,
    register,
    symmetric,
)
from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import LADDER

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run  # noqa: E402

_record: list[np.ndarray] = []
_similarity, _axis_scaled = run.similarity, run.axis_scaled
_widen = symmetric.widen


def _affine(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    M, *_ = np.linalg.lstsq(np.c_[before, np.ones(len(before))], after, rcond=None)
    T = np.eye(4)
    T[:3, :] = M.T
    return T


def _recording(f):
    def wrapped(mesh, rng):
        out = f(mesh, rng)
        _record.append(_affine(mesh.vertices, out.vertices))
        return out

    return wrapped


run.similarity, run.axis_scaled = _recording(_similarity), _recording(_axis_scaled)


def main(name: str, seeds: list[int]) -> None:
    mesh = run.SHAPES[name]()
    ref = build_reference(mesh)
    poses = [np.eye(4), *ref.symmetries]
    rotations = [np.eye(4), *symmetric.rigid_rotations(ref.symmetries)]
    h, R, V = VOXEL * ref.radius, ref.radius, mesh.vertices
    for seed in seeds:
        rng = np.random.default_rng(seed)
        neighbour = run.NEIGHBOUR()
        for case, fn in run.positive_cases([20, 30, 40, 50]):
            _record.clear()
            suspect = fn(mesh, neighbour, rng)
            truth = np.eye(4)
            for T in _record:
                truth = T @ truth
            image = V @ truth[:3, :3].T + truth[:3, 3]
            unit = np.cbrt(abs(np.linalg.det(truth[:3, :3])))
            kept = cKDTree(suspect.vertices).query(image)[0] < 0.02 * R * unit

            def error(M: np.ndarray, image=image, kept=kept) -> float:
                back = image[kept] @ M[:3, :3].T + M[:3, 3]
                return min(float(np.max(np.linalg.norm(back @ S[:3, :3].T + S[:3, 3] - V[kept],
                                                        axis=1))) / R for S in poses)  # fmt: skip

            features = describe_suspect(suspect)
            inv = np.linalg.inv(truth)
            best = (0, 0)
            for view in features.views:
                for level in range(len(LADDER)):
                    rows = np.flatnonzero(ref.keypoint_level == level)
                    i_s, i_r = ransac.correspondences(view.descriptors, ref.descriptors[rows])
                    P = view.keypoints[i_s] @ inv[:3, :3].T + inv[:3, 3]
                    Q = ref.keypoints[rows[i_r]]
                    right = [int(np.sum(np.linalg.norm(P @ S[:3, :3].T + S[:3, 3] - Q, axis=1)
                                        < 2 * h)) for S in rotations]  # fmt: skip
                    best = max(best, (max(right), sum(right)))
            out = []
            for label, widen in (("before", lambda i, t, r: (i, t)), ("after", _widen)):
                symmetric.widen = widen
                starts = align._candidates(ref, features)
                nearest = min([error(m) for _, m, _ in starts], default=np.inf)
                found = register(ref, features, max_alignments=3)
                shown = [(round(error(a.matrix), 4), round(a.coverage, 2), round(a.rmse, 4))
                         for a in found]  # fmt: skip
                out.append(f"{label}: {len(starts)} starts, nearest {nearest:.2f}; "
                           f"alignments {shown}")  # fmt: skip
            print(f"{name} s{seed} {case:34s} correct correspondences one pose {best[0]}, "
                  f"all poses {best[1]} | " + " | ".join(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [int(s) for s in sys.argv[2].split(",")])
