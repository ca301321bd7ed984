"""Before / after table of two bench/robustness/scan.py JSON files (same registrations).

    python bench/robustness/grid/compare.py before.json after.json

Cell: owner's -log10 p before -> after (worst seed; collusion: best colluder) / the most
significant innocent after; **bold** = named in every seed after. Then the counts of named cells
and of false matches on the negatives in each file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def table(results: list[dict]) -> dict:
    """(attack, model) -> (worst owner -log10 p, worst innocent, named in every seed)."""
    out: dict = {}
    for job in results:
        for row in job["rows"]:
            m = row["marked"]
            key = (row["attack"], job["model"])
            owner, wrong, named = out.get(key, (float("inf"), 0.0, True))
            out[key] = (min(owner, -m["owner"]), max(wrong, -m["wrong"] if m["wrong"] else 0.0),
                        named and m["named"])  # fmt: skip
    return out


def negatives(results: list[dict]) -> tuple[int, int]:
    rows = [r for job in results for r in job["rows"] if r.get("unmarked") is not None]
    return sum(r["unmarked"]["false_match"] for r in rows), len(rows)


def main(argv: list[str]) -> int:
    before, after = (json.loads(Path(p).read_text()) for p in argv[:2])
    tb, ta = table(before), table(after)
    models = list(dict.fromkeys(job["model"] for job in after))
    attacks = list(dict.fromkeys(row["attack"] for job in after for row in job["rows"]))
    print("| attack | " + " | ".join(models) + " |")
    print("|---|" + "---|" * len(models))
    for attack in attacks:
        cells = []
        for model in models:
            ob, _, _ = tb[(attack, model)]
            oa, wa, na = ta[(attack, model)]
            text = f"{ob:.1f} -> {oa:.1f} / {wa:.1f}"
            cells.append(f"**{text}**" if na else text)
        print(f"| {attack} | " + " | ".join(cells) + " |")
    for name, t, res in (("before", tb, before), ("after", ta, after)):
        attacked = [k for k in t if k[0] != "none"]
        named = sum(t[k][2] for k in attacked)
        false, scans = negatives(res)
        print(f"\n- {name}: {named} of {len(attacked)} attacked cells named in every seed; "
              f"{false} false matches in {scans} scans of the negatives")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
