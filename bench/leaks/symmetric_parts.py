"""The dev set of bench/leaks/SYMMETRIC_PARTS.md: leaks of a generated shape (unmarked,
``testing.leak_attacks.make_leak``) registered by ``register`` alone and with each alignment's
part turned onto itself (``registered.turned``), read as the scan plans them.

    python bench/leaks/symmetric_parts.py l_bracket 0-11 a:50,b:50,a:40

Per leak: the errors of the alignments as found, how many readings the scan plans with the
turned ones, which of them is the right one (error below 0.002 RMS radii, the least over the
original's symmetries), the CPU seconds the turns cost; then the totals.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from meshmark.core.registration import build_reference, describe_suspect, register
from meshmark.pipeline import registered
from meshmark.testing.leak_attacks import make_leak, registration_error

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from cad_registration import SHAPES  # noqa: E402

TOLERANCE = 2e-3


def main(name: str, seeds: list[int], kinds: list[str]) -> None:
    original = SHAPES[name]()
    reference = build_reference(original)
    symmetries = [np.eye(4), *registered.symmetries(reference)]
    alone = turned_ok = 0
    for seed in seeds:
        for kind in kinds:
            base, pct = kind.split(":")
            leak = make_leak(original, base, seed, int(pct) / 100)

            def error(M: np.ndarray, leak=leak) -> float:
                return min(registration_error(S @ M, leak, original) for S in symmetries)

            features = describe_suspect(leak.mesh)
            found = register(reference, features, max_alignments=registered.REGISTERED)
            t = time.process_time()
            extra = registered.turned(reference, found, dict.fromkeys(found, features))
            cpu = time.process_time() - t
            readings = registered.poses(reference, found, extra)
            errors = [error(M) for _, M in readings]
            direct = [error(a.matrix) for a in found]
            right = next((i for i, e in enumerate(errors) if e < TOLERANCE), None)
            alone += any(e < TOLERANCE for e in direct)
            turned_ok += right is not None
            print(f" s{seed} {kind:5s} as found {[round(e, 3) for e in direct]}; "
                  f"readings {len(readings)}, right one {right}; turns {cpu:.2f} s CPU",
                  flush=True)  # fmt: skip
    n = len(seeds) * len(kinds)
    print(f"{name}: registered {alone} of {n} as found, {turned_ok} of {n} with the turns")


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


if __name__ == "__main__":
    main(sys.argv[1], _seeds(sys.argv[2]), sys.argv[3].split(","))
