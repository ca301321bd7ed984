"""Same-process CPU A/B of the Taubin-trend reading hypothesis (``reading.TAUBIN_TREND``) on the
blind key tests of ``blind_cost.py`` (16 shortlisted keys, 4 owners each, early stop at 1e-6 as
the scan): before (False: the reading and the correction as before it) and after, alternated
call by call so the load of a shared machine falls on both alike. Suspects, 10,242 vertices
each: three that match nothing, asset 0's marked copy, and that copy after Taubin smoothing
(MeshLab's 10 steps and 60), 1 % noise and 30 Laplacian steps. Prints the median CPU s of each
and owner-1's -log10 p (the marked copies' owner) before and after.

    nice -n 10 python bench/scan/taubin_ab.py --work /tmp/blindcost [--rounds 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blind_cost  # noqa: E402

from meshmark.core.mesh import Mesh  # noqa: E402
from meshmark.core.robust import reading  # noqa: E402
from meshmark.testing import attacks  # noqa: E402
from meshmark.testing.shapes import blob, box, rounded_box  # noqa: E402


def owner_p(scores: list) -> float:
    """The best -log10 p of the marked copies' owner (asset 0, owner-1) over the keys."""
    best = 0.0
    for per_key in scores:
        for owner, s in per_key:
            if owner == blind_cost.OWNERS[1]:
                best = max(best, -s.log10_false_alarm + 0.0)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    raw_keys, mv, mf = blind_cost.keys(args.work)
    rb = rounded_box(5, exponent=6.0)
    marked = Mesh.from_arrays(mv, mf)
    suspects = {
        "unrelated blob": blob(5, seed=5001),
        "unrelated rounded box": rb.with_vertices(rb.vertices * np.array([1.4, 0.8, 1.1])),
        "unrelated box": box(40, size=(1.5, 0.7, 1.2)),
        "marked": marked,
        "marked, Taubin 10": attacks.taubin_smooth(marked, 10),
        "marked, Taubin 60": attacks.taubin_smooth(marked, 60),
        "marked, noise 1 %": attacks.add_noise(marked, 0.01, seed=1),
        "marked, Laplacian 30": attacks.laplacian_smooth(marked, 30),
    }
    print(f"{len(raw_keys)} keys, {args.rounds} alternated rounds (+1 warm-up)")
    print("| suspect | CPU s before | CPU s after | ratio | owner -log10 p before | after |")
    print("|---|---|---|---|---|---|")
    totals = {"before": 0.0, "after": 0.0}
    for name, mesh in suspects.items():
        times: dict[str, list[float]] = {"before": [], "after": []}
        named: dict[str, float] = {}
        for _ in range(args.rounds + 1):  # the first round warms both: not counted
            for which in ("before", "after"):
                reading.TAUBIN_TREND = which == "after"
                t0 = time.process_time()
                scores = blind_cost.blind_stage(mesh, raw_keys, 1e-6)
                times[which].append(time.process_time() - t0)
                named[which] = owner_p(scores)
        reading.TAUBIN_TREND = True
        b, a = sorted(times["before"][1:]), sorted(times["after"][1:])
        mb, ma = b[len(b) // 2], a[len(a) // 2]
        totals["before"] += mb
        totals["after"] += ma
        print(f"| {name} | {mb:.3f} | {ma:.3f} | {ma / mb:.2f} | {named['before']:.2f} | "
              f"{named['after']:.2f} |", flush=True)
    print(f"| all | {totals['before']:.3f} | {totals['after']:.3f} | "
          f"{totals['after'] / totals['before']:.2f} | | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
