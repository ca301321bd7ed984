"""How much a better per-cell reading could still buy after 2 % uniform noise (issue 10, session
12): the owner's evidence in the true pose under the product's reading and under oracle readings
that know what the suspect cannot, on the same keys, copies and noise draws.

For each model x seed: the product's key (the default, antipodal with its stored noise bias) at
``--snr`` (60 dB: the Wang bench's), secret ``sha256("noise2_s12", model, bits, seed)``, owner 0's
copy, ``--draws`` draws of Wang et al.'s uniform noise at ``--level`` (seeds 3000 + 100 seed +
draw). Each draw is read in the key's stored pose (noise leaves the copy in place). Columns
(-log10 p of owner 0, one candidate, no pose correction; medians over the draws):

* ``product``: :func:`meshmark.core.robust.reading.read_pose`, what the scan reads;
* ``oracle_bias``: the product's reading with the key's ``noise_bias`` replaced by the true mean
  shift of this copy's cells under this noise (the mean of the other draws' S - S_copy: leave
  one out), its multiple still fitted;
* ``oracle_cells``: a Gaussian LLR per cell with the true mean shift and the true per-cell
  variance (both leave one out): what a reader that knew each cell's noise exactly would get
  from the same statistic (the per-cell reading's ceiling on this statistic);
* ``scan``: the product's detect with ``--owners`` owners (n_candidates = owners), the owner's
  -log10 p after every correction; ``innocent``: the best of the other owners;
* ``correction``: -log10 of the factor a single-owner score of an ordinary reading pays
  (owners x (poses + 1) / SINGLE_SHARE); ``poses``: pose_count.

    python bench/robustness/noise2_s12_headroom.py --models blob rounded_box --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def job(model: str, seed: int, n_bits: int, level: float, draws: int, snr: float,
        n_owners: int) -> list[dict]:  # fmt: skip
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import c_order, own, sample_area
    from meshmark.core.robust.cells import reader_of, statistics
    from meshmark.core.robust.collusion import SINGLE_SHARE
    from meshmark.core.robust.key import read_key, stored_pose
    from meshmark.core.robust.poses import pose_count
    from meshmark.core.robust.reading import read_pose
    from meshmark.core.statistics import SoftBits, score
    from meshmark.testing import attacks

    mesh = load(model)
    analysis = api.analyze(mesh)
    secret = hashlib.sha256(f"noise2_s12 {model} {n_bits} {seed}".encode()).digest()
    key = read_key(api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr))
    owners = {f"owner-{i}": owner_codeword(key.secret, f"owner-{i}", n_bits)
              for i in range(n_owners)}  # fmt: skip
    code = owners["owner-0"]
    marked = mesh.with_vertices(api.embed(analysis, key, code, target_snr_db=snr).vertices)
    reader = reader_of(key)
    faces = c_order(mesh.faces)
    pose = stored_pose(key)
    params = key.params
    step = float(params["qim_step"])
    t0, t1 = informed.hypotheses(reader.offsets, reader.dither, step,
                                 float(params.get("compensation", 1.0)),
                                 informed.modulation_of(params))  # fmt: skip
    mid, half = 0.5 * (t0 + t1), 0.5 * (t1 - t0)
    reference = float(params["reference_cell_area"])

    def coords(m):
        return np.ascontiguousarray(pose.coordinates(m.vertices))

    def stats(u):
        return statistics(u, faces, sample_area(u, faces), reader.cells)

    S1 = stats(coords(marked))[1]
    suspects = [attacks.add_noise(marked, level, seed=3000 + 100 * seed + d) for d in range(draws)]
    us = [coords(s) for s in suspects]
    reads = [stats(u) for u in us]
    E = np.array([S - S1 for _, S in reads])
    rows = []
    for d, (u, (W, S)) in enumerate(zip(us, reads, strict=True)):
        others = np.delete(E, d, axis=0)
        bias = others.mean(axis=0)
        var = others.var(axis=0, ddof=1)
        usable = reference * float(params["min_cell_weight"]) <= W
        got = {}
        soft = read_pose(u, faces, key, reader)
        got["product"] = -score(soft, code, 1).log10_false_alarm
        got["acc_product"] = float(np.mean((soft.z > 0) == code))
        ob = AssetKey(key.secret, key.profile, key.n_bits,
                      {**params, **informed.bias_param(bias)})  # fmt: skip
        soft_b = read_pose(u, faces, ob, reader_of(ob))
        got["oracle_bias"] = -score(soft_b, code, 1).log10_false_alarm
        llr = np.where(usable & (var > 0), 2.0 * (S - mid - bias) * half / np.where(var > 0, var,
                       1.0), 0.0)  # fmt: skip
        z = 0.5 * np.bincount(reader.table_bits, llr, n_bits)
        sb = SoftBits(z, np.zeros(n_bits, bool), np.ones(n_bits, np.int64))
        got["oracle_cells"] = -score(sb, code, 1).log10_false_alarm
        got["acc_oracle_cells"] = float(np.mean((z > 0) == code))
        a2 = own(api.analyze(suspects[d]))
        det = api.detect(a2, key, owners, len(owners))
        got["scan"] = -det["owner-0"].log10_false_alarm
        got["innocent"] = max(-det[o].log10_false_alarm for o in owners if o != "owner-0")
        poses = pose_count(a2)
        got["poses"] = poses
        got["correction"] = float(np.log10(n_owners * (poses + 1) / SINGLE_SHARE))
        rows.append({"model": model, "seed": seed, "draw": d, **got})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["blob", "rounded_box"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--bits", type=int, default=64)
    ap.add_argument("--level", type=float, default=0.02)
    ap.add_argument("--draws", type=int, default=5)
    ap.add_argument("--snr", type=float, default=60.0)
    ap.add_argument("--owners", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    machine, start = common.machine(), time.perf_counter()
    rows = []
    for model in args.models:
        for seed in args.seeds:
            rows += job(model, seed, args.bits, args.level, args.draws, args.snr, args.owners)
            print(model, seed, "done", flush=True)
    keys = ["product", "oracle_bias", "oracle_cells", "acc_product", "acc_oracle_cells", "scan",
            "innocent", "correction", "poses"]  # fmt: skip
    wall = time.perf_counter() - start
    print(f"\n- command: `{common.command_line()}`\n- date: {common.now()}; revision "
          f"{common.git_revision()}\n- machine: {machine}; wall {wall:.0f} s\n")
    print("| model | seed | " + " | ".join(keys) + " |")
    print("|---|---:|" + "---:|" * len(keys))
    for model in args.models:
        for seed in args.seeds:
            rs = [r for r in rows if r["model"] == model and r["seed"] == seed]
            print(f"| {model} | {seed} | " + " | ".join(
                f"{np.median([r[k] for r in rs]):.2f}" for k in keys) + " |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
