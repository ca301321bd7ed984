"""Paired differences of the owner's -log10 p between displacement layouts on the same secrets
(energy_layout.py's rows: one key secret per model, payload and seed, the same for every layout):
mean difference against the window layout over the seeds, and its standard error, per model,
payload and attack; then pooled over the models and payloads.

    python bench/robustness/energy_paired.py ROWS.json [ROWS.json ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ATTACKS = ["noise 1 %", "noise 2 %", "crop 30 % + noise 1 %", "simplify 90 %", "laplacian 30",
           "laplacian 50"]  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", type=Path, nargs="+", help="each layout's from the last file")
    args = parser.parse_args(argv)
    found: dict = {}
    for path in args.rows:
        for r in json.loads(path.read_text()):
            found[(r["model"], r["bits"], r["seed"], r["layout"])] = r
    layouts = sorted({k[3] for k in found} - {"window"})
    cases = sorted({k[:2] for k in found})
    print("- command: `python bench/robustness/energy_paired.py " + " ".join(map(str, args.rows))
          + "`")  # fmt: skip
    print("- cell: mean over seeds of (layout - window) owner -log10 p +- its standard error")
    print("\n| model, bits | attack | " + " | ".join(layouts) + " |")
    print("|---|---|" + "---|" * len(layouts))
    pooled: dict = {(lay, a): [] for lay in layouts for a in ATTACKS}
    for model, bits in cases:
        seeds = sorted({k[2] for k in found if k[:2] == (model, bits)})
        for a in ATTACKS:
            cells = []
            for lay in layouts:
                d = [found[(model, bits, s, lay)]["attacks"][a]["owner"]
                     - found[(model, bits, s, "window")]["attacks"][a]["owner"]
                     for s in seeds if (model, bits, s, lay) in found]  # fmt: skip
                pooled[(lay, a)] += d
                se = np.std(d, ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
                cells.append(f"{np.mean(d):+.1f} +- {se:.1f}")
            print(f"| {model} {bits} | {a} | " + " | ".join(cells) + " |")
    print("\n| pooled | attack | " + " | ".join(layouts) + " |")
    print("|---|---|" + "---|" * len(layouts))
    for a in ATTACKS:
        cells = []
        for lay in layouts:
            d = pooled[(lay, a)]
            cells.append(f"{np.mean(d):+.2f} +- {np.std(d, ddof=1) / np.sqrt(len(d)):.2f} "
                         f"(n = {len(d)})")  # fmt: skip
        print(f"| all | {a} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
