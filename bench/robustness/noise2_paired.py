"""Paired differences of noise2.py's runs: the same secrets, copies and noise draws under two key
variants, owner -log10 p (variant - base) mean +- standard error over the seeds, per model and
payload and over all of them; and the cells named in every seed by each.

    python bench/robustness/noise2_paired.py RUN.json [...] --base normal --variant antipodal
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import common  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--base", default="normal")
    parser.add_argument("--variant", nargs="+", default=["antipodal"])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = {}
    for path in args.runs:
        for r in json.loads(path.read_text()):
            rows[(r["variant"], r["model"], r["bits"], r["seed"])] = r
    variants = [args.base, *args.variant]
    groups = sorted({(m, b) for (_, m, b, _) in rows}, key=lambda g: (g[1], g[0]))
    attacks = [a for a in next(iter(rows.values()))["attacks"] if a != "unmarked"]
    lines = [
        "# Paired differences of noise2.py's runs (`noise2_paired.py`)",
        "",
        f"- command: `{common.command_line()}`",
        "- cell: owner -log10 p, variant - base, mean +- standard error over the seeds "
        "(same secret, copy draw and noise draw); named: cells whose owner is at p <= 1e-6 "
        "with every innocent above 1e-2 in every seed",
        "",
    ]
    for v in args.variant:
        lines += [f"## {v} - {args.base}", "", "| model, bits | " + " | ".join(attacks) + " |",
                  "|---|" + "---|" * len(attacks)]  # fmt: skip
        pooled: dict[str, list[float]] = {a: [] for a in attacks}
        for m, b in groups:
            seeds = sorted(s for (vv, mm, bb, s) in rows if (vv, mm, bb) == (v, m, b)
                           and (args.base, m, b, s) in rows)  # fmt: skip
            if not seeds:
                continue
            cells = []
            for a in attacks:
                d = [rows[(v, m, b, s)]["attacks"][a]["owner"]
                     - rows[(args.base, m, b, s)]["attacks"][a]["owner"] for s in seeds]
                pooled[a] += d
                se = np.std(d, ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
                cells.append(f"{np.mean(d):+.1f} +- {se:.1f}")
            lines.append(f"| {m} {b} ({len(seeds)}) | " + " | ".join(cells) + " |")
        cells = [f"**{np.mean(d):+.2f} +- {np.std(d, ddof=1) / np.sqrt(len(d)):.2f}** (n {len(d)})"
                 if len(d) > 1 else "-" for d in pooled.values()]  # fmt: skip
        lines += ["| all | " + " | ".join(cells) + " |", ""]
    lines += ["## Named in every seed", "", "| attack | " + " | ".join(variants) + " |",
              "|---|" + "---|" * len(variants)]  # fmt: skip
    for a in attacks:
        cells = []
        for v in variants:
            named = total = 0
            for m, b in groups:
                rs = [r for (vv, mm, bb, _), r in rows.items() if (vv, mm, bb) == (v, m, b)]
                if not rs:
                    continue
                total += 1
                named += all(r["attacks"][a]["owner"] >= 6 and r["attacks"][a]["innocent"] < 2
                             for r in rs)  # fmt: skip
            cells.append(f"{named} / {total}")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    worst = {v: max((r["attacks"][a]["innocent"] for (vv, *_), r in rows.items() if vv == v
                     for a in r["attacks"]), default=float("nan")) for v in variants}  # fmt: skip
    lines += ["", "Most significant innocent over every attack and seed (-log10 p): "
              + ", ".join(f"{v} {w:.1f}" for v, w in worst.items())]  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
