"""Unrelated coarse suspects against the fill gate (FILL_GATE.md): keys made on four generated
shapes (blob(5) seeds 1, 3, 5 and rounded_box; 64 and 1024 bits), each other shape simplified
70 % and 90 % unmarked, and the pose hypotheses the gate keeps for each key it was not made for
(48 key tests per payload): each one kept is a pose a scan would read for nothing.

    python bench/paper/fill_gate_foreign.py
"""

from __future__ import annotations

from meshmark.core import api, robust
from meshmark.testing import attacks
from meshmark.testing.shapes import blob, rounded_box


def main() -> int:
    shapes = {f"blob{s}": (lambda s=s: blob(5, seed=s)) for s in (1, 3, 5)}
    shapes["rounded_box"] = rounded_box
    total = 0
    for nb in (64, 1024):
        keys = {n: api.create_key(api.analyze(f()), nb, secret=b"k" * 32)
                for n, f in shapes.items()}  # fmt: skip
        for sn, f in shapes.items():
            for frac in (0.7, 0.9):
                sus = api.analyze(attacks.simplify(f(), frac))
                for kn, key in keys.items():
                    if kn == sn:
                        continue
                    reader = robust.reader_of(key)
                    names = [n for n, *_ in robust.pose_hypotheses(sus, key, reader)]
                    total += len(names)
                    if names:
                        print(nb, sn, frac, "key", kn, names, flush=True)
    print("poses read in total", total)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
