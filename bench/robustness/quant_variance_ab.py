"""A/B of the quantisation variance (meshmark.core.robust.quantisation) through the product's
scan: every suspect scanned twice in one process, with ``quantisation.ENABLED`` off (today's
reading) and on, with scan.py's registrations and suspects (same cache layout) and the CPU time
of each scan. Owner / best wrong -log10 p as scan.py scores them. An attack ``draco N bits`` is
a round trip through Draco (DracoPy, ``quantization_bits=N``: one grid step, the bounding box's
largest side over 2^N - 1, on every axis) written as PLY.

    python bench/robustness/quant_variance_ab.py --models rounded_box,bunny,blob --seeds 0,1
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import scan as S  # noqa: E402


def attacked(attack: str, seed: int, mesh):
    """scan.py's attack, or a Draco round trip (``draco N bits``)."""
    words = attack.split()
    if words[0] != "draco":
        return S.attack_fn(attack, seed)(mesh)
    import DracoPy
    import numpy as np

    from meshmark.core.mesh import Mesh

    data = DracoPy.encode(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32),
                          quantization_bits=int(words[1]))  # fmt: skip
    out = DracoPy.decode(data)
    return Mesh.from_arrays(np.asarray(out.points, np.float64),
                            np.asarray(out.faces, np.int64).reshape(-1, 3))  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="rounded_box,bunny,horse,blob,dragon")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--attacks", default="quantise 7 bits,quantise 8 bits")
    ap.add_argument("--sides", default="marked,unmarked")
    ap.add_argument("--cache", default="/tmp/wang11-cache")
    args = ap.parse_args(argv)
    from meshmark.core.robust import quantisation
    from meshmark.plugins.formats import write_ply_mesh

    print("| suspect | off: owner / best wrong (verdict) | on | CPU s off / on |")
    print("|---|---|---|---|")
    for model in args.models.split(","):
        for seed in map(int, args.seeds.split(",")):
            root = Path(args.cache) / S.embed_hash() / f"{model}-64-s{seed}"
            root.mkdir(parents=True, exist_ok=True)
            settings, repo, copies = S.register(root, model, 64, seed)
            try:
                for side in args.sides.split(","):
                    guilty = S.OWNERS[:1] if side == "marked" else []
                    for attack in args.attacks.split(","):
                        path = root / "suspects" / f"{side}-{S.slug(attack)}.ply"
                        if not path.is_file():
                            path.parent.mkdir(exist_ok=True)
                            src = copies[S.OWNERS[0]] if side == "marked" else copies["source"]
                            sus = attacked(attack, seed, S.read_copy(Path(src)))
                            write_ply_mesh(path, sus.vertices, sus.faces)
                        out, cpu = [], []
                        for enabled in (False, True):
                            quantisation.ENABLED = enabled
                            t = time.process_time()
                            try:
                                out.append(S.scan(path, settings, repo, guilty))
                            finally:
                                quantisation.ENABLED = True
                            cpu.append(time.process_time() - t)
                        cells = [f"{-r['owner'] + 0:.2f} / {-r['wrong'] + 0:.2f} ({r['verdict']})"
                                 for r in out]
                        print(f"| {model} s{seed} {side} {attack} | {cells[0]} | {cells[1]} | "
                              f"{cpu[0]:.1f} / {cpu[1]:.1f} |", flush=True)
            finally:
                repo.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
