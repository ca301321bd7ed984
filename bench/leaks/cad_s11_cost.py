"""CPU cost of ``registered.apart`` and ``registered.stretched`` on suspects that name nobody.

Both run only when an asset's readings as found named no owner, which on a registry's crawl is
the common case for a file that registers somewhere: here the bench's negatives (run.py's
shapes and scenes, unmarked or foreign, re-posed), each registered to the asset's and the
neighbour's references (what the shortlist names) with the two steps on and off, alternated,
process time in one process (features described afresh, untimed, for each arm).

    python bench/leaks/cad_s11_cost.py l_bracket,box,blob 0,1
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run  # noqa: E402

from meshmark.core import registration  # noqa: E402
from meshmark.pipeline import registered  # noqa: E402


def suspects(name: str, seed: int):
    mesh, neighbour, foreign = run.SHAPES[name](), run.NEIGHBOUR(), run.FOREIGN()
    g = np.random.default_rng(seed)
    for case, fn in run.negative_cases():
        yield case, fn(mesh, neighbour, foreign, g)


def main(names: list[str], seeds: list[int]) -> None:
    apart, stretched = registered.apart, registered.stretched
    neighbour = registered.reference_blobs(run.NEIGHBOUR())[0]
    total = {True: 0.0, False: 0.0}
    for name in names:
        ref = registered.reference_blobs(run.SHAPES[name]())[0]
        for seed in seeds:
            for case, suspect in suspects(name, seed):
                row = {}
                for on in (False, True, False, True):
                    registered.apart = apart if on else (lambda *a, **k: [])
                    registered.stretched = stretched if on else (lambda *a, **k: [])
                    features = registration.describe_suspect(suspect)
                    t = time.process_time()
                    n = sum(len(registered.hypotheses(a, r, suspect, features))
                            for a, r in (("asset", ref), ("neighbour", neighbour)))
                    dt = time.process_time() - t
                    total[on] += dt
                    row.setdefault(on, []).append((round(dt, 2), n))
                print(f"{name:12s} s{seed} {case:32s} off {row[False]} on {row[True]}", flush=True)
    registered.apart, registered.stretched = apart, stretched
    print(f"total process seconds: off {total[False]:.1f}, on {total[True]:.1f}")


if __name__ == "__main__":
    main(sys.argv[1].split(","), [int(s) for s in sys.argv[2].split(",")])
