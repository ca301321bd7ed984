"""What a crawl suspect's scan spends its CPU on, by registration tier and by key reading
(issue 13, session 12): why a file that matches nothing costs so much more than a marked one.

    python bench/scan/unrelated_cost.py --work DIR [--kinds unrelated,marked] [--limit 10]

``DIR``: a ``bench/scan/crawl.py --work`` directory. Each chosen suspect is scanned once in this
process (after one warm-up scan), with the registration's and the reading's steps wrapped at
run time (nothing changed). Per kind and per file:

- ICP refinements by the tier that made their start (RANSAC's best per correspondence set,
  the runners-up, the whitened rotations, the in-place last resort), their CPU ms and how each
  ended (stopped at ``ABORT`` or on a refused alignment; finished below ``MIN_COVERAGE``;
  finished at it, then gated);
- the blind key tests: keys read (``robust.detect`` calls), pose readings, Taubin-trend
  readings, keys where no pose passed the fill gate, and the CPU ms of the blind detects.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter, defaultdict
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--kinds", default="unrelated,marked")
    ap.add_argument("--limit", type=int, default=10)
    args = ap.parse_args()

    from meshmark.core.registration import align, icp
    from meshmark.core.robust import informed, reading
    from meshmark.pipeline import crawl
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.scan import scan_file

    tier = ["none"]
    calls: Counter[str] = Counter()
    cpu: defaultdict[str, float] = defaultdict(float)
    ends: Counter[tuple[str, str]] = Counter()

    def tagging(name, fn):
        def wrapper(*a, **k):
            out = fn(*a, **k)
            tier[0] = name  # the starts about to be refined come from this tier
            return out

        return wrapper

    align._candidates = tagging("descriptor", align._candidates)
    align._runners_up = tagging("runner-up", align._runners_up)
    align.whitened_starts = tagging("whitened", align.whitened_starts)
    align._in_place_starts = tagging("in-place", align._in_place_starts)

    real_refine, real_first = icp.refine, icp.first_stage

    def refine(*a, **k):
        t0 = time.process_time()
        fit = real_refine(*a, **k)
        calls[f"refine {tier[0]}"] += 1
        cpu[f"refine {tier[0]}"] += time.process_time() - t0
        end = ("stopped" if not fit.rmse < float("inf") else
               "below coverage" if fit.coverage < align.MIN_COVERAGE else "gated")  # fmt: skip
        ends[tier[0], end] += 1
        return fit

    def first_stage(*a, **k):
        t0 = time.process_time()
        out = real_first(*a, **k)
        calls[f"first stage {tier[0]}"] += 1
        cpu[f"first stage {tier[0]}"] += time.process_time() - t0
        return out

    icp.refine, icp.first_stage = refine, first_stage

    real_detect, real_read = reading.detect, reading.read_pose_hypotheses
    real_band, real_nothing = informed.trend_soft_bits, reading._nothing_read

    def detect(*a, **k):
        blind = not k.get("in_original_frame", False)
        t0 = time.process_time()
        out = real_detect(*a, **k)
        label = "blind" if blind else "registered"
        calls[f"detect {label}"] += 1
        cpu[f"detect {label}"] += time.process_time() - t0
        return out

    def counted(name, fn):
        def wrapper(*a, **k):
            calls[name] += 1
            return fn(*a, **k)

        return wrapper

    reading.read_pose_hypotheses = counted("pose readings", real_read)
    informed.trend_soft_bits = counted("Taubin-trend readings", real_band)
    reading._nothing_read = counted("keys with no pose read", real_nothing)
    from meshmark.core import robust

    robust.detect = detect  # the profile api.detect calls for blind tests, and the registered reads

    manifest = json.loads((args.work / "manifest.json").read_text())
    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    scan_file(manifest["suspects"][0]["file"], settings=settings, repo=repo)  # warm-up
    for kind in args.kinds.split(","):
        suspects = [s for s in manifest["suspects"] if s["kind"] == kind][: args.limit]
        calls.clear()
        cpu.clear()
        ends.clear()
        verdicts: Counter[str] = Counter()
        t0 = time.process_time()
        for s in suspects:
            verdicts[scan_file(s["file"], settings=settings, repo=repo).verdict] += 1
        n = max(len(suspects), 1)
        total = (time.process_time() - t0) / n * 1000
        print(f"\n{kind}: {len(suspects)} files, verdicts {dict(verdicts)}, "
              f"{total:.0f} CPU ms per file")
        print("| step | calls per file | CPU ms per file |")
        print("|---|---:|---:|")
        for label in sorted(calls):
            ms = f"{cpu[label] / n * 1000:.1f}" if label in cpu else ""
            print(f"| {label} | {calls[label] / n:.2f} | {ms} |")
        if ends:
            print("refinement ends per file:",
                  {f"{t} {e}": round(c / n, 2) for (t, e), c in sorted(ends.items())})  # fmt: skip
    repo.close()


if __name__ == "__main__":
    main()
