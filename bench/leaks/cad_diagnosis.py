"""Why a leak of a generated shape does or does not register: per (suspect view, reference size
level), how many suspect keypoints repeat (a reference keypoint of that level within 2 voxels of
where the keypoint belongs), how many of RANSAC's correspondences are right (their reference
keypoint within ``align.INLIER_RADIUS`` voxels of where the suspect keypoint belongs), and for
the repeatable keypoints, at which rank of descriptor similarity the nearest right reference
keypoint comes; then whether RANSAC proposed a start near the truth and what registration kept.

    python bench/leaks/cad_diagnosis.py l_bracket 3,4,5 a,b,c,d,e,a:50,b:50,d+s,a+n

Leaks as in bench/leaks/cad_registration.py (``testing.leak_attacks``; 'a:50' crops 50 %,
'+n' noise 0.3 %, '+s' simplification 50 %). Errors are the least over the original's
symmetries, in RMS radii; registered = an alignment within 0.002.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core.registration import align, build_reference, describe_suspect, ransac, register
from meshmark.core.registration.features import VOXEL
from meshmark.core.registration.reference import LADDER
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak, registration_error, simplified, with_noise

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from cad_registration import SHAPES  # noqa: E402


def leak_of(original, kind: str, seed: int):
    base, fraction = kind.rstrip("+ns"), 0.3
    if ":" in base:
        base, pct = base.split(":")
        fraction = int(pct) / 100
    leak = make_leak(original, base, seed, fraction, other=shapes.blob(4, seed=23))
    if kind.endswith("+n"):
        leak = with_noise(leak, 0.003, seed, original)
    if kind.endswith("+s"):
        leak = simplified(leak, 0.5)
    return leak


def view_stats(ref, view, back: np.ndarray) -> list[tuple[int, int, int, int, list[int]]]:
    """Per level: (suspect keypoints, repeatable, right correspondences of the kept ones, kept,
    ranks of the first right reference keypoint for the repeatable suspect keypoints)."""
    h = VOXEL * ref.radius
    levels = np.asarray(ref.keypoint_level)
    K = view.keypoints @ back[:3, :3].T + back[:3, 3]  # where each suspect keypoint belongs
    out = []
    for level in range(len(LADDER)):
        rows = np.flatnonzero(levels == level)
        R = np.asarray(ref.keypoints[rows], np.float64)
        if len(R) == 0 or len(K) == 0:
            out.append((len(K), 0, 0, 0, []))
            continue
        d, _ = cKDTree(R).query(K)
        repeat = d < 2 * h
        i_s, i_r = ransac.correspondences(view.descriptors, ref.descriptors[rows])
        right = np.linalg.norm(K[i_s] - R[i_r], axis=1) < align.INLIER_RADIUS * h
        S = view.descriptors.astype(np.float32) @ ref.descriptors[rows].astype(np.float32).T
        ranks = []
        for i in np.flatnonzero(repeat):
            good = np.linalg.norm(R - K[i], axis=1) < align.INLIER_RADIUS * h
            order = np.argsort(-S[i])
            ranks.append(int(np.flatnonzero(good[order])[0]))
        out.append((len(K), int(repeat.sum()), int(right.sum()), len(i_s), ranks))
    return out


def main(name: str, seeds: list[int], kinds: list[str]) -> None:
    import os

    from meshmark.core.registration import features as F
    for flag in ("WIDE_ON", "CORNERS_ON", "WIDE_ONLY"):
        if flag in os.environ:
            setattr(F, flag, os.environ[flag] == "1")
    for flag in ("NEAREST", "MAX_PAIRS"):
        if flag in os.environ:
            setattr(ransac, flag, int(os.environ[flag]))
    if "MAX_PAIRS" in os.environ:  # its default argument was bound at import
        ransac.correspondences.__defaults__ = (ransac.MAX_PAIRS,)
    if os.environ.get("UNION") == "1":  # fine and wide descriptors matched apart, pairs united
        plain = ransac.correspondences

        def united(a, b, max_pairs=ransac.MAX_PAIRS):
            d = a.shape[1] // 2
            i1, j1 = plain(a[:, :d], b[:, :d], max_pairs)
            i2, j2 = plain(a[:, d:], b[:, d:], max_pairs)
            code = np.unique(np.concatenate([i1 * len(b) + j1, i2 * len(b) + j2]))
            return code // len(b), code % len(b)

        ransac.correspondences = united
    print({f: getattr(F, f) for f in ("WIDE_ON", "CORNERS_ON")}, ransac.NEAREST, ransac.MAX_PAIRS)
    original = SHAPES[name]()
    t = time.perf_counter()
    ref = build_reference(original)
    print(f"{name}: {len(ref.keypoints)} keypoints, reference {len(ref.to_bytes())} bytes, "
          f"built in {time.perf_counter() - t:.1f} s")  # fmt: skip
    poses = [np.eye(4), *([] if ref.symmetries is None else ref.symmetries)]
    registered = 0
    for seed in seeds:
        for kind in kinds:
            leak = leak_of(original, kind, seed)
            back = np.linalg.inv(leak.truth)

            def error(M: np.ndarray, leak=leak) -> float:
                return min(registration_error(S @ M, leak, original) for S in poses)

            t = time.perf_counter()
            features = describe_suspect(leak.mesh)
            best = None
            for v, view in enumerate(features.views):
                for level, st in enumerate(view_stats(ref, view, back)):
                    if best is None or st[2] > best[1][2]:
                        best = ((v, level), st)
            starts = sorted(error(m) for _, m, _ in align._candidates(ref, features))
            found = [round(error(a.matrix), 4) for a in register(ref, features, max_alignments=3)]
            ok = any(e < 2e-3 for e in found)
            registered += ok
            (v, level), (nk, rep, right, kept, ranks) = best
            ranks = np.asarray(ranks)
            top = [int((ranks < k).sum()) for k in (1, 3, 10)] if len(ranks) else [0, 0, 0]
            print(f" s{seed} {kind:6s} {'REG' if ok else 'miss'} {time.perf_counter() - t:5.1f} s"
                  f"  best view {v} level {level}: kp {nk} repeat {rep} right {right}/{kept}"
                  f" rank<1,3,10 {top}; starts {len(starts)} nearest "
                  f"{[round(e, 2) for e in starts[:2]]}; found {found}", flush=True)  # fmt: skip
    print(f"{name}: registered {registered} of {len(seeds) * len(kinds)}")


if __name__ == "__main__":
    main(sys.argv[1], [int(s) for s in sys.argv[2].split(",")], sys.argv[3].split(","))
