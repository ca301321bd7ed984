"""Best-of-3 time of each registration stage on blob(5) (10k vertices): a crop (a), a scene (c),
a stretched copy (e), and register against an unrelated blob. Run: python bench/leaks/registration_times.py"""

import time

import numpy as np

from meshmark.core.registration import build_reference, describe_suspect, register
from meshmark.testing import shapes
from meshmark.testing.leak_attacks import make_leak


def best(f, n=3):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t)
    return min(ts), r


m = shapes.blob(5, seed=3)
t_ref, ref = best(lambda: build_reference(m))
out = [f"build_reference {t_ref:.2f}"]
for kind in ["a", "c", "e"]:
    lk = make_leak(m, kind, 1, 0.3, shapes.rounded_box(4))
    t_d, sf = best(lambda: describe_suspect(lk.mesh))
    t_r, al = best(lambda: register(ref, sf))
    neg = describe_suspect(shapes.blob(5, seed=5))
    t_n, _ = best(lambda: register(ref, neg))
    out.append(
        f"{kind}: describe {t_d:.2f} register {t_r:.2f} unrelated-register {t_n:.2f} n={len(al)}"
    )
x = np.random.rand(10_000_000)
t_s, _ = best(lambda: x.sum(), 5)
print("; ".join(out), f"; calibration sum(1e7) {t_s * 1000:.0f} ms")
