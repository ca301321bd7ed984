"""Blind detect CPU on a crawl world's unrelated files, split: keys that read no pose (no pose
passes the fill gate: only ``pose_hypotheses`` is paid) and keys that read some, and the CPU
inside the Taubin-trend readings (``informed.trend_soft_bits``). Nothing changed, steps wrapped;
one warm-up scan, then the next LIMIT unrelated suspects of the manifest.

    python bench/scan/blind_key_split.py WORK LIMIT
"""

from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from pathlib import Path

from meshmark.core import robust
from meshmark.core.robust import informed, reading
from meshmark.pipeline import crawl
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.scan import scan_file


def main() -> None:
    work, limit = Path(sys.argv[1]), int(sys.argv[2])
    real_detect, real_read = reading.detect, reading.read_pose_hypotheses
    real_band = informed.trend_soft_bits
    reads = [0]
    band_cpu = [0.0]
    cpu: defaultdict[str, float] = defaultdict(float)
    keys: defaultdict[str, int] = defaultdict(int)

    def read(*a, **k):
        reads[0] += 1
        return real_read(*a, **k)

    def band(*a, **k):
        t = time.process_time()
        try:
            return real_band(*a, **k)
        finally:
            band_cpu[0] += time.process_time() - t

    def detect(*a, **k):
        if k.get("in_original_frame"):
            return real_detect(*a, **k)
        reads[0] = 0
        t = time.process_time()
        out = real_detect(*a, **k)
        kind = "no pose read" if reads[0] == 0 else "some pose read"
        cpu[kind] += time.process_time() - t
        keys[kind] += 1
        return out

    reading.read_pose_hypotheses = read
    informed.trend_soft_bits = band
    robust.detect = detect
    manifest = json.loads((work / "manifest.json").read_text())
    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    suspects = [s for s in manifest["suspects"] if s["kind"] == "unrelated"]
    scan_file(suspects[0]["file"], settings=settings, repo=repo)  # warm-up
    cpu.clear()
    keys.clear()
    band_cpu[0] = 0.0
    t0 = time.process_time()
    for s in suspects[1 : limit + 1]:
        scan_file(s["file"], settings=settings, repo=repo)
    total = time.process_time() - t0
    print(f"{limit} unrelated files, {total / limit * 1000:.0f} CPU ms per file")
    for kind in cpu:
        print(f"  {kind}: {keys[kind] / limit:.1f} keys per file, "
              f"{cpu[kind] / limit * 1000:.1f} CPU ms per file ({cpu[kind] / total:.1%})")
    print(f"  inside informed.trend_soft_bits: {band_cpu[0] / limit * 1000:.1f} CPU ms per file "
          f"({band_cpu[0] / total:.1%})")
    repo.close()


if __name__ == "__main__":
    main()
