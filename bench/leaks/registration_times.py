"""Best-of-3 time of each registration stage on blob(5) (10k vertices): a crop (a), a scene (c),
a stretched copy (e), and register against an unrelated blob.

    python bench/leaks/registration_times.py
"""

from __future__ import annotations

import time

import numpy as np

from meshmark.core.registration import build_reference, describe_suspect, register
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak


def best(f, n: int = 3):
    """(least wall time of ``n`` calls, the last result)."""
    times, result = [], None
    for _ in range(n):
        t = time.perf_counter()
        result = f()
        times.append(time.perf_counter() - t)
    return min(times), result


def main() -> None:
    original = shapes.blob(5, seed=3)
    t_ref, reference = best(lambda: build_reference(original))
    out = [f"build_reference {t_ref:.2f}"]
    unrelated = describe_suspect(shapes.blob(5, seed=5))
    t_neg, _ = best(lambda: register(reference, unrelated))
    for kind in ("a", "c", "e"):
        leak = make_leak(original, kind, 1, 0.3, shapes.rounded_box(4))
        t_d, features = best(lambda leak=leak: describe_suspect(leak.mesh))
        t_r, found = best(lambda features=features: register(reference, features))
        out.append(f"{kind}: describe {t_d:.2f} register {t_r:.2f} n={len(found)}")
    x = np.random.default_rng(0).random(10_000_000)
    t_sum, _ = best(lambda: x.sum(), 5)
    out.append(f"unrelated register {t_neg:.2f}; calibration sum(1e7) {t_sum * 1000:.0f} ms")
    print("; ".join(out))


if __name__ == "__main__":
    main()
