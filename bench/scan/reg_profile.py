"""Where the registration stage's CPU goes on a crawl's suspects (issue 13): counts of every
registration step and fallback, and a cProfile of the stage.

    python bench/scan/reg_profile.py --work DIR [--kind unrelated] [--limit 20] [--profile OUT]

``DIR`` is a ``bench/scan/crawl.py --work`` directory (registry and suspects). Each suspect of
``--kind`` is scanned once in this process (after one warm-up scan); the script counts the calls
of the registration's steps (wrapped at run time, nothing changed) and their CPU seconds.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import json
import pstats
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--kind", default="unrelated")
    parser.add_argument("--limit", type=int, default=20)
    parser.add_argument("--profile", type=Path, default=None)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    from meshmark.core.registration import align, icp, ransac, symmetric
    from meshmark.pipeline import crawl, registered
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.scan import scan_file

    calls: Counter[str] = Counter()
    cpu: defaultdict[str, float] = defaultdict(float)
    depth = Counter()

    def wrap(module, name, label=None):
        fn = getattr(module, name)
        label = label or f"{module.__name__.rsplit('.', 1)[-1]}.{name}"

        @functools.wraps(fn)
        def counted(*a, **k):
            calls[label] += 1
            t0 = time.process_time()
            depth[label] += 1
            try:
                return fn(*a, **k)
            finally:
                depth[label] -= 1
                if depth[label] == 0:
                    cpu[label] += time.process_time() - t0

        setattr(module, name, counted)

    outcome: Counter[str] = Counter()
    real_refine = icp.refine

    def refine_outcome(*a, **k):
        fit = real_refine(*a, **k)
        if not fit.rmse < float("inf"):
            outcome["aborted or no pairs"] += 1
        elif fit.coverage < align.MIN_COVERAGE:
            outcome["finished, coverage below the gate"] += 1
        else:
            outcome["finished, coverage at the gate"] += 1
        return fit

    icp.refine = refine_outcome
    for module, name in [(align, "register"), (align, "register_in_place"), (align, "_candidates"),
                         (align, "whitened_starts"), (align, "_refine_all"), (align, "refined"),
                         (align, "_gate"), (align, "_trimmed_rmse"), (align, "_alignment"),
                         (icp, "refine"), (icp, "first_stage"), (icp, "nearest"),
                         (ransac, "ransac"), (ransac, "scale_peaks"), (ransac, "correspondences"),
                         (registered, "smoothed_features"), (registered, "part_features"),
                         (registered, "looks_noisy"), (registered, "turned"),
                         (registered, "readings"), (registered, "describe"),
                         (symmetric, "part_turns")]:
        wrap(module, name)
    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    suspects = [s for s in manifest["suspects"] if s["kind"] == args.kind][: args.limit]
    scan_file(manifest["suspects"][0]["file"], settings=settings, repo=repo)  # warm-up
    calls.clear()
    cpu.clear()
    profiler = cProfile.Profile(time.process_time)
    t0 = time.process_time()
    verdicts = Counter()
    for s in suspects:
        profiler.enable()
        result = scan_file(s["file"], settings=settings, repo=repo)
        profiler.disable()
        verdicts[result.verdict] += 1
    total = time.process_time() - t0
    n = len(suspects)
    print(f"{n} {args.kind} suspects, verdicts {dict(verdicts)}, "
          f"{total / n * 1000:.0f} CPU ms/file")
    print("| step | calls per file | CPU ms per file |")
    print("|---|---:|---:|")
    for label in sorted(calls, key=lambda k: -cpu[k]):
        print(f"| {label} | {calls[label] / n:.1f} | {cpu[label] / n * 1000:.1f} |")
    print("refine outcomes per file:", {k: v / n for k, v in outcome.items()})
    if args.profile:
        profiler.dump_stats(str(args.profile))
        pstats.Stats(str(args.profile)).sort_stats("cumulative").print_stats(45)
    repo.close()


if __name__ == "__main__":
    sys.exit(main())
