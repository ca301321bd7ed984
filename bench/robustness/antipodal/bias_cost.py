"""CPU seconds of a new key, QIM against antipodal (schema 5), and of the antipodal key's noise
bias (``informed.noise_bias``) alone, alternated in one process on a generated 10k-vertex blob
and bench/speed's 556k bunny (``run.make_mesh``); ``--pairs`` times the bias at other pair counts.

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/bias_cost.py
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
sys.path.insert(0, str(HERE.parent.parent / "speed"))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SECRET = b"bias-cost".ljust(32, b".")


def mesh_of(size: str):
    from meshmark.core.mesh import Mesh
    from meshmark.testing import shapes

    if size == "10k":
        return shapes.blob(subdivisions=5)
    import run

    from meshmark.plugins.cleaning import weld_and_clean

    V, F, _ = run.make_mesh(556_000)
    return weld_and_clean(V, np.ascontiguousarray(F)).mesh if Mesh else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["10k", "556k"])
    ap.add_argument("--bits", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--pairs", nargs="*", type=int, default=[])
    args = ap.parse_args(argv)
    from meshmark.core import api
    from meshmark.core.robust import informed
    from meshmark.core.robust.embedding import embedding_plan, stored_pose

    out = {}
    for size in args.sizes:
        mesh = mesh_of(size)
        analysis = api.analyze(mesh)
        times: dict[str, list[float]] = {"qim": [], "antipodal": [], "bias": []}
        for p in args.pairs:
            times[f"bias_{p}"] = []
        api.create_key(analysis, args.bits, secret=SECRET, target_snr_db=60.0)  # warm
        for _ in range(args.repeats):
            for mod in ("qim", "antipodal"):
                t = time.process_time()
                key = api.create_key(analysis, args.bits, secret=SECRET, target_snr_db=60.0,
                                     params={"modulation": mod})  # fmt: skip
                times[mod].append(time.process_time() - t)
            plan = embedding_plan(analysis, key)
            args_b = (analysis.mesh.vertices, plan.faces, stored_pose(key), plan.cells, plan.S0)
            t = time.process_time()
            informed.noise_bias(*args_b)
            times["bias"].append(time.process_time() - t)
            for p in args.pairs:
                t = time.process_time()
                informed.noise_bias(*args_b, pairs=p)
                times[f"bias_{p}"].append(time.process_time() - t)
        out[size] = {"vertices": len(mesh.vertices), **times}
        print(size, len(mesh.vertices), {k: [round(x, 3) for x in v] for k, v in times.items()},
              flush=True)  # fmt: skip
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
