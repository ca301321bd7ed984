"""The whole scan with q7_diag.py's quantisation variance in every pose (prototype, product
untouched): ``reading.read_pose`` is replaced in-process by one that, when the suspect's vertices
sit on a grid (``q7_diag.grid_steps``), reads each cell with variance sigma^2 / area + v_c
(``q7_diag.cell_llr_q``, mode ``refit``; no smoothing trend or noise-bias fit on that path) and
otherwise calls the product's. The world vertices are those of the scan's analysis mesh; a
pose's affine map from them is fitted by least squares (exact: every pose is affine), and a pose
it does not fit (split faces: other vertices) falls back to the product's reading.

    python bench/robustness/quant_variance_scan.py --models rounded_box,bunny --seeds 0,1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402
import q7_diag as Q  # noqa: E402
import scan as S  # noqa: E402

WORLD: dict[str, np.ndarray | None] = {"V": None}


def patched_read_pose(original):
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import reader_of, recorded_statistics
    from meshmark.core.robust.key import read_key
    from meshmark.core.statistics import SoftBits

    def read_pose(u, faces, key, reader=None, area=None, signs=None, smoothed=None):
        V = WORLD["V"]
        q = None if V is None or len(V) != len(u) else Q.grid_steps(V)
        if q is None:
            return original(u, faces, key, reader, area, signs, smoothed)
        key = read_key(key)
        reader = reader_of(key) if reader is None else reader
        u, faces = np.ascontiguousarray(u, np.float64), c_order(faces)
        area = sample_area(u, faces) if area is None else area
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        if reader.offsets is None:
            return original(u, faces, key, reader, area, signs, smoothed)
        ones = np.hstack([V, np.ones((len(V), 1))])
        coef, *_ = np.linalg.lstsq(ones, u, rcond=None)
        if np.max(np.abs(ones @ coef - u)) > 1e-6 * np.max(np.abs(u)):  # not this suspect's
            return original(u, faces, key, reader, area, signs, smoothed)
        A = coef[:3]  # u = V @ A + b
        W, St, lay = recorded_statistics(u, faces, area, cells)
        g = cells.normals @ A.T  # (the flipped cells' normals read u as the pose u * signs)
        verts = faces.reshape(-1)[lay.sample]
        v = Q.quantisation_variance(V, verts, lay, g, q, len(St), "plane")
        params = key.params
        usable = float(params["reference_cell_area"]) * float(params["min_cell_weight"]) <= W
        llr = Q.cell_llr_q(St, W, reader.offsets, reader.dither, params, usable, v, "refit")
        bits, n = reader.table_bits, key.n_bits
        z = informed.Z_SCALE * np.bincount(bits, llr, n)
        count = np.bincount(bits, usable.astype(np.float64), n).astype(np.int64)
        present = count > 0
        return SoftBits(z=np.where(present, z, 0.0), erased=~present, carriers=count)

    return read_pose


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="rounded_box,bunny,horse,blob,dragon")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--attacks", default="quantise 7 bits,quantise 8 bits,noise 1 %")
    ap.add_argument("--cache", default="/tmp/wang11-cache")
    args = ap.parse_args(argv)
    from meshmark.core.robust import reading
    from meshmark.pipeline.scan import _read_analysis_mesh

    product = reading.read_pose
    mine = patched_read_pose(product)
    print("| suspect | product: owner / best wrong (verdict) | with v_c |")
    print("|---|---|---|")
    for model in args.models.split(","):
        for seed in map(int, args.seeds.split(",")):
            root = Path(args.cache) / S.embed_hash() / f"{model}-64-s{seed}"
            settings, repo, copies = S.register(root, model, 64, seed)
            try:
                for side, guilty in (("marked", S.OWNERS[:1]), ("unmarked", [])):
                    for attack in args.attacks.split(","):
                        path = root / "suspects" / f"{side}-{S.slug(attack)}.ply"
                        if not path.is_file():
                            continue
                        out = []
                        for fn in (product, mine):
                            reading.read_pose = fn
                            WORLD["V"] = _read_analysis_mesh(path, settings).vertices
                            try:
                                r = S.scan(path, settings, repo, guilty)
                            finally:
                                reading.read_pose = product
                                WORLD["V"] = None
                            out.append(r)
                        cells = [f"{-r['owner'] + 0:.2f} / {-r['wrong'] + 0:.2f} ({r['verdict']})"
                                 for r in out]
                        print(f"| {model} s{seed} {side} {attack} | {cells[0]} | {cells[1]} |",
                              flush=True)
            finally:
                repo.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
