"""Same-process A/B of ``core/registration/align.py`` against ``--base``'s, on bench/scan/crawl.py's
own suspects: ``scan_file`` runs each chosen suspect with base's ``register``,
``register_in_place`` and ``refined`` (its module loaded from ``git show``, over this tree's
``icp``/``ransac``) and then with this tree's, alternating the order per round, so the load of
a shared machine falls on both alike. Prints CPU ms per file of the whole scan and of the
registration calls, per kind, the ICP refinements run per file, and whether every file's result
(``ScanResult.to_dict``) is identical. Audit records go to a copy of the registry's home.

    python bench/scan/refused_ab.py --base 5848143 --work DIR [--every 1] [--rounds 1]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import blind_ab  # noqa: E402

from meshmark.core import registration  # noqa: E402
from meshmark.core.registration import align, icp  # noqa: E402
from meshmark.pipeline import crawl  # noqa: E402
from meshmark.pipeline.config import load_settings  # noqa: E402
from meshmark.pipeline.scan import scan_file  # noqa: E402

NAMES = ("register", "register_in_place", "refined")
TIMES: dict[str, float] = defaultdict(float)
DEPTH = [0]


def timed(fn, phase):
    def wrapper(*args, **kwargs):
        DEPTH[0] += 1
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            DEPTH[0] -= 1
            if DEPTH[0] == 0:
                TIMES[phase] += time.process_time() - t0

    return wrapper


def counted(fn):
    def wrapper(*args, **kwargs):
        TIMES["refinements"] += 1
        return fn(*args, **kwargs)

    return wrapper


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--warm", type=int, default=3)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    chosen = manifest["suspects"][:: args.every]
    home = Path(tempfile.mkdtemp(prefix="refused_ab_"))
    shutil.copytree(manifest["home"], home / "home")
    settings = load_settings(home=home / "home", environ={})
    repo = crawl.open_crawl_repository(settings)
    base = blind_ab._module(args.base, "core/registration/align.py", "base_align")
    trees = {
        "base": {n: timed(getattr(base, n), "register") for n in NAMES},
        "branch": {n: timed(getattr(align, n), "register") for n in NAMES},
    }
    icp.refine = counted(icp.refine)
    print("load", os.getloadavg(), "files", len(chosen), flush=True)
    cpu: dict[str, dict[tuple[str, str], list[float]]] = {t: defaultdict(list) for t in trees}
    results: dict[str, dict[str, str]] = {t: {} for t in trees}
    for rnd in range(args.rounds + 1):  # round 0 warms both up on a few files, not counted
        for s in chosen if rnd else chosen[: args.warm]:
            for name in (trees if rnd % 2 else list(trees)[::-1]):
                for n, fn in trees[name].items():
                    setattr(align, n, fn)
                    if hasattr(registration, n):  # the package's re-export, what callers use
                        setattr(registration, n, fn)
                TIMES.clear()
                t0 = time.process_time()
                result = scan_file(s["file"], settings=settings, repo=repo)
                total = time.process_time() - t0
                doc = result.to_dict()
                results[name][s["file"]] = hashlib.sha256(
                    json.dumps(doc, sort_keys=True).encode()).hexdigest()  # fmt: skip
                if rnd:
                    for phase, value in (("total", total), ("register", TIMES["register"]),
                                         ("refinements", TIMES["refinements"])):  # fmt: skip
                        cpu[name][(s["kind"], phase)].append(value)
                        cpu[name][("all", phase)].append(value)
        print("round", rnd, "load", os.getloadavg(), flush=True)
    repo.close()
    print("| kind | files x rounds | phase | base | branch | branch / base |")
    print("|---|---:|---|---:|---:|---:|")
    for kind in ("unrelated", "marked", "noise", "crop", "simplified", "all"):
        for phase in ("register", "total", "refinements"):
            b = cpu["base"][(kind, phase)]
            r = cpu["branch"][(kind, phase)]
            if not b:
                continue
            k = 1.0 if phase == "refinements" else 1e3
            mb, mr = k * sum(b) / len(b), k * sum(r) / len(r)
            unit = "per file" if phase == "refinements" else "CPU ms per file"
            ratio = f"{mr / mb:.3f}" if mb else "-"
            print(f"| {kind} | {len(b)} | {phase} ({unit}) | {mb:.1f} | {mr:.1f} | {ratio} |")
    differ = [f for f in results["base"] if results["base"][f] != results["branch"][f]]
    print("every file's result identical:", not differ, "differing:", differ)
    digest = hashlib.sha256("".join(sorted(results["branch"].values())).encode()).hexdigest()
    print("results digest", digest[:16])
    shutil.rmtree(home, ignore_errors=True)
    return 0 if not differ else 1


if __name__ == "__main__":
    raise SystemExit(main())
