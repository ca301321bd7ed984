"""RANSAC of this revision against an older one's, in one process, on the calls register() makes
for suspects that match nothing: CPU seconds and whether every hypothesis is the same.

    python bench/scan/ransac_ab.py [--base 3d3ad07] [--rounds 3] [--register]

References: two generated blobs, a rounded box and a box (the two symmetric ones widen their
correspondences, ``core/registration/symmetric.py``); suspects: a blob, a rounded box and a box
of other seeds and proportions, never the references' own. Every ``ransac.ransac`` call that
``align._candidates`` makes for the 12 (suspect, reference) pairs is recorded, then replayed
through both modules, alternating which goes first, ``--rounds`` times (process CPU time: other
jobs share the machine). The old module is ``core/registration/ransac.py`` at ``--base``
(``git show``), imported from a temporary folder. The calls are timed by size: up to
``MAX_PAIRS`` correspondences and more (the widened ones). ``--register``: also the whole
``align.register`` of the 12 pairs with either module as ``align``'s RANSAC (CPU per pair, and
whether every alignment is the same).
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


def pairs() -> tuple[list, list]:
    """The references (built) and the suspects' features."""
    references = [shapes.blob(5, seed=100), shapes.blob(5, seed=101),
                  shapes.rounded_box(5, 6.0), shapes.box(40, (2.0, 1.3, 0.9))]  # fmt: skip
    suspects = [shapes.blob(5, seed=200), shapes.rounded_box(5, 4.0),
                shapes.box(40, (1.5, 1.2, 0.7))]  # fmt: skip
    refs = [registration.build_reference(m, seed=0) for m in references]
    return refs, [registration.describe_suspect(mesh) for mesh in suspects]


def recorded_calls(refs: list, described: list) -> list[tuple[tuple, dict]]:
    calls: list[tuple[tuple, dict]] = []
    plain = new.ransac

    def record(*args, **kwargs):
        calls.append((args, kwargs))
        return plain(*args, **kwargs)

    align.ransac.ransac = record
    try:
        for features in described:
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
    ap.add_argument("--register", action="store_true", help="also time align.register")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = old_module(args.base, Path(tmp))
        refs, described = pairs()
        calls = recorded_calls(refs, described)
        for a, k in calls[:3]:  # compile / load both modules' kernels
            old.ransac(*a, **k)
            new.ransac(*a, **k)
        groups = {
            "m <= MAX_PAIRS": [c for c in calls if len(c[0][0]) <= new.MAX_PAIRS],
            "m > MAX_PAIRS (widened)": [c for c in calls if len(c[0][0]) > new.MAX_PAIRS],
        }
        identical = True
        for label, group in groups.items():
            cpu = {"base": 0.0, "this": 0.0}
            for r in range(args.rounds):
                order = [("base", old), ("this", new)]
                for name, module in order if r % 2 == 0 else order[::-1]:
                    t0 = time.process_time()
                    for a, k in group:
                        module.ransac(*a, **k)
                    cpu[name] += time.process_time() - t0
            same_here = all(same(old.ransac(*a, **k), new.ransac(*a, **k)) for a, k in group)
            identical &= same_here
            sizes = sorted(len(a[0]) for a, _ in group)
            count = sum(len(old.ransac(*a, **k)) for a, k in group)
            print(f"{label}: {len(group)} ransac calls, m {sizes[0]}-{sizes[-1]}, "
                  f"{count} hypotheses")  # fmt: skip
            for name in cpu:
                print(
                    f"  {name:4s} ({args.base if name == 'base' else 'this tree'}): "
                    f"{1000 * cpu[name] / args.rounds / len(group):.2f} CPU ms per call"
                )
            print(f"  ratio this / base: {cpu['this'] / cpu['base']:.3f}; every hypothesis the "
                  f"same: {same_here}")  # fmt: skip
        if args.register:
            identical &= register_ab(old, refs, described, args.rounds)
    return 0 if identical else 1


def register_ab(old, refs: list, described: list, rounds: int) -> bool:
    """``align.register`` of every pair with either module as RANSAC: CPU and sameness."""
    cpu = {"base": 0.0, "this": 0.0}
    results: dict[str, list] = {"base": [], "this": []}
    try:
        for r in range(rounds):
            order = [("base", old), ("this", new)]
            for name, module in order if r % 2 == 0 else order[::-1]:
                align.ransac = module
                t0 = time.process_time()
                out = [align.register(ref, f) for f in described for ref in refs]
                cpu[name] += time.process_time() - t0
                results[name] = out
    finally:
        align.ransac = new
    identical = all(
        len(x) == len(y) and all(np.array_equal(p.matrix, q.matrix) and p.overlap == q.overlap
                                 and p.rmse == q.rmse and p.coverage == q.coverage
                                 and p.model == q.model for p, q in zip(x, y, strict=True))
        for x, y in zip(results["base"], results["this"], strict=True))  # fmt: skip
    n = len(results["this"])
    found = sum(len(x) for x in results["this"])
    print(f"align.register: {n} pairs, {found} alignments")
    for name in cpu:
        print(f"  {name:4s}: {1000 * cpu[name] / rounds / n:.1f} CPU ms per registration")
    print(f"  ratio this / base: {cpu['this'] / cpu['base']:.3f}; every alignment the same: "
          f"{identical}")  # fmt: skip
    return identical


if __name__ == "__main__":
    raise SystemExit(main())
