"""The owner's evidence after noise when the antipodal key's noise bias is measured over fewer
antithetic pairs: one antipodal key and copy per model x payload x seed, each attacked suspect
read by that key with its ``noise_bias`` field re-measured over ``--pairs`` pairs (the same
copy, attack draws and everything else: only the bias estimate differs), and without the field;
beside it a QIM key's copy under the same attacks (noise2.py's secrets, owners, attacks and
SNR targets; no MSDM).

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/bias_pairs_read.py \\
        --models bunny556k --bits 64 --seeds 2 --pairs 1 2 4 16
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
import bias_precision  # noqa: E402  (its load knows bench/speed's 556k bunny)
import noise2  # noqa: E402
import numpy as np  # noqa: E402

ATTACKS = ["none", "noise 1 %", "noise 2 %", "crop 30 % + noise 1 %", "unmarked"]


def job(model: str, n_bits: int, seed: int, pairs: tuple[int, ...], n_owners: int = 10) -> list:
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import informed
    from meshmark.core.robust.embedding import embedding_plan, stored_pose

    mesh = bias_precision.load(model)
    analysis = api.analyze(mesh)
    snr = noise2.target_snr(model, n_bits, 60.0, False)
    secret = hashlib.sha256(f"noise2 {model} {n_bits} {seed}".encode()).digest()
    owners = {f"owner-{i}": owner_codeword(secret, f"owner-{i}", n_bits) for i in range(n_owners)}
    rows = []
    for modulation in ("qim", "antipodal"):
        t = time.process_time()
        key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr,
                             params={"modulation": modulation})  # fmt: skip
        key_s = time.process_time() - t
        keys = {modulation: key}
        if modulation == "antipodal":
            plan = embedding_plan(analysis, key)
            base = {k: v for k, v in key.params.items() if k != informed.BIAS_FIELD}
            keys["antipodal_nobias"] = AssetKey(key.secret, key.profile, key.n_bits, base)
            for p in pairs:
                bias = informed.noise_bias(analysis.mesh.vertices, plan.faces, stored_pose(key),
                                           plan.cells, plan.S0, pairs=p)  # fmt: skip
                keys[f"antipodal_{p}"] = AssetKey(
                    key.secret, key.profile, key.n_bits, {**base, **informed.bias_param(bias)})
        marked = mesh.with_vertices(api.embed(analysis, key, owners["owner-0"],
                                              target_snr_db=snr).vertices)  # fmt: skip
        out = {v: {"model": model, "bits": n_bits, "seed": seed, "variant": v, "key_s": key_s,
                   "vertices": len(mesh.vertices), "attacks": {}} for v in keys}  # fmt: skip
        for name in ATTACKS:
            suspect = api.analyze(noise2.attacked(name, marked, mesh, seed))
            for v, k in keys.items():
                det = api.detect(suspect, k, owners, len(owners))
                owner = -det["owner-0"].log10_false_alarm if name != "unmarked" else None
                innocent = max(-det[o].log10_false_alarm for o in owners
                               if o != "owner-0" or name == "unmarked")  # fmt: skip
                out[v]["attacks"][name] = {"owner": owner, "innocent": innocent}
        rows += list(out.values())
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["bunny556k"])
    ap.add_argument("--bits", nargs="+", type=int, default=[64])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--pairs", nargs="+", type=int, default=[1, 2, 4, 16])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    jobs = [(m, b, s, tuple(args.pairs)) for m in args.models for b in args.bits
            for s in range(args.seeds)]  # fmt: skip
    with ProcessPoolExecutor(args.workers) as pool:
        rows = [r for rs in pool.map(job, *zip(*jobs, strict=True)) for r in rs]
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    print("| model | bits | attack | " + " | ".join(variants) + " |")
    print("|---|---:|---|" + "---|" * len(variants))
    for m in args.models:
        for b in args.bits:
            for name in ATTACKS[1:-1]:
                cells = []
                for v in variants:
                    got = [r["attacks"][name]["owner"] for r in rows
                           if r["model"] == m and r["bits"] == b and r["variant"] == v]  # fmt: skip
                    cells.append(f"{np.mean(got):.1f} / {min(got):.1f}")
                print(f"| {m} | {b} | {name} | " + " | ".join(cells) + " |")
    worst = max(r["attacks"][a]["innocent"] for r in rows for a in ATTACKS)
    print(f"most significant innocent: 10^-{worst:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
