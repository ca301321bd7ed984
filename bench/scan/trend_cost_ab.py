"""Same-process CPU A/B of the Taubin-trend reading's cost: ``core/robust/informed.py`` at a
base revision (``--before``, default ``main``: loaded from git as a module of its own) against
this checkout's, on the blind key tests of ``blind_cost.py`` (16 shortlisted keys, 4 owners
each, early stop at 1e-6 as the scan), alternated call by call so the load of a shared machine
falls on all alike. Only ``reading.informed`` is swapped: the poses, statistics and trends are
the same code. A third column, "none": the base revision without the Taubin-trend reading
(``reading.TAUBIN_TREND = False``), so that "before - none" is what the reading cost and
"after - none" what it costs now; and, less exposed to the load, the CPU inside the Taubin
readings themselves (``trend_soft_bits``), summed over the stage, and of that the part in
its trend (``reading.taubin_trend``: the Taubin step where not cached, one statistics pass);
the rest is the fit. Prints the medians per suspect and whether every score of every key (each
MatchScore, every field) is the same before and after, to the bit.

    nice -n 10 python bench/scan/trend_cost_ab.py --work /tmp/blindcost [--rounds 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blind_cost  # noqa: E402

from meshmark.core.mesh import Mesh  # noqa: E402
from meshmark.core.robust import informed, reading  # noqa: E402
from meshmark.testing import attacks  # noqa: E402
from meshmark.testing.shapes import blob, box, rounded_box  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def module_at(revision: str) -> types.ModuleType:
    """``core/robust/informed.py`` as it is at ``revision``, as a module of its own."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{revision}:core/robust/informed.py"],
                            check=True, capture_output=True, text=True).stdout  # fmt: skip
    module = types.ModuleType("meshmark.core.robust._informed_before")
    module.__file__ = f"{revision}:core/robust/informed.py"
    exec(compile(source, module.__file__, "exec"), module.__dict__)
    return module


def timed(module: types.ModuleType, spent: list[float], name: str = "trend_soft_bits") -> None:
    """Wrap ``module.<name>`` to add the CPU s of each call to ``spent[0]``."""
    inner = getattr(module, name)

    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[0] += time.process_time() - t0

    setattr(module, name, wrapper)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--before", default="main")
    args = parser.parse_args()
    before = module_at(args.before)
    raw_keys, mv, mf = blind_cost.keys(args.work)
    rb = rounded_box(5, exponent=6.0)
    marked = Mesh.from_arrays(mv, mf)
    suspects = {
        "unrelated blob": blob(5, seed=5001),
        "unrelated rounded box": rb.with_vertices(rb.vertices * np.array([1.4, 0.8, 1.1])),
        "unrelated box": box(40, size=(1.5, 0.7, 1.2)),
        "marked": marked,
        "marked, Taubin 60": attacks.taubin_smooth(marked, 60),
        "marked, noise 1 %": attacks.add_noise(marked, 0.01, seed=1),
    }
    modules = {"none": before, "before": before, "after": informed}
    spent, trend = [0.0], [0.0]
    timed(before, spent)
    timed(informed, spent)
    timed(reading, trend, "taubin_trend")
    print(f"{len(raw_keys)} keys, {args.rounds} alternated rounds (+1 warm-up), before = "
          f"{args.before}")  # fmt: skip
    print("| suspect | CPU s none | before | after | after / before | Taubin reading's share "
          "before -> after | CPU s in Taubin readings before (trend + fit) | after (trend + fit) | "
          "every score the same |")
    print("|---|---|---|---|---|---|---|---|---|")
    totals = {"none": 0.0, "before": 0.0, "after": 0.0}
    for name, mesh in suspects.items():
        times: dict[str, list[float]] = {"none": [], "before": [], "after": []}
        inside: dict[str, list[tuple[float, float]]] = {"before": [], "after": []}
        same = True
        for _ in range(args.rounds + 1):  # the first round warms both: not counted
            got = {}
            for which in ("none", "before", "after"):
                reading.informed = modules[which]
                reading.TAUBIN_TREND = which != "none"
                spent[0] = trend[0] = 0.0
                t0 = time.process_time()
                got[which] = blind_cost.blind_stage(mesh, raw_keys, 1e-6)
                times[which].append(time.process_time() - t0)
                if which in inside:
                    inside[which].append((spent[0], trend[0]))
            same = same and got["before"] == got["after"]
        reading.informed, reading.TAUBIN_TREND = informed, True
        mn, mb, ma = (sorted(t[1:])[len(t[1:]) // 2] for t in times.values())
        ib, ia = (sorted(t[1:])[len(t[1:]) // 2] for t in inside.values())  # by the total
        for which, value in zip(totals, (mn, mb, ma), strict=True):
            totals[which] += value
        print(f"| {name} | {mn:.3f} | {mb:.3f} | {ma:.3f} | {ma / mb:.2f} | "
              f"{mb / mn - 1:+.0%} -> {ma / mn - 1:+.0%} | {ib[0]:.4f} ({ib[1]:.4f} + "
              f"{ib[0] - ib[1]:.4f}) | {ia[0]:.4f} ({ia[1]:.4f} + {ia[0] - ia[1]:.4f}) | "
              f"{'yes' if same else 'NO'} |",
              flush=True)
    mn, mb, ma = totals.values()
    print(f"| all | {mn:.3f} | {mb:.3f} | {ma:.3f} | {ma / mb:.2f} | "
          f"{mb / mn - 1:+.0%} -> {ma / mn - 1:+.0%} | | | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
