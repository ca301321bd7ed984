"""Cell-by-cell comparison of two ``run.py --json`` files (ok, verdict, log10 p, registered,
tests), and each file's counts: ``python bench/leaks/compare_cells.py BEFORE.json AFTER.json``."""

from __future__ import annotations

import json
import sys

FIELDS = ("ok", "verdict", "log10_p", "registered", "tests")


def cells(path: str) -> dict:
    with open(path) as fh:
        rows = json.load(fh)
    return {(r["model"], r["seed"], r["case"]): r for r in rows if r["case"] != "_embed"}


def main(before: str, after: str) -> None:
    a, b = cells(before), cells(after)
    same = 0
    for k, x in a.items():
        y = b[k]
        if all(x[f] == y[f] for f in FIELDS):
            same += 1
            continue
        print(k, "before", *(x[f] for f in FIELDS[:4]), " after", *(y[f] for f in FIELDS[:4]))
    print("identical", same, "of", len(a))
    for name, d in (("before", a), ("after", b)):
        pos = [r for r in d.values() if r["owner"] is not None]
        neg = [r for r in d.values() if r["owner"] is None]
        ae = [r for r in pos if not r["case"].startswith("f ")]
        f = [r for r in pos if r["case"].startswith("f ")]
        print(name, "a-e", sum(r["ok"] for r in ae), len(ae), "f", sum(r["ok"] for r in f),
              len(f), "neg", sum(r["ok"] for r in neg), len(neg),
              "neg match", sum(r["verdict"] == "match" for r in neg))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
