"""CPU time of a key and of a copy under each displacement layout (core/robust/layout.py), the
layouts alternating in one process (the machine's load hits them alike): median over
``--rounds`` of process_time, and each layout's ratio to the window layout's.

    python bench/robustness/energy_speed.py --rounds 3
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--bits", type=int, default=256)
    parser.add_argument("--subdivisions", type=int, default=7, help="of the blob (generated)")
    args = parser.parse_args(argv)
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust.layout import LAYOUTS
    from meshmark.testing.shapes import blob

    meshes = {f"blob({args.subdivisions})": blob(subdivisions=args.subdivisions)}
    if common.MODELS_DIR.is_dir():
        meshes["dragon"] = common.load_mesh("dragon")
    print(f"- command: `{common.command_line()}`; revision {common.git_revision()}; "
          f"{common.machine()}")  # fmt: skip
    print("\n| mesh | vertices | layout | key CPU s | copy CPU s | key / window | copy / window |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for name, mesh in meshes.items():
        analysis = api.analyze(mesh)
        api.create_key(analysis, args.bits, secret=b"w" * 32)  # compiled before timing
        times: dict = {lay: ([], []) for lay in LAYOUTS}
        for r in range(args.rounds):
            for lay in LAYOUTS:
                secret = hashlib.sha256(f"speed {name} {r}".encode()).digest()
                t = time.process_time()
                key = api.create_key(api.analyze(mesh), args.bits, secret=secret,
                                     params={"displacement": lay})  # fmt: skip
                times[lay][0].append(time.process_time() - t)
                code = owner_codeword(key.secret, "owner", args.bits)
                t = time.process_time()
                api.embed(analysis, key, code)
                times[lay][1].append(time.process_time() - t)
        base = [float(np.median(x)) for x in times["window"]]
        for lay in LAYOUTS:
            k, c = (float(np.median(x)) for x in times[lay])
            print(f"| {name} | {mesh.n_vertices} | {lay} | {k:.3f} | {c:.3f} | "
                  f"{k / base[0]:.2f} | {c / base[1]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
