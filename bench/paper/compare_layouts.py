"""Two bench/paper/run.py results.json files side by side (robust profile): per payload, the
cells at the paper's figure and the owners named, then every attacked cell whose bit accuracy
moved by a point or more or whose verdict changed.

    python bench/paper/compare_layouts.py A/results.json B/results.json [--labels window,normal]

Named: the true owner's -log10 P_fa >= 6 and every wrong owner's < 2 (run.py's summary).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from run import ATTACKS, attack_id  # noqa: E402

FIGURE = {attack_id(a[1], a[2]): a[4] for a in ATTACKS}


def named(row: dict) -> bool:
    return row.get("owner_nlog10_pfa", 0.0) >= 6 and row.get("wrong_nlog10_pfa", 99.0) < 2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--labels", default="A,B")
    args = ap.parse_args(argv)
    la, lb = args.labels.split(",")
    ra, rb = (json.loads(p.read_text())["results"] for p in (args.a, args.b))
    jobs = sorted((j for j in ra if j.endswith("/robust") and j in rb),
                  key=lambda j: (int(j.split("/")[1]), j))
    summary: dict[int, list[int]] = {}
    changed = []
    for job in jobs:
        model, bits, _ = job.split("/")
        b = int(bits)
        s = summary.setdefault(b, [0, 0, 0, 0, 0])
        for aid, x in ra[job]["attacks"].items():
            y = rb[job]["attacks"].get(aid)
            if aid == "none" or y is None or "accuracy" not in x or "accuracy" not in y:
                continue
            fig = FIGURE[aid][model]
            s[0] += 1
            s[1] += 100 * x["accuracy"] >= fig - 1e-9
            s[2] += 100 * y["accuracy"] >= fig - 1e-9
            s[3] += named(x)
            s[4] += named(y)
            d = 100 * (y["accuracy"] - x["accuracy"])
            if abs(d) >= 1.0 or named(x) != named(y):
                changed.append((model, b, aid, fig, x, y, d))
    print(f"| bits | cells | >= paper's figure {la} | {lb} | owner named {la} | {lb} |")
    print("|---:|---:|---:|---:|---:|---:|")
    for b, (n, pa, pb, na, nb) in sorted(summary.items()):
        print(f"| {b} | {n} | {pa} | {pb} | {na} | {nb} |")
    print()
    print(f"Cells whose bit accuracy moved by >= 1 point or whose verdict changed ({la} -> {lb}; "
          "accuracy %, owner / best wrong -log10 P_fa; **named**):\n")
    print("| model | bits | attack | paper | accuracy | change | -log10 P_fa |")
    print("|---|---:|---|---:|---:|---:|---|")

    def pf(r: dict) -> str:
        t = f"{r.get('owner_nlog10_pfa', 0.0):.1f} / {r.get('wrong_nlog10_pfa', 0.0):.1f}"
        return f"**{t}**" if named(r) else t

    for model, b, aid, fig, x, y, d in changed:
        print(f"| {model} | {b} | {aid} | {fig:g} | {100 * x['accuracy']:.1f} -> "
              f"{100 * y['accuracy']:.1f} | {d:+.1f} | {pf(x)} -> {pf(y)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
