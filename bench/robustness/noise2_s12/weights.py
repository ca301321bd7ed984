# ruff: noqa  (a diagnostic script, kept as it was run: bench/robustness/NOISE2_S12.md)
"""Is the per-bit z calibrated, and would any codeword-free transform of it score the owner
better (collect.py's readings; exact score, one candidate)?

    python bench/robustness/noise2_s12/weights.py /tmp/z64.pkl
"""

import pickle
import sys

import numpy as np

from meshmark.core.statistics import SoftBits, score

rows = pickle.load(open(sys.argv[1], "rb"))
# calibration: agreement vs |z|
Z = np.concatenate([r[3] for r in rows])
C = np.concatenate([r[5] for r in rows])
agree = (Z > 0) == C
a = np.abs(Z)
for lo, hi in [(0, 0.25), (0.25, 0.5), (0.5, 1), (1, 1.5), (1.5, 2), (2, 3), (3, 5), (5, 99)]:
    m = (a >= lo) & (a < hi)
    if m.sum():
        print(
            f"|z| {lo}-{hi}: n {m.sum()} agree {agree[m].mean():.3f} predicted {np.mean(1 / (1 + np.exp(-2 * a[m]))):.3f}"
        )


def lp(z, code):
    return -score(
        SoftBits(z, np.zeros(len(z), bool), np.ones(len(z), np.int64)), code, 1
    ).log10_false_alarm


tr = {
    "id": lambda z: z,
    "x0.5": lambda z: 0.5 * z,
    "x2": lambda z: 2 * z,
    "pow0.5": lambda z: np.sign(z) * np.abs(z) ** 0.5,
    "pow1.5": lambda z: np.sign(z) * np.abs(z) ** 1.5,
    "clip1": lambda z: np.clip(z, -1, 1),
    "clip2": lambda z: np.clip(z, -2, 2),
    "sign": np.sign,
    "tanh": lambda z: np.tanh(z),
    "logcal": None,
}
models = sorted(set(r[0] for r in rows), key=[r[0] for r in rows].index)
print("model", *tr)
for model in models:
    rs = [r for r in rows if r[0] == model]
    res = {k: [] for k in tr}
    for r in rs:
        z = r[3]
        code = r[5]
        for k, f in tr.items():
            if f is None:
                continue
            res[k].append(lp(f(z), code))
    print(
        model,
        " ".join(f"{np.mean(v):.2f}" for k, v in res.items() if v),
        "| min id",
        f"{min(res['id']):.2f}",
    )
