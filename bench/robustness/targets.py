"""Issue 10's identification targets, met or missed, from results already measured (no run).

A cell is met iff the owner (collusion: the best colluder) is at -log10 p >= 6 and every wrong
owner above 1e-2 (-log10 p < 2): in every seed for ``scan.py``'s JSON, in the one run for
``bench/paper/run.py``'s results.json (robust profile). Missed cells show the owner's -log10 p
(worst seed) and, when the owner cleared 6, the best wrong owner's.

    python bench/robustness/targets.py --scan bench/robustness/scan.json \
        --paper bench/paper/64bits/results.json bench/paper/results.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

OWNER, WRONG = 6.0, 2.0
SCAN_TARGETS = [  # issue 10's bench/robustness list, then the rows it shares with the paper's
    "laplacian 10", "laplacian 30", "laplacian 50", "taubin", "quantise 8 bits",
    "quantise 7 bits", "loop subdivision", "midpoint subdivision", "isotropic remeshing",
    "SDF re-extraction", "collusion 2", "collusion 3", "collusion 4",
    "noise 0.5 %", "noise 1 %", "noise 2 %", "simplify 90 %",
]


def verdict(owner: float, wrong: float) -> str:
    owner, wrong = owner + 0.0, wrong + 0.0  # no "-0.0"
    if owner >= OWNER and wrong < WRONG:
        return "met"
    return f"miss {owner:.1f}" if owner < OWNER else f"miss {owner:.1f} / wrong {wrong:.1f}"


def scan_table(path: Path, bits: int) -> list[str]:
    cells: dict = {}
    models: list[str] = []
    for job in json.loads(path.read_text()):
        if job["bits"] != bits:
            continue
        if job["model"] not in models:
            models.append(job["model"])
        for row in job["rows"]:
            m = row["marked"]
            key = (row["attack"], job["model"])
            o, w = cells.get(key, (float("inf"), 0.0))
            cells[key] = (min(o, -m["owner"]), max(w, -m["wrong"] if m["wrong"] else 0.0))
    out = [f"| attack ({bits} bits, every seed) | " + " | ".join(models) + " |",
           "|---|" + "---|" * len(models)]
    met = total = 0
    for a in SCAN_TARGETS:
        if not any((a, m) in cells for m in models):
            continue
        row = []
        for m in models:
            if (a, m) not in cells:
                row.append("-")
                continue
            v = verdict(*cells[(a, m)])
            total += 1
            met += v == "met"
            row.append(v)
        out.append(f"| {a} | " + " | ".join(row) + " |")
    out.append(f"\nMet: {met} of {total}.")
    return out


def paper_table(paths: list[Path]) -> list[str]:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "paper"))
    from run import ATTACKS, attack_id

    jobs: dict = {}
    for p in paths:
        for name, job in json.loads(p.read_text())["results"].items():
            model, bits, profile = name.split("/")
            if profile == "robust" and "attacks" in job:
                jobs[(model, int(bits))] = job["attacks"]
    cols = sorted(jobs, key=lambda k: (k[1], k[0]))
    out = ["| table | attack | " + " | ".join(f"{m} {b}" for m, b in cols) + " |",
           "|---|---|" + "---|" * len(cols)]
    met = {b: [0, 0] for _, b in cols}
    for table, fam, lab, _s, _f in ATTACKS:
        if table == "-":
            continue
        aid = attack_id(fam, lab)
        row = []
        for m, b in cols:
            r = jobs[(m, b)].get(aid, {})
            v = verdict(r.get("owner_nlog10_pfa", 0.0), r.get("wrong_nlog10_pfa", 0.0))
            met[b][0] += v == "met"
            met[b][1] += 1
            row.append(v)
        out.append(f"| {table} | {aid} | " + " | ".join(row) + " |")
    out.append("\nMet: " + "; ".join(f"{b} bits {n} of {t}" for b, (n, t) in sorted(met.items()))
               + ".")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scan", type=Path)
    ap.add_argument("--scan-bits", type=int, default=64)
    ap.add_argument("--paper", type=Path, nargs="*", default=[])
    args = ap.parse_args(argv)
    if args.scan:
        print("\n".join(scan_table(args.scan, args.scan_bits)) + "\n")
    if args.paper:
        print("\n".join(paper_table(args.paper)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
