"""Registration of leaked copies of CAD-like generated shapes (flat faces, sharp creases) and of
blob / rounded box, with and without the correspondences widened by the reference's rotations
(core/registration/symmetric.py); prints, per leak, the RANSAC starts' nearest errors and every
alignment's (error, coverage, residual), errors the least over the original's symmetries.

    python bench/leaks/cad_registration.py box 3,4,5 a,b,c,d,e,a:50,b:50,d+s,a+n
    NOWIDEN=1 python bench/leaks/cad_registration.py ...    # before: not widened
    FINEONLY=1 python bench/leaks/cad_registration.py ...   # the fine descriptors alone (a
                                                            # format-2 reference's registration)

Leak kinds are meshmark.testing.leak_attacks.make_leak's ('a:50' crops 50 %, else 30 %), '+n'
adds noise 0.3 %, '+s' simplification 50 %. A leak is registered when an alignment's error is
below 0.002 RMS radii (bench/leaks/registration.py's tolerance).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import replace

import numpy as np

from meshmark.core.registration import align, build_reference, describe_suspect, register, symmetric
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak, registration_error, simplified, with_noise

SHAPES = {
    "box": lambda: shapes.box(30),
    "rounded_box": lambda: shapes.rounded_box(5),
    "blob": lambda: shapes.blob(5, seed=7),
    "l_bracket": shapes.l_bracket,
    "stepped_block": shapes.stepped_block,
    "tube": shapes.tube,
    "coaxial_tube": lambda: shapes.tube(offset=0.0),
}


def main(name: str, seeds: list[int], kinds: list[str]) -> None:
    if os.environ.get("NOWIDEN"):
        symmetric.widen = lambda i, t, r: (i, t)
    original = SHAPES[name]()
    ref = build_reference(original)
    if os.environ.get("FINEONLY"):
        ref = replace(ref, wide_descriptors=ref.wide_descriptors[:0])
    poses = [np.eye(4), *([] if ref.symmetries is None else ref.symmetries)]
    print(f"{name}: {len(ref.keypoints)} keypoints, {len(poses) - 1} self-maps "
          f"({len(symmetric.rigid_rotations(ref.symmetries))} rotations)")  # fmt: skip
    registered = 0
    for seed in seeds:
        for kind in kinds:
            base, fraction = kind.rstrip("+ns"), 0.3
            if ":" in base:
                base, pct = base.split(":")
                fraction = int(pct) / 100
            leak = make_leak(original, base, seed, fraction, other=shapes.blob(4, seed=23))
            if kind.endswith("+n"):
                leak = with_noise(leak, 0.003, seed, original)
            if kind.endswith("+s"):
                leak = simplified(leak, 0.5)

            def error(M: np.ndarray, leak=leak) -> float:
                return min(registration_error(S @ M, leak, original) for S in poses)

            t = time.perf_counter()
            features = describe_suspect(leak.mesh)
            starts = sorted(error(m) for _, m, _ in align._candidates(ref, features))
            found = [(round(error(a.matrix), 4), round(a.coverage, 2), round(a.rmse, 4))
                     for a in register(ref, features, max_alignments=3)]  # fmt: skip
            registered += any(e < 2e-3 for e, _, _ in found)
            print(f" s{seed} {kind:6s} {time.perf_counter() - t:5.1f} s  starts {len(starts)}, "
                  f"nearest {[round(e, 2) for e in starts[:3]]}; alignments {found}",
                  flush=True)  # fmt: skip
    print(f"{name}: registered {registered} of {len(seeds) * len(kinds)}")


if __name__ == "__main__":
    main(sys.argv[1], [int(s) for s in sys.argv[2].split(",")], sys.argv[3].split(","))
