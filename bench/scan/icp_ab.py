"""ICP of this revision against an older one's, in one process, on the calls register() makes:
CPU seconds and whether every alignment is the same.

    python bench/scan/icp_ab.py [--base 6e21d7c] [--rounds 3]

References: two generated blobs, a rounded box and a box; suspects: a blob, a rounded box and a
box of other seeds and proportions (which match none of them: the crawl's commonest and dearest
case, whose whitened rotation starts run ICP's first stage many times), and one reference's own
shape (which matches). Every ``icp.first_stage`` and ``icp.refine`` call that
``align.register`` makes for the 16 (suspect, reference) pairs is recorded, then replayed
through both modules, alternating which goes first, ``--rounds`` times (process CPU time:
other jobs share the machine). The old module is ``core/registration/icp.py`` at ``--base``
(``git show``), imported from a temporary folder. Identical means every returned map (rotation,
scales, centre, offset), coverage, presence, residual, present and matched array is equal, bit
for bit.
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
from meshmark.core.registration import icp as new
from meshmark.testing import shapes

ROOT = Path(__file__).resolve().parents[2]


def old_module(base: str, folder: Path):
    source = subprocess.run(["git", "show", f"{base}:core/registration/icp.py"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout  # fmt: skip
    path = folder / "icp_base.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("icp_base", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["icp_base"] = module
    spec.loader.exec_module(module)
    return module


def recorded_calls() -> list[tuple[str, tuple, dict]]:
    references = [shapes.blob(5, seed=100), shapes.blob(5, seed=101),
                  shapes.rounded_box(5, 6.0), shapes.box(40, (2.0, 1.3, 0.9))]  # fmt: skip
    suspects = [shapes.blob(5, seed=200), shapes.rounded_box(5, 4.0),
                shapes.box(40, (1.5, 1.2, 0.7)), shapes.blob(5, seed=101)]  # fmt: skip
    refs = [registration.build_reference(m, seed=0) for m in references]
    calls: list[tuple[str, tuple, dict]] = []
    plain = {name: getattr(new, name) for name in ("first_stage", "refine")}

    def recorder(name):
        def record(*args, **kwargs):
            calls.append((name, args, kwargs))
            return plain[name](*args, **kwargs)

        return record

    for name in plain:
        setattr(align.icp, name, recorder(name))
    try:
        for mesh in suspects:
            features = registration.describe_suspect(mesh)
            for ref in refs:
                align.register(ref, features)
    finally:
        for name, function in plain.items():
            setattr(align.icp, name, function)
    return calls


def recorded_queries(replay: list) -> list[tuple]:
    """Every (tree, points, bound) that one pass of ``replay`` asks ``icp.nearest``."""
    queries: list[tuple] = []
    plain = new.nearest

    def record(tree, y, bound):
        queries.append((tree, y, bound))
        return plain(tree, y, bound)

    new.nearest = record
    try:
        for f, a, k in replay:
            f(*a, **k)
    finally:
        new.nearest = plain
    return queries


def _convert(module, args: tuple, kwargs: dict) -> tuple[tuple, dict]:
    """The recorded arguments with this revision's AxisMap / Coarse as the module's own."""

    def one(a):
        if isinstance(a, new.AxisMap):
            return module.AxisMap(a.rotation, a.scales, a.centre, a.offset)
        if isinstance(a, new.Coarse):
            return module.Coarse(one(a.start), None if a.map is None else one(a.map), a.presence)
        return a

    return tuple(one(a) for a in args), {k: one(v) for k, v in kwargs.items()}


def _fields(result) -> list:
    out = []
    for name in ("map", "start", "coverage", "rmse", "present", "matched", "presence"):
        value = getattr(result, name, "absent")
        if hasattr(value, "rotation"):
            out += [value.rotation, value.scales, value.centre, value.offset]
        else:
            out.append(value)
    return out


def same(a, b) -> bool:
    fa, fb = _fields(a), _fields(b)
    return all(
        (x is None and y is None) or np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(fa, fb, strict=True)
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="6e21d7c")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = old_module(args.base, Path(tmp))
        calls = recorded_calls()
        replays = {"base": [(getattr(old, n), *_convert(old, a, k)) for n, a, k in calls],
                   "this": [(getattr(new, n), a, k) for n, a, k in calls]}  # fmt: skip
        for name in replays:  # compile / load the kernels, make the grids
            for f, a, k in replays[name]:
                f(*a, **k)
        cpu = {"base": 0.0, "this": 0.0}
        for r in range(args.rounds):
            order = ["base", "this"] if r % 2 == 0 else ["this", "base"]
            for name in order:
                t0 = time.process_time()
                for f, a, k in replays[name]:
                    f(*a, **k)
                cpu[name] += time.process_time() - t0
        identical = all(
            same(fo(*ao, **ko), fn(*an, **kn))
            for (fo, ao, ko), (fn, an, kn) in zip(replays["base"], replays["this"], strict=True)
        )
        queries = recorded_queries(replays["this"])
        query_cpu = {"tree": 0.0, "grid": 0.0}
        for r in range(args.rounds):
            for name in ["tree", "grid"] if r % 2 == 0 else ["grid", "tree"]:
                t0 = time.process_time()
                for tree, y, bound in queries:
                    if name == "tree":
                        tree.query(y, distance_upper_bound=bound)
                    else:
                        new.nearest(tree, y, bound)
                query_cpu[name] += time.process_time() - t0
    kinds = {n: sum(1 for c in calls if c[0] == n) for n in ("first_stage", "refine")}
    print(f"{len(calls)} ICP calls ({kinds['first_stage']} first_stage, {kinds['refine']} refine)")
    for name in cpu:
        print(f"  {name:4s} ({args.base if name == 'base' else 'this tree'}): "
              f"{cpu[name] / args.rounds:.3f} CPU s per pass")  # fmt: skip
    print(f"  ratio this / base: {cpu['this'] / cpu['base']:.2f}; every alignment the same: "
          f"{identical}")  # fmt: skip
    print(f"  the {len(queries)} nearest-point queries alone: cKDTree.query "
          f"{query_cpu['tree'] / args.rounds:.3f}, icp.nearest (grid) "
          f"{query_cpu['grid'] / args.rounds:.3f} CPU s per pass "
          f"(ratio {query_cpu['grid'] / query_cpu['tree']:.2f})")  # fmt: skip
    return 0 if identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
