"""Same-process A/B, on bench/scan/crawl.py's own suspects, of what this branch changed in
describing a suspect and in the blind key tests: ``core/registration/features.py`` and
``core/robust/informed.py`` are loaded from ``--base``'s sources (``git show``) next to this
tree's, and ``scan_file`` runs each chosen suspect with one set and then the other,
alternating, so the load of a shared machine falls on both alike. Prints CPU ms per file of the
whole scan, of ``api.detect`` (the blind key tests) and of ``registered.describe`` (describing
the suspect), per kind, and whether every file's result (``ScanResult.to_dict``) is identical.
Audit records go to a copy of the registry's home.

    python bench/scan/crawl_blind2_ab.py --base 639d459 --work /tmp/crawlblind2 \\
        [--unrelated 10] [--crop 5] [--rounds 2]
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
import describe_ab  # noqa: E402

from meshmark.core import api  # noqa: E402
from meshmark.core.registration import suspect  # noqa: E402
from meshmark.core.robust import reading  # noqa: E402
from meshmark.pipeline import crawl, registered  # noqa: E402
from meshmark.pipeline.config import load_settings  # noqa: E402
from meshmark.pipeline.scan import scan_file  # noqa: E402

TIMES: dict[str, float] = defaultdict(float)


def timed(fn, phase):
    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            TIMES[phase] += time.process_time() - t0

    return wrapper


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--unrelated", type=int, default=10)
    parser.add_argument("--crop", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    chosen = ([s for s in manifest["suspects"] if s["kind"] == "unrelated"][: args.unrelated]
              + [s for s in manifest["suspects"] if s["kind"] == "crop"][: args.crop])  # fmt: skip
    home = Path(tempfile.mkdtemp(prefix="crawlblind2_ab_"))
    shutil.copytree(manifest["home"], home / "home")
    settings = load_settings(home=home / "home", environ={})
    repo = crawl.open_crawl_repository(settings)
    trees = {
        "base": (describe_ab.base_features(args.base),
                 blind_ab._module(args.base, "core/robust/informed.py", "base_informed")),
        "branch": (suspect.features, reading.informed),
    }  # fmt: skip
    api.detect = timed(api.detect, "detect")
    registered.describe = timed(registered.describe, "describe")
    print("load", os.getloadavg(), "files", len(chosen), flush=True)
    cpu: dict[str, dict[str, list[float]]] = {t: defaultdict(list) for t in trees}
    results: dict[str, dict[str, str]] = {t: {} for t in trees}
    for rnd in range(args.rounds + 1):  # round 0 warms both up (numba caches), not counted
        for s in chosen:
            for name in (trees if rnd % 2 else list(trees)[::-1]):
                suspect.features, reading.informed = trees[name]
                TIMES.clear()
                t0 = time.process_time()
                result = scan_file(s["file"], settings=settings, repo=repo)
                total = time.process_time() - t0
                doc = result.to_dict()
                results[name][s["file"]] = hashlib.sha256(
                    json.dumps(doc, sort_keys=True).encode()).hexdigest()  # fmt: skip
                if rnd:
                    for phase, value in (("total", total), ("detect", TIMES["detect"]),
                                         ("describe", TIMES["describe"])):  # fmt: skip
                        cpu[name][(s["kind"], phase)].append(value)
        print("round", rnd, "load", os.getloadavg(), flush=True)
    suspect.features, reading.informed = trees["branch"]
    repo.close()
    for kind in ("unrelated", "crop"):
        for phase in ("detect", "describe", "total"):
            b = cpu["base"][(kind, phase)]
            r = cpu["branch"][(kind, phase)]
            if not b:
                continue
            mb, mr = 1e3 * sum(b) / len(b), 1e3 * sum(r) / len(r)
            print(f"{kind:9s} {phase:8s} base {mb:7.1f} ms/file  branch {mr:7.1f}  "
                  f"branch/base {mr / mb:.3f}  (n = {len(b)})")
    same = results["base"] == results["branch"]
    print("every file's result identical:", same)
    digest = hashlib.sha256("".join(sorted(results["branch"].values())).encode()).hexdigest()
    print("results digest", digest[:16])
    shutil.rmtree(home, ignore_errors=True)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
