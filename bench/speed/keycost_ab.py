"""CPU seconds of a new key (``create_key``: spacing, cell table, calibration) and of the
registration reference (``reference_blobs``) on bench/speed's 556k bunny, this tree against an
earlier revision, in alternating fresh processes (the machine is shared: single timings vary by
tens of percent, so each side is timed several times and the medians compared).

Each process welds and cleans the bunny (run.make_mesh; faces in C order, as meshmark's readers
give them), analyses it, makes one untimed key and reference (numba's cached kernels load), then
times ``--repeats`` keys (64 bits, 60 dB, a fresh analysis each: nothing cached across them) and
references with ``time.process_time``.

    MESHMARK_MODELS=/work/shared/models python bench/speed/keycost_ab.py --before 3d3ad07
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402

SECRET = b"keycost-ab".ljust(32, b".")


def worker(repeats: int) -> dict:
    import numpy as np
    import run

    from meshmark.core import api
    from meshmark.pipeline.registered import reference_blobs
    from meshmark.plugins.cleaning import weld_and_clean

    V, F, _ = run.make_mesh(556_000)
    welded = weld_and_clean(V, np.ascontiguousarray(F)).mesh
    api.create_key(api.analyze(welded), 64, secret=SECRET, target_snr_db=60.0)
    reference_blobs(welded)
    key, ref = [], []
    for _ in range(repeats):
        analysis = api.analyze(welded)
        start = time.process_time()
        api.create_key(analysis, 64, secret=SECRET, target_snr_db=60.0)
        key.append(time.process_time() - start)
        start = time.process_time()
        reference_blobs(welded)
        ref.append(time.process_time() - start)
    return {"key": key, "reference": ref}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", help="the earlier revision (a commit)")
    ap.add_argument("--rounds", type=int, default=3, help="processes per side, alternating")
    ap.add_argument("--repeats", type=int, default=3, help="timings per process")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker)))
        return 0
    if not args.before:
        ap.error("--before is required")
    if not common.MODELS_DIR.is_dir():
        ap.error(f"needs the models folder {common.MODELS_DIR}")
    print(f"# {common.command_line()}; {common.now()}; revision {common.git_revision()} against "
          f"{args.before}; {common.machine()}")  # fmt: skip
    import os
    import subprocess

    def run_side(tree: str | None) -> dict:
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        if tree:
            env["PYTHONPATH"] = tree
        done = subprocess.run([sys.executable, __file__, "--worker", str(args.repeats)], env=env,
                              check=True, capture_output=True, text=True)  # fmt: skip
        return json.loads(done.stdout.strip().splitlines()[-1])

    got: dict[str, dict[str, list[float]]] = {
        side: {"key": [], "reference": []} for side in ("before", "after")
    }
    loads = [" ".join(Path("/proc/loadavg").read_text().split()[:3])]
    with tempfile.TemporaryDirectory(prefix="meshmark-keycost-") as tmp:
        tree = str(common.revision_tree(args.before, Path(tmp)))
        run_side(tree)  # compiles the earlier kernels: untimed
        for _ in range(args.rounds):
            for side, path in (("before", tree), ("after", None)):
                for name, values in run_side(path).items():
                    got[side][name] += values
    loads.append(" ".join(Path("/proc/loadavg").read_text().split()[:3]))
    print(f"load average at start and end: {loads[0]} -> {loads[1]}; {args.rounds} processes per "
          f"side x {args.repeats} timings\n")  # fmt: skip
    print("| stage (CPU s) | before: median (min) | after: median (min) | after / before "
          "(medians) |")
    print("|---|---|---|---|")
    for name in ("key", "reference"):
        b, a = got["before"][name], got["after"][name]
        mb, ma = statistics.median(b), statistics.median(a)
        print(f"| {name} | {mb:.2f} ({min(b):.2f}) | {ma:.2f} ({min(a):.2f}) | {ma / mb:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
