"""Whole-process crawl A/B for the registration speed-ups (issue 13): ``meshmark scan --json
--workers W`` over a ``bench/scan/crawl.py --work`` directory's suspects (every ``--step``-th,
a mix of every kind), base and branch alternated in the same worktree and venv by copying
``core/registration/icp.py`` and ``align.py`` of each variant over the tree (neither holds a
compiled kernel, so numba's cache is the same for both), CPU seconds of the process tree
(``crawl.TreeCpu``); every run's JSON must equal the first's.

    python bench/scan/crawl_reg_ab.py --work DIR --variants DIR [--step 3] [--rounds 2]

``--variants`` holds ``base/`` and ``branch/``, each with its ``icp.py`` and ``align.py``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import crawl  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--variants", type=Path, required=True)
    parser.add_argument("--step", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    manifest["suspects"] = manifest["suspects"][:: args.step]
    target = ROOT / "core" / "registration"
    first = None
    try:
        for r in range(args.rounds):
            for variant in ("base", "branch") if r % 2 == 0 else ("branch", "base"):
                for name in ("icp.py", "align.py"):
                    shutil.copy2(args.variants / variant / name, target / name)
                run = crawl.whole_process(manifest, args.workers)
                first = first if first is not None else run["stdout"]
                same = run["stdout"] == first
                per_file = run["cpu_s"] / len(manifest["suspects"]) * 1000
                print(f"| {r + 1} | {variant} | {run['cpu_s']:.1f} | {per_file:.0f} | "
                      f"{run['wall_s']:.1f} | {'yes' if same else 'NO'} | {run['returncode']} | "
                      f"{run['load_before']} | {run['load_after']} |", flush=True)
    finally:
        for name in ("icp.py", "align.py"):
            shutil.copy2(args.variants / "branch" / name, target / name)
    tally = crawl.judge(manifest, json.loads(first))
    print({k: dict(v) for k, v in tally.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
