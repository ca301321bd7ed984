"""Two bench/paper runs (run.py JSON) cell by cell, for FILL_GATE.md: every cell whose bit
accuracy, erasures or owner / best wrong owner -log10 P_fa differ by more than ``--tol``, and
per table the cells named (P_fa <= 1e-6, every wrong owner above 1e-2) in each run, and any
cell named in the first but not in the second.

    python bench/paper/compare_fill_gate.py BEFORE.json AFTER.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

TABLES = [("no attack", ("none",)), ("Table 4 noise", ("noise",)),
          ("Table 5 simplification", ("simplification",)), ("Table 6 cropping", ("cropping",)),
          ("Table 7 scaling", ("scaling",)), ("Table 8 crop + noise", ("crop + noise",)),
          ("Table 9 crop + scale + noise", ("crop + scale",))]  # fmt: skip


def table_of(attack: str) -> str:
    for name, prefixes in reversed(TABLES):  # "crop + scale", "crop + noise", then "cropping"
        if any(attack.startswith(p) for p in prefixes):
            return name
    return "?"


def named(cell: dict) -> bool:
    return cell["owner_nlog10_pfa"] >= 6 and cell["wrong_nlog10_pfa"] < 2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--tol", type=float, default=0.05)
    args = ap.parse_args(argv)
    a, b = (json.loads(Path(p).read_text())["results"] for p in (args.before, args.after))
    counts: dict[tuple[str, int], list[int]] = {}
    print("| model | bits | attack | before: accuracy, erased, owner / wrong | after |")
    print("|---|---|---|---|---|")
    lost = []
    for job in sorted(a, key=lambda j: (a[j]["bits"], a[j]["model"])):
        for attack, p in a[job]["attacks"].items():
            q = b[job]["attacks"][attack]
            bits = a[job]["bits"]
            c = counts.setdefault((table_of(attack), bits), [0, 0, 0])
            c[0] += named(p)
            c[1] += named(q)
            c[2] += 1
            if named(p) and not named(q):
                lost.append(f"{job} {attack}")
            moved = (abs(p["accuracy"] - q["accuracy"]) > 1e-9 or p["erased"] != q["erased"]
                     or abs(p["owner_nlog10_pfa"] - q["owner_nlog10_pfa"]) > args.tol
                     or abs(p["wrong_nlog10_pfa"] - q["wrong_nlog10_pfa"]) > args.tol)  # fmt: skip
            if moved:
                cells = [f"{100 * x['accuracy']:.1f} %, {x['erased']}, {x['owner_nlog10_pfa']:.1f}"
                         f" / {x['wrong_nlog10_pfa']:.1f}{' **yes**' if named(x) else ''}"
                         for x in (p, q)]  # fmt: skip
                print(f"| {a[job]['model']} | {bits} | {attack} | {cells[0]} | {cells[1]} |")
    print()
    print("| table | bits | named before | named after | of |")
    print("|---|---|---|---|---|")
    for (table, bits), (x, y, n) in sorted(counts.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        print(f"| {table} | {bits} | {x} | {y} | {n} |")
    print()
    print("named before, not after:", ", ".join(lost) if lost else "none")
    return 0


if __name__ == "__main__":
    sys.exit(main())
