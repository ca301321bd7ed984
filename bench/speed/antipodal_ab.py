"""CPU seconds of the robust embed step (analyze + create_key + embed, 256 bits, 60 dB, as
run.py's) with QIM keys and with antipodal keys (schema 5) at ``--budgets`` (the noise bias's
``informed.BIAS_BUDGET``, vertex-pairs), against MeshLab's curvature pass on the same mesh,
alternated in one process (``time.process_time``; the machine is shared, so only the same
round's ratios mean anything). The mesh: run.py's 500k (bunny, quadric collapse + Loop).

    MESHMARK_MODELS=/work/shared/models python bench/speed/antipodal_ab.py --rounds 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402

SECRET = b"\x5a" * 32


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=500_000)
    ap.add_argument("--bits", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--budgets", nargs="+", type=int, default=[2_000_000])
    args = ap.parse_args(argv)
    import numpy as np
    import pymeshlab
    import run

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.mesh import Mesh
    from meshmark.core.robust import informed

    V, F, _ = run.make_mesh(args.size)
    mesh = Mesh.from_arrays(V, F)
    bits = owner_codeword(SECRET, "owner-0", args.bits)

    def embed_step(params: dict) -> float:
        t = time.process_time()
        an = api.analyze(mesh)
        key = api.create_key(an, args.bits, secret=SECRET, target_snr_db=60.0, params=params)
        api.embed(an, key, bits, target_snr_db=60.0)
        return time.process_time() - t

    def meshlab() -> float:
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
        t = time.process_time()
        ms.compute_curvature_principal_directions_per_vertex()
        return time.process_time() - t

    embed_step({"modulation": "qim"})  # numba's caches load
    sides = ["meshlab", "qim"] + [f"antipodal@{b}" for b in args.budgets]
    got: dict[str, list[float]] = {s: [] for s in sides}
    for r in range(args.rounds):
        for s in sides if r % 2 == 0 else sides[::-1]:
            if s == "meshlab":
                got[s].append(meshlab())
            elif s == "qim":
                got[s].append(embed_step({"modulation": "qim"}))
            else:
                informed.BIAS_BUDGET = int(s.split("@")[1])
                got[s].append(embed_step({"modulation": "antipodal"}))
        print({s: round(v[-1], 2) for s, v in got.items()}, flush=True)
    ratios = {s: [a / m for a, m in zip(got[s], got["meshlab"], strict=True)] for s in sides[1:]}
    print(json.dumps({"vertices": len(V), "cpu_s": got, "ratio_to_meshlab": ratios,
                      "median_ratio": {s: statistics.median(v) for s, v in ratios.items()},
                      "load": common.machine()}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
