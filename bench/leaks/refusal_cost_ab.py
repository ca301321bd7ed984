"""A/B CPU cost of ``registration.register`` on pairs that are not one asset (generated
references against other generated shapes, re-posed): a base ``align.py`` against this tree's,
alternated in one process, with the number of ICP refinements each ran.

    git show 86318b6:core/registration/align.py > /tmp/align_base.py
    python bench/leaks/refusal_cost_ab.py 2 /tmp/align_base.py
"""

from __future__ import annotations

import importlib.util
import sys
import time

import numpy as np

from meshmark.core.registration import align as new
from meshmark.core.registration import build_reference, describe_suspect, icp
from meshmark.testing import shapes


def posed(mesh, seed):
    g = np.random.default_rng(seed)
    q, r = np.linalg.qr(g.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return mesh.with_vertices(mesh.vertices @ q.T * g.uniform(0.5, 2) + g.normal(size=3))


def main() -> None:
    rounds, base = int(sys.argv[1]), sys.argv[2]
    spec = importlib.util.spec_from_file_location("align_base", base)
    old = importlib.util.module_from_spec(spec)
    sys.modules["align_base"] = old
    spec.loader.exec_module(old)
    refs = [build_reference(m, seed=0)
            for m in (shapes.blob(4, seed=1), shapes.box(), shapes.l_bracket())]  # fmt: skip
    others = [shapes.blob(4, seed=2), shapes.blob(4, seed=3), shapes.stepped_block(),
              shapes.tube(), shapes.rounded_box(4)]  # fmt: skip
    suspects = [describe_suspect(posed(m, i)) for i, m in enumerate(others)]
    calls = {"base": 0, "new": 0}
    real = icp.refine
    side = ["base"]

    def counting(*a, **k):
        calls[side[0]] += 1
        return real(*a, **k)

    icp.refine = counting
    cpu = {"base": 0.0, "new": 0.0}
    found = {"base": 0, "new": 0}
    for rnd in range(rounds):
        order = [("base", old), ("new", new)]
        for ref in refs:
            for s in suspects:
                for name, mod in order if rnd % 2 == 0 else order[::-1]:
                    side[0] = name
                    t = time.process_time()
                    found[name] += len(mod.register(ref, s, max_alignments=3))
                    cpu[name] += time.process_time() - t
    print("cpu s", {k: round(v, 2) for k, v in cpu.items()},
          "ratio new/base", round(cpu["new"] / cpu["base"], 3),
          "refinements", calls, "alignments accepted", found)  # fmt: skip


if __name__ == "__main__":
    main()
