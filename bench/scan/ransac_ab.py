"""RANSAC of this revision against an older one's, in one process, on the calls register() makes
for suspects that match nothing: CPU seconds and whether every hypothesis is the same.

    python bench/scan/ransac_ab.py [--base 3d3ad07] [--rounds 3]

References: two generated blobs, a rounded box and a box (the two symmetric ones widen their
correspondences, ``core/registration/symmetric.py``); suspects: a blob, a rounded box and a box
of other seeds and proportions, never the references' own. Every ``ransac.ransac`` call that
``align._candidates`` makes for the 12 (suspect, reference) pairs is recorded, then replayed
through both modules, alternating which goes first, ``--rounds`` times (process CPU time: other
jobs share the machine). The old module is ``core/registration/ransac.py`` at ``--base``
(``git show``), imported from a temporary folder.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from meshmark.core import registration
from meshmark.core.registration import align
from meshmark.core.registration import ransac as new
from meshmark.testing import shapes

ROOT = Path(__file__).resolve().parents[2]


def old_module(base: str, folder: Path):
    source = subprocess.run(["git", "show", f"{base}:core/registration/ransac.py"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout  # fmt: skip
    path = folder / "ransac_base.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("ransac_base", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["ransac_base"] = module
    spec.loader.exec_module(module)
    return module


def recorded_calls() -> list[tuple[tuple, dict]]:
    references = [shapes.blob(5, seed=100), shapes.blob(5, seed=101),
                  shapes.rounded_box(5, 6.0), shapes.box(40, (2.0, 1.3, 0.9))]  # fmt: skip
    suspects = [shapes.blob(5, seed=200), shapes.rounded_box(5, 4.0),
                shapes.box(40, (1.5, 1.2, 0.7))]  # fmt: skip
    refs = [registration.build_reference(m, seed=0) for m in references]
    calls: list[tuple[tuple, dict]] = []
    plain = new.ransac

    def record(*args, **kwargs):
        calls.append((args, kwargs))
        return plain(*args, **kwargs)

    align.ransac.ransac = record
    try:
        for mesh in suspects:
            features = registration.describe_suspect(mesh)
            for ref in refs:
                align._candidates(ref, features)
    finally:
        align.ransac.ransac = plain
    return calls


def same(h1, h2) -> bool:
    return len(h1) == len(h2) and all(
        a.support == b.support and a.scale == b.scale and np.array_equal(a.rotation, b.rotation)
        and np.array_equal(a.translation, b.translation) for a, b in zip(h1, h2, strict=True)
    )  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="3d3ad07")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = old_module(args.base, Path(tmp))
        calls = recorded_calls()
        for a, k in calls[:3]:  # compile / load both modules' kernels
            old.ransac(*a, **k)
            new.ransac(*a, **k)
        cpu = {"base": 0.0, "this": 0.0}
        for r in range(args.rounds):
            order = [("base", old), ("this", new)]
            for name, module in order if r % 2 == 0 else order[::-1]:
                t0 = time.process_time()
                for a, k in calls:
                    module.ransac(*a, **k)
                cpu[name] += time.process_time() - t0
        identical = all(same(old.ransac(*a, **k), new.ransac(*a, **k)) for a, k in calls)
    sizes = sorted(len(a[0]) for a, _ in calls)
    print(f"{len(calls)} ransac calls, correspondences per call {sizes[0]}-{sizes[-1]} "
          f"(median {sizes[len(sizes) // 2]})")  # fmt: skip
    for name in cpu:
        print(f"  {name:4s} ({args.base if name == 'base' else 'this tree'}): "
              f"{cpu[name] / args.rounds:.3f} CPU s per pass")  # fmt: skip
    print(f"  ratio this / base: {cpu['this'] / cpu['base']:.2f}; every hypothesis the same: "
          f"{identical}")  # fmt: skip
    return 0 if identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
