"""Case-by-case comparison of two bench/leaks/run.py ``--json`` outputs: each case's verdict,
log10 p, owner named, registered flag, tests and vertex count (not the asset ids, fresh per run,
nor the seconds), and which cases only one of them has.

    python bench/leaks/compare_json.py BEFORE.json AFTER.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FIELDS = ("verdict", "log10_p", "ok", "registered", "tests", "vertices")


def main(before: str, after: str) -> int:
    rows = [{(c["model"], c["seed"], c["case"]): c for c in json.loads(Path(p).read_text())}
            for p in (before, after)]  # fmt: skip
    a, b = rows
    same = differ = 0
    for key in a:
        if key not in b:
            continue
        owner = [c["best"].split("/")[-1] if c.get("best") else None for c in (a[key], b[key])]
        fields = [tuple(c.get(f) for f in FIELDS) for c in (a[key], b[key])]
        if fields[0] == fields[1] and (owner[0] == owner[1] or a[key]["verdict"] != "match"):
            same += 1
        else:
            differ += 1
            print("differs:", key, fields, owner)
    print(f"cases in both: {same + differ}, the same: {same}, different: {differ}; "
          f"only before: {len(set(a) - set(b))}, only after: {len(set(b) - set(a))}")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:3]))
