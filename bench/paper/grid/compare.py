"""Before / after table of two bench/paper/run.py results.json files (robust profile).

    python bench/paper/grid/compare.py bench/paper/grid/before.json bench/paper/grid/after.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    before, after = (json.loads(Path(p).read_text())["results"] for p in argv[:2])
    print("| model | bits | attack | bit accuracy | owner -log10 p before | after | best wrong "
          "after | named before / after |")
    print("|---|---:|---|---:|---:|---:|---:|---|")
    named = {"before": 0, "after": 0}
    cells = 0
    for job in sorted(before, key=lambda j: (int(j.split("/")[1]), j)):
        model, bits, _ = job.split("/")
        for aid, row in before[job]["attacks"].items():
            new = after[job]["attacks"][aid]
            b, a = row["owner_nlog10_pfa"], new["owner_nlog10_pfa"]
            w = new["wrong_nlog10_pfa"]
            nb, na = b >= 6 and row["wrong_nlog10_pfa"] < 2, a >= 6 and w < 2
            cells += 1
            named["before"] += nb
            named["after"] += na
            acc = new.get("accuracy")
            acc_text = f"{100 * acc:.1f}" if acc is not None else "-"
            print(f"| {model} | {bits} | {aid} | {acc_text} | {b:.1f} | {a:.1f} | {w:.1f} | "
                  f"{'yes' if nb else 'no'} / {'yes' if na else 'no'} |")
    print(f"\nNamed (owner <= 1e-6, best wrong owner > 1e-2): {named['before']} of {cells} "
          f"cells before, {named['after']} after.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
