"""Time of each registration stage on blob(5) (10k vertices): build_reference, and describe_suspect
and register for a crop (a), a scene (c), a stretched copy (e) and an unrelated blob.

    python bench/leaks/registration_times.py                 # this tree, prints one line
    python bench/leaks/registration_times.py --compare REV --rounds 3 \\
        --out bench/leaks/REGISTRATION_TIMES.md              # REV and this tree, alternated

Each stage: the least of 3 calls, wall clock and CPU (process time; the machine is shared, so
CPU time is the steadier figure), after a first call of each (numba's cached kernels load in
it: timed apart, as the first call of a fresh CLI process pays it). With --compare, REV's code
(``git archive``) and this tree's run alternately in fresh processes, ``rounds`` times each,
and the ratios are of medians over rounds measured in the same run, with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench"))  # bench/common.py
from common import revision_tree, worker_run  # noqa: E402


def _best(f, n: int = 3):
    """(least wall time, least CPU time of ``n`` calls, the last result)."""
    walls, cpus, result = [], [], None
    for _ in range(n):
        w, c = time.perf_counter(), time.process_time()
        result = f()
        cpus.append(time.process_time() - c)
        walls.append(time.perf_counter() - w)
    return min(walls), min(cpus), result


def measure() -> dict[str, float | int]:
    """Every stage's times (s) in this process, and the first calls' (numba's caches loading)."""
    t0, c0 = time.perf_counter(), time.process_time()
    from meshmark.core.registration import build_reference, describe_suspect, register
    from meshmark.testing import shapes
    from meshmark.testing.leak_attacks import make_leak

    out: dict[str, float | int] = {"import": time.perf_counter() - t0,
                                   "import cpu": time.process_time() - c0}  # fmt: skip
    original = shapes.blob(5, seed=3)
    leaks = {k: make_leak(original, k, 1, 0.3, shapes.rounded_box(4)).mesh for k in "ace"}
    t, c = time.perf_counter(), time.process_time()
    reference = build_reference(original)
    features = describe_suspect(leaks["a"])
    register(reference, features)
    out["first calls"] = time.perf_counter() - t
    out["first calls cpu"] = time.process_time() - c
    out["build_reference"], out["build_reference cpu"], reference = _best(
        lambda: build_reference(original)
    )
    suspects = {**leaks, "unrelated": shapes.blob(5, seed=5)}
    for kind, mesh in suspects.items():
        w, c, features = _best(lambda mesh=mesh: describe_suspect(mesh))
        out[f"describe {kind}"], out[f"describe {kind} cpu"] = w, c
        w, c, found = _best(lambda features=features: register(reference, features))
        out[f"register {kind}"], out[f"register {kind} cpu"] = w, c
        out[f"alignments {kind}"] = len(found)
    return out


def compare(rev: str, rounds: int) -> str:
    import numpy as np

    from bench.common import command_line, git_revision, machine, now

    started, t_start = machine(), time.time()
    runs: dict[str, list[dict]] = {rev: [], "this tree": []}
    loads = []
    with tempfile.TemporaryDirectory() as tmp:
        base = revision_tree(rev, Path(tmp))
        for _ in range(rounds):
            for name, path in ((rev, str(base)), ("this tree", None)):
                loads.append(os.getloadavg()[0])
                runs[name].append(worker_run(__file__, path))
    keys = [k for k in runs[rev][0] if not k.startswith("alignments")]
    end = os.getloadavg()
    lines = [
        "# Registration stage times, before and after (bench/leaks/registration_times.py)",
        "",
        f"`{command_line()}`",
        "",
        f"{now()}, revision {git_revision()} against {rev}; {started}; at the end "
        f"{end[0]:.1f} / {end[1]:.1f} / {end[2]:.1f}; 1-min load average at each process's start "
        f"{min(loads):.1f}-{max(loads):.1f}; {time.time() - t_start:.0f} s in all. blob(5) "
        "(10,242 vertices); each stage the least of 3 calls per process, then the median over "
        f"{rounds} processes per tree, the two trees alternated. 'first calls': one "
        "build_reference + describe_suspect + register in a fresh process (numba's cached "
        "kernels load), before the timed calls.",
        "",
        f"| stage | {rev} (s) | this tree (s) | ratio |",
        "|---|---|---|---|",
    ]
    for key in keys:
        a = float(np.median([r[key] for r in runs[rev]]))
        b = float(np.median([r[key] for r in runs["this tree"]]))
        lines.append(f"| {key} | {a:.3f} | {b:.3f} | {a / b:.2f}x |")
    found = {name: {k: r[k] for k in r if k.startswith("alignments")} for name, r in
             ((n, rs[-1]) for n, rs in runs.items())}  # fmt: skip
    lines += ["", f"Alignments found (last process): {json.dumps(found)}.", ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--compare", metavar="REV", help="a git revision to time beside")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure()))
        return
    if args.compare:
        sys.path.insert(0, str(REPO))
        report = compare(args.compare, args.rounds)
        print(report)
        if args.out:
            args.out.write_text(report)
        return
    r = measure()
    print("; ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))


if __name__ == "__main__":
    main()
