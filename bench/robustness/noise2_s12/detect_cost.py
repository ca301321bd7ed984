"""CPU of detect on a named copy and on an unmarked one: the reader of this tree (every pose
read before any is scored: reading.pose_factors) against the reader before it (``--before``: a
copy of core/robust/reading.py at the base revision, loaded beside it on the same lower-level
code), alternated in one process (bench/robustness/NOISE2_S12.md).

    python bench/robustness/noise2_s12/detect_cost.py --before /tmp/n2base/core/robust/reading.py
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import time

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", required=True)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust import reading
    from meshmark.testing import attacks
    from meshmark.testing.shapes import blob, rounded_box

    spec = importlib.util.spec_from_file_location("reading_before", args.before)
    assert spec is not None and spec.loader is not None
    before = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(before)
    for name, mesh in (("blob", blob(subdivisions=5)), ("rounded_box", rounded_box())):
        an = api.analyze(mesh)
        key = api.create_key(an, 64, secret=hashlib.sha256(name.encode()).digest())
        owners = {f"o{i}": owner_codeword(key.secret, f"o{i}", 64) for i in range(10)}
        copy = mesh.with_vertices(api.embed(an, key, owners["o0"]).vertices)
        for case, suspect in (("noise 1 %", attacks.add_noise(copy, 0.01, seed=1)),
                              ("unmarked", mesh)):  # fmt: skip
            a = api.analyze(suspect)
            times: dict[str, list[float]] = {"before": [], "after": []}
            for _ in range(args.rounds):
                for label, fn in (("before", before.detect), ("after", reading.detect)):
                    t = time.process_time()
                    fn(a, key, owners, 10, stop_below=1e-6)
                    times[label].append(time.process_time() - t)
            b, f = np.median(times["before"]), np.median(times["after"])
            print(f"| {name} | {case} | {1000 * b:.0f} | {1000 * f:.0f} | {f / b:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
