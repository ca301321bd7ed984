"""CPU per scanned file before and after a change, in one run: two trees, alternating.

    python bench/scan/smoothing_once.py --work DIR [--before REV] [--per-kind 10] [--rounds 2]

``DIR``: a crawl's work directory (``bench/scan/crawl.py --work DIR`` keeps its registry,
suspects and manifest.json). Its registry home is copied to a temporary directory (the scans'
audit writes stay out of it). Each round runs, for the ``--before`` revision's tree
(:func:`common.revision_tree`) and for this checkout, in turn, one fresh process that scans the
first ``--per-kind`` suspects of every kind in the manifest with ``scan_file`` twice: once to
warm up (numba's kernels: the before tree compiles its own), then timing each file by process
CPU time (other jobs share the cores). Prints the mean CPU
ms per file and kind for each tree and round, the after/before ratio, and whether every file's
result (verdict, candidates with their -log10 p, tests counted) is the same on both trees.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import REPO, revision_tree  # noqa: E402

WORKER = r"""
import json, sys, time
from meshmark.pipeline import crawl
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.scan import scan_file
home, files = sys.argv[1], json.loads(sys.argv[2])
settings = load_settings(home=home, environ={})
repo = crawl.open_crawl_repository(settings)
for _, path in files:  # warm-up pass: numba's kernels (the before tree compiles its own), keys
    scan_file(path, settings=settings, repo=repo)
out = []
for kind, path in files:
    t0 = time.process_time()
    result = scan_file(path, settings=settings, repo=repo).to_dict()
    cpu = time.process_time() - t0
    for drop in ("audit_id", "file"):
        result.pop(drop, None)
    out.append({"kind": kind, "file": path, "cpu_s": cpu, "result": result})
repo.close()
print(json.dumps(out))
"""


def run_tree(pythonpath: str | None, home: str, files: list[tuple[str, str]]) -> list[dict]:
    """One fresh process scanning ``files`` with the tree at ``pythonpath`` (None: installed)."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    done = subprocess.run([sys.executable, "-c", WORKER, home, json.dumps(files)], env=env,
                          capture_output=True, text=True, check=True, timeout=3600)  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--before", default="main")
    parser.add_argument("--per-kind", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    by_kind: dict[str, list[str]] = defaultdict(list)
    for s in manifest["suspects"]:
        by_kind[s["kind"]].append(s["file"])
    files = [(k, f) for k, fs in sorted(by_kind.items()) for f in fs[: args.per_kind]]
    rev = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    print(f"command: python bench/scan/smoothing_once.py --work {args.work} --before "
          f"{args.before} --per-kind {args.per_kind} --rounds {args.rounds}")
    print(f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, after = {rev} "
          f"(this checkout), before = {args.before}; load {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        home = str(Path(tmp) / "home")
        shutil.copytree(manifest["home"], home)
        (Path(tmp) / "before").mkdir()
        before = str(revision_tree(args.before, Path(tmp) / "before"))
        runs: dict[str, list[list[dict]]] = {"before": [], "after": []}
        for r in range(args.rounds):
            for name, path in (("before", before), ("after", None)):
                runs[name].append(run_tree(path, home, files))
                mean = defaultdict(list)
                for item in runs[name][-1]:
                    mean[item["kind"]].append(item["cpu_s"])
                print(f"round {r + 1} {name}: " + ", ".join(
                    f"{k} {1000 * sum(v) / len(v):.0f} ms" for k, v in sorted(mean.items())
                ) + f"; load {os.getloadavg()}")  # fmt: skip
    print("\nmean CPU ms per file over the rounds (before -> after, ratio):")
    for kind in sorted(by_kind):
        cpu = {n: [i["cpu_s"] for run in runs[n] for i in run if i["kind"] == kind] for n in runs}
        b, a = (1000 * sum(cpu[n]) / len(cpu[n]) for n in ("before", "after"))
        print(f"  {kind} ({len(cpu['before']) // args.rounds} files): {b:.0f} -> {a:.0f} "
              f"({a / b:.3f})")
    same = all(x["result"] == y["result"] for run_b in runs["before"] for run_a in runs["after"]
               for x, y in zip(run_b, run_a, strict=True))  # fmt: skip
    print(f"every file's result identical on both trees and all rounds: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
