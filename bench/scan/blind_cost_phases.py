"""bench/scan/crawl.py's registry and suspects (``--fraction 0.3``) and its warm per-phase CPU
means per kind of suspect, without the whole-process runs (bench/scan/BLIND_COST.md).

    python bench/scan/blind_cost_phases.py WORK [N_ASSETS]   # default 20 assets
"""

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import crawl  # noqa: E402

work = Path(sys.argv[1])
m = crawl.build(work, int(sys.argv[2]) if len(sys.argv) > 2 else 20, 4, 0.3)
print("load", os.getloadavg())
phases, n = crawl.phases_per_kind(m)
for kind in phases:
    print(kind, n[kind], {k: round(v * 1000, 1) for k, v in phases[kind].items()})
