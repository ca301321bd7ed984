"""Same-process A/B of the blind key tests against a revision: the functions this branch changed
(``statistics.score_many``, ``collusion.owner_scores``, the informed reader, ``canonical.
undo_axis_scaling``) are loaded from ``--base``'s sources (``git show``) next to this tree's,
and ``blind_cost.py``'s blind stage runs with one set and the other alternately, call by call, so
the load of a shared machine falls on both alike. Prints CPU s per suspect of each and the
digest of every field of every score (``repr``: equal digests = the same scores, to the bit).

    python bench/scan/blind_ab.py --base ebfa6df --work /tmp/blindcost [--rounded-every 1]
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import time
import types
from contextlib import contextmanager
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blind_cost  # noqa: E402

from meshmark.core.mesh import Mesh  # noqa: E402
from meshmark.core.robust import poses, reading  # noqa: E402
from meshmark.testing.shapes import blob, box, rounded_box  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _module(base: str, path: str, name: str) -> types.ModuleType:
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{base}:{path}"], check=True,
                            capture_output=True, text=True).stdout  # fmt: skip
    module = types.ModuleType(name)
    module.__file__ = f"{base}:{path}"
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, module.__file__, "exec"), module.__dict__)  # noqa: S102
    return module


def base_functions(base: str) -> dict:
    stats = _module(base, "core/statistics.py", "base_statistics")
    collusion = _module(base, "core/robust/collusion.py", "base_collusion")
    collusion.score_many = stats.score_many  # its scores through the base's score_many
    informed = _module(base, "core/robust/informed.py", "base_informed")
    canonical = _module(base, "core/canonical.py", "base_canonical")
    return {"owner_scores": collusion.owner_scores, "informed": informed,
            "undo_axis_scaling": canonical.undo_axis_scaling}  # fmt: skip


@contextmanager
def installed(functions: dict):
    saved = (reading.owner_scores, reading.informed, poses.undo_axis_scaling)
    reading.owner_scores = functions["owner_scores"]
    reading.informed = functions["informed"]
    poses.undo_axis_scaling = functions["undo_axis_scaling"]
    try:
        yield
    finally:
        reading.owner_scores, reading.informed, poses.undo_axis_scaling = saved


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--rounded-every", type=int, default=4)
    args = parser.parse_args()
    blind_cost.ROUNDED_EVERY = args.rounded_every
    raw_keys, mv, mf = blind_cost.keys(args.work)
    rb = rounded_box(5, exponent=6.0)
    suspects = {
        "unrelated blob": blob(5, seed=5001),
        "unrelated rounded box": rb.with_vertices(rb.vertices * np.array([1.4, 0.8, 1.1])),
        "unrelated box": box(40, size=(1.5, 0.7, 1.2)),
        "marked": Mesh.from_arrays(mv, mf),
    }
    old = base_functions(args.base)
    print(f"base {args.base}, {len(raw_keys)} keys, {args.rounds} alternated rounds")
    for name, mesh in suspects.items():
        times: dict[str, list[float]] = {"base": [], "branch": []}
        digests: dict[str, set[str]] = {"base": set(), "branch": set()}
        for _ in range(args.rounds + 1):  # the first round warms both: not counted
            for which in ("base", "branch"):
                with installed(old) if which == "base" else _nothing():
                    t0 = time.process_time()
                    scores = blind_cost.blind_stage(mesh, raw_keys, 1e-6)
                    times[which].append(time.process_time() - t0)
                digests[which].add(hashlib.sha256(repr(scores).encode()).hexdigest()[:16])
        b, n = sorted(times["base"][1:]), sorted(times["branch"][1:])
        mb, mn = b[len(b) // 2], n[len(n) // 2]
        print(f"{name}: base {mb:.3f} (min {b[0]:.3f}) branch {mn:.3f} (min {n[0]:.3f}) "
              f"CPU s, ratio {mn / mb:.2f}; digests base {sorted(digests['base'])} "
              f"branch {sorted(digests['branch'])} "
              f"{'SAME' if digests['base'] == digests['branch'] else 'DIFFERENT'}")
    return 0


@contextmanager
def _nothing():
    yield


if __name__ == "__main__":
    raise SystemExit(main())
