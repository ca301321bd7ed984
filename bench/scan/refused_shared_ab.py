"""Same-process A/B of sharing the registrations' refusals within one scan
(``pipeline/registered.py``'s ``Refusals``: the whole suspect's refusals shared by its descriptor
registration and the in-place last resort, the smoothed copy's by the copy's two) against each
call keeping its own (``register`` its own list, ``register_in_place`` none: main before the
change), on bench/scan/crawl.py's own suspects: ``scan_file`` runs each chosen suspect both ways,
alternating the order per round, so the load of a shared machine falls on both alike. Prints CPU
ms per file of the whole scan and of the registration calls, per kind, the ICP refinements run
per file, and whether every file's result (``ScanResult.to_dict``) is identical.

    python bench/scan/refused_shared_ab.py --work DIR [--every 1] [--rounds 1] [--warm 3]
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
from refused_ab import TIMES, counted, timed  # noqa: E402

from meshmark.core import registration  # noqa: E402
from meshmark.core.registration import align, icp  # noqa: E402
from meshmark.pipeline import crawl, registered  # noqa: E402
from meshmark.pipeline.config import load_settings  # noqa: E402
from meshmark.pipeline.scan import scan_file  # noqa: E402

NAMES = ("register", "register_in_place", "refined", "whitened")
SHARED = registered.Refusals.__call__


def per_call(self, features):  # every registration keeps its own refusals, as before
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--warm", type=int, default=3)
    parser.add_argument("--kinds", default=None, help="only these kinds (comma separated)")
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    chosen = manifest["suspects"][:: args.every]
    if args.kinds:
        chosen = [s for s in chosen if s["kind"] in args.kinds.split(",")]
    home = Path(tempfile.mkdtemp(prefix="refused_shared_ab_"))
    shutil.copytree(manifest["home"], home / "home")
    settings = load_settings(home=home / "home", environ={})
    repo = crawl.open_crawl_repository(settings)
    for n in NAMES:
        fn = timed(getattr(align, n), "register")
        setattr(align, n, fn)
        if hasattr(registration, n):  # the package's re-export, what callers use
            setattr(registration, n, fn)
    icp.refine = counted(icp.refine)
    modes = {"per_call": per_call, "shared": SHARED}
    print("load", os.getloadavg(), "files", len(chosen), flush=True)
    cpu: dict[str, dict[tuple[str, str], list[float]]] = {t: defaultdict(list) for t in modes}
    results: dict[str, dict[str, str]] = {t: {} for t in modes}
    for rnd in range(args.rounds + 1):  # round 0 warms both up on a few files, not counted
        for s in chosen if rnd else chosen[: args.warm]:
            for name in (modes if rnd % 2 else list(modes)[::-1]):
                registered.Refusals.__call__ = modes[name]  # type: ignore[method-assign]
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
    print("| kind | files x rounds | phase | per call | shared | shared / per call |")
    print("|---|---:|---|---:|---:|---:|")
    for kind in ("unrelated", "marked", "noise", "crop", "simplified", "all"):
        for phase in ("register", "total", "refinements"):
            b = cpu["per_call"][(kind, phase)]
            r = cpu["shared"][(kind, phase)]
            if not b:
                continue
            k = 1.0 if phase == "refinements" else 1e3
            mb, mr = k * sum(b) / len(b), k * sum(r) / len(r)
            unit = "per file" if phase == "refinements" else "CPU ms per file"
            ratio = f"{mr / mb:.3f}" if mb else "-"
            print(f"| {kind} | {len(b)} | {phase} ({unit}) | {mb:.1f} | {mr:.1f} | {ratio} |")
    differ = [f for f in results["per_call"] if results["per_call"][f] != results["shared"][f]]
    print("every file's result identical:", not differ, "differing:", differ)
    digest = hashlib.sha256("".join(sorted(results["shared"].values())).encode()).hexdigest()
    print("results digest", digest[:16])
    shutil.rmtree(home, ignore_errors=True)
    return 0 if not differ else 1


if __name__ == "__main__":
    raise SystemExit(main())
