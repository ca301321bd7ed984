"""Cell-by-cell comparison of two ``bench/leaks/run.py --json`` runs (QIM and antipodal keys).

    python bench/leaks/compare_modulations.py QIM.json ANTIPODAL.json

Prints a markdown table per case (named per run, the owner's mean log10 p where the best
candidate is the copy's owner in both runs), the flips either way and the cases whose owner's
log10 p moved by more than one decade (bench/leaks/ANTIPODAL.md).
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np


def owner_p(r: dict) -> float | None:
    """The owner's log10 p when the best candidate is the copy's owner (else None)."""
    if r["owner"] is None or r["best"] is None or not r["best"].endswith("/" + r["owner"]):
        return None
    return float(r["log10_p"])


def main(argv: list[str]) -> int:
    runs = []
    for path in argv[:2]:
        with open(path) as fh:
            rows = json.load(fh)
        runs.append({(r["model"], r["seed"], r["case"]): r for r in rows if r["case"] != "_embed"})
    q, a = runs
    if q.keys() != a.keys():
        raise SystemExit("the two runs did not scan the same cases")
    by_case: dict[str, list[tuple]] = defaultdict(list)
    for k in q:
        by_case[k[2]].append(k)
    print("| case | named QIM | named antipodal | owner log10 p QIM | antipodal | mean diff |")
    print("|---|---|---|---|---|---|")
    for case, ks in by_case.items():
        both = [k for k in ks if owner_p(q[k]) is not None and owner_p(a[k]) is not None]
        pq = [owner_p(q[k]) for k in both]
        pa = [owner_p(a[k]) for k in both]
        means = (f"{np.mean(pq):.2f} | {np.mean(pa):.2f} | {np.mean(pa) - np.mean(pq):+.2f}"
                 if both else "- | - | -")  # fmt: skip
        print(f"| {case} | {sum(q[k]['ok'] for k in ks)}/{len(ks)} | "
              f"{sum(a[k]['ok'] for k in ks)}/{len(ks)} | {means} |")
    pos = [k for k in q if q[k]["owner"] is not None]
    both = [k for k in pos if owner_p(q[k]) is not None and owner_p(a[k]) is not None]
    d = np.array([owner_p(a[k]) - owner_p(q[k]) for k in both])  # type: ignore[operator]
    print(f"\nowner's log10 p, antipodal - QIM, over the {len(both)} of {len(pos)} positives "
          f"whose best candidate is the owner in both runs: mean {d.mean():+.2f}, "
          f"median {np.median(d):+.2f}, min {d.min():+.2f}, max {d.max():+.2f}")
    print("\nflips (named in one run only):")
    for k in q:
        if q[k]["ok"] != a[k]["ok"]:
            print(f"  {k}: QIM {q[k]['verdict']} {q[k]['log10_p']} {q[k]['best']}; "
                  f"antipodal {a[k]['verdict']} {a[k]['log10_p']} {a[k]['best']}")
    print("\nowner's log10 p moved by more than one decade:")
    for k, x in zip(both, d, strict=True):
        if abs(x) > 1:
            print(f"  {k}: QIM {owner_p(q[k])} antipodal {owner_p(a[k])}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
