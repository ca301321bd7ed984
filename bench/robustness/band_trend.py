"""A/B of a second smoothing trend for informed reading: one Taubin lambda|mu step (Taubin 1995;
lambda 0.5, mu -0.53, MeshLab's defaults) beside the Laplacian trend (reading.smoothing_trend),
on the suspects scan.py cached, blind stage only (``robust.detect`` on each suspect with the
registry's 10 owners, no registration stage). Variant "band": every pose is read as the product
reads it and, when that reading fitted a trend (the callable was asked), read again with the
Taubin step's trend in its place; the reading with the larger mean |z| is kept (a choice that
reads no codeword, so the exact tail for innocents holds). Not product code: the product's
evidence report (core/robust/evidence.py) re-derives each cell with the Laplacian trend, so the
variant belongs in informed.cell_llr (several trends, one chosen by BIC) with evidence.py
following it. WANG_MISSES.md has the run.

    python bench/robustness/band_trend.py --cache /tmp/wang-cache --models dragon,rounded_box
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402
import scan as S  # noqa: E402

BAND_LAMBDA, BAND_MU = 0.5, -0.53


def band_reader():
    """reading.read_pose with the band alternative (see the module docstring)."""
    from meshmark.core import kernels
    from meshmark.core.robust import informed, reading
    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import reader_of, statistics
    from meshmark.core.robust.key import read_key

    product = reading.read_pose

    def read_pose(u, faces, key, reader=None, area=None, signs=None, smoothed=None):
        key = read_key(key)
        reader = reader_of(key) if reader is None else reader
        asked: list[bool] = []
        if reader.offsets is None:
            return product(u, faces, key, reader, area, signs, smoothed)
        u2, f2 = np.ascontiguousarray(u, np.float64), c_order(faces)
        area2 = sample_area(u2, f2) if area is None else area
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        W, Sv = statistics(u2, f2, area2, cells)

        def trend():
            asked.append(True)
            return reading.smoothing_trend(u2, f2, cells, Sv,
                                           None if smoothed is None else smoothed())  # fmt: skip

        def band():
            v = kernels.umbrella_smooth(u2, f2, 1, BAND_LAMBDA)
            v = kernels.umbrella_smooth(v, f2, 1, BAND_MU)
            return reading.smoothing_trend(u2, f2, cells, Sv, (v, sample_area(v, f2)))

        args = (Sv, W, reader.offsets, reader.dither, reader.table_bits, key.params, key.n_bits)
        soft = informed.soft_bits(*args, trend)
        if not asked:
            return soft
        other = informed.soft_bits(*args, band)
        return other if np.mean(np.abs(other.z)) > np.mean(np.abs(soft.z)) else soft

    return product, read_pose


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", default="/tmp/meshmark-bench-robustness")
    ap.add_argument("--models", default="bunny,horse,dragon,blob,rounded_box")
    args = ap.parse_args(argv)
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import reading
    from meshmark.core.signature import shape_signature
    from meshmark.pipeline.scan import _read_analysis_mesh

    product, band = band_reader()
    root = Path(args.cache) / S.embed_hash()
    rows = []
    cpu = {"product": 0.0, "band": 0.0}
    for model in args.models.split(","):
        for run in sorted(root.glob(f"{model}-64-s*")):
            if not (run / "copies.json").is_file():
                continue
            settings, repo, copies = S.register(run, model, 64, int(run.name.rsplit("s", 1)[1]))
            files = sorted((run / "suspects").glob("*.ply")) + [Path(copies["owner-0"]),
                                                                 Path(copies["source"])]
            aid = None
            for path in files:
                mesh = _read_analysis_mesh(path, settings)
                if aid is None:
                    aid = repo.shortlist(shape_signature(mesh), 5)[0]
                    key = AssetKey.from_bytes(repo.open_key(repo.sealed_keys([aid])[aid]))
                    owners = repo.owners_of_assets([aid])[aid]
                    cw = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
                marked = path.name.startswith("marked-") or path == Path(copies["owner-0"])
                name = ("none" if path.parent != run / "suspects"
                        else path.stem.split("-", 1)[1])  # fmt: skip
                out = {"model": model, "seed": run.name, "side": "marked" if marked else
                       "unmarked", "attack": name}  # fmt: skip
                for variant, fn in (("product", product), ("band", band)):
                    reading.read_pose = fn
                    try:
                        t = time.process_time()
                        sc = api.detect(api.analyze(mesh, profile=key.profile), key, cw,
                                        n_candidates=len(owners))  # fmt: skip
                        cpu[variant] += time.process_time() - t
                    finally:
                        reading.read_pose = product
                    own = -sc["owner-0"].log10_false_alarm + 0.0 if marked else 0.0
                    wrong = max(-v.log10_false_alarm + 0.0 for o, v in sc.items()
                                if not marked or o != "owner-0")  # fmt: skip
                    out[variant] = (own, wrong)
                rows.append(out)
                print(f"{model} {run.name} {out['side']:8s} {name:28s} product "
                      f"{out['product'][0]:5.2f} / {out['product'][1]:4.2f}   band "
                      f"{out['band'][0]:5.2f} / {out['band'][1]:4.2f}", flush=True)
            repo.close()
    named = {v: sum(1 for r in rows if r["side"] == "marked" and r[v][0] >= 6 and r[v][1] < 2)
             for v in cpu}  # fmt: skip
    false = {v: sum(1 for r in rows if r["side"] == "unmarked" and r[v][1] >= 6) for v in cpu}
    worst = {v: max((r[v][1] for r in rows if r["side"] == "unmarked"), default=0.0)
             for v in cpu}  # fmt: skip
    marked_n = sum(1 for r in rows if r["side"] == "marked")
    for v in cpu:
        print(f"{v}: {named[v]} of {marked_n} marked suspects named blind; "
              f"{false[v]} false matches, worst unmarked owner {worst[v]:.2f}; CPU {cpu[v]:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
