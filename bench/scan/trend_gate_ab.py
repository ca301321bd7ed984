"""Same-process CPU A/B of the Taubin-trend reading's lean gate (``reading.TREND_LEAN``,
issue 13, session 14) on a ``crawl.py`` world: each chosen suspect (the first of each kind is
the warm-up's) scanned under three variants, alternated file by file (the order reversed every
other file, so the load of a shared machine falls on all alike):

- ``off``: ``TREND_LEAN`` = None, the trend reading read wherever the ordinary reading names
  nobody (the scan before the gate);
- ``gate``: ``TREND_LEAN`` as the tree has it (:func:`reading.trend_leans`);
- ``never``: no trend reading read at all (its count still in the correction): the most any
  gate could save.

Prints per kind the CPU ms per file of the whole scan and of its blind key tests, the
Taubin-trend readings per file (``informed.trend_soft_bits`` calls), and how many files'
results (``ScanResult.to_dict`` less the audit id) differ from ``off``'s, and their verdicts.

    python bench/scan/trend_gate_ab.py --work DIR [--kinds unrelated,crop] [--limit 10]

Runs on a tree with the gate only (commit 3c1fa10 of wip14-crawl14, ``git worktree add`` it; the
gate was measured there and not kept: bench/scan/CRAWL_S14.md).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter, defaultdict
from pathlib import Path

VARIANTS = ("off", "gate", "never")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--kinds", default="unrelated,crop,marked")
    ap.add_argument("--limit", type=int, default=10)
    args = ap.parse_args()

    from meshmark.core import api, robust
    from meshmark.core.robust import informed, reading
    from meshmark.pipeline import crawl
    from meshmark.pipeline import scan as scan_mod
    from meshmark.pipeline.config import load_settings

    lean, real_leans = reading.TREND_LEAN, reading.trend_leans
    band_calls = [0]
    real_band = informed.trend_soft_bits

    def band(*a, **k):
        band_calls[0] += 1
        return real_band(*a, **k)

    informed.trend_soft_bits = band
    blind = [0.0]
    real_detect = api.detect

    def timed(*a, **k):
        t = time.process_time()
        try:
            return real_detect(*a, **k)
        finally:
            blind[0] += time.process_time() - t

    scan_mod.api.detect = timed  # type: ignore[assignment]

    def use(variant: str) -> None:
        reading.TREND_LEAN = None if variant == "off" else lean
        reading.trend_leans = (lambda singles: False) if variant == "never" else real_leans

    manifest = json.loads((args.work / "manifest.json").read_text())
    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    print(f"load average before {os.getloadavg()}; TREND_LEAN {lean}; robust.detect "
          f"{robust.detect is reading.detect}")
    for kind in dict.fromkeys(["marked", *args.kinds.split(",")]):  # warm-up (compilation)
        first = next(s for s in manifest["suspects"] if s["kind"] == kind)
        for v in VARIANTS:
            use(v)
            scan_mod.scan_file(first["file"], settings=settings, repo=repo)
    for kind in args.kinds.split(","):
        suspects = [s for s in manifest["suspects"] if s["kind"] == kind][1 : args.limit + 1]
        cpu: defaultdict[str, float] = defaultdict(float)
        det: defaultdict[str, float] = defaultdict(float)
        bands: Counter[str] = Counter()
        differ: Counter[str] = Counter()
        verdicts: defaultdict[str, Counter[str]] = defaultdict(Counter)
        for i, s in enumerate(suspects):
            out = {}
            for v in (VARIANTS if i % 2 == 0 else VARIANTS[::-1]):
                use(v)
                band_calls[0], blind[0] = 0, 0.0
                t = time.process_time()
                result = scan_mod.scan_file(s["file"], settings=settings, repo=repo)
                cpu[v] += time.process_time() - t
                det[v] += blind[0]
                bands[v] += band_calls[0]
                d = result.to_dict()
                d.pop("audit_id", None)
                out[v] = json.dumps(d, sort_keys=True, default=str)
                verdicts[v][result.verdict] += 1
            for v in VARIANTS[1:]:
                differ[v] += out[v] != out["off"]
        n = max(len(suspects), 1)
        print(f"\n{kind}: {len(suspects)} files; load average {os.getloadavg()}")
        print("| variant | scan CPU ms per file | blind detect CPU ms per file | Taubin-trend "
              "readings per file | results differing from off | verdicts |")
        print("|---|---:|---:|---:|---:|---|")
        for v in VARIANTS:
            print(f"| {v} | {cpu[v] / n * 1000:.1f} | {det[v] / n * 1000:.1f} | "
                  f"{bands[v] / n:.2f} | {differ[v] if v != 'off' else '-'} | "
                  f"{dict(verdicts[v])} |")
        for v in VARIANTS[1:]:
            print(f"{v} / off: scan {cpu[v] / max(cpu['off'], 1e-9):.3f}, blind detect "
                  f"{det[v] / max(det['off'], 1e-9):.3f}")
    use("gate")
    repo.close()


if __name__ == "__main__":
    main()
