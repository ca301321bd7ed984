"""How much a cheaper noise-bias estimate costs the reader, measured on the original.

For an antipodal key of each model: ``--draws`` single-pair bias estimates
(``informed.noise_bias(..., pairs=1)``, independent seeds) give each cell's estimator variance
for one pair, ``var1`` (P pairs: ``var1 / P``; the pairs are independent); ``--attacks`` draws of
uniform noise at ``--level`` (``testing.attacks.add_noise``, the benchmarks' attack) on the
original give each cell's spread under the attack, ``var_att`` (over the draws), and its mean
shift ``m``; ``alpha`` is the least-squares multiple of the estimate in ``m`` (the reader fits the
same kind of multiple). ``R(P) = alpha^2 var1 / P / var_att`` is the variance a P-pair estimate
adds to the cells the reader sees, as a share of what the attack itself leaves (median over the
key's usable cells; the share of a decade of evidence it costs is about the same). Also the
share of the mean shift the 8-draw estimate explains (``explained``, limited by the attack
draws' own noise).

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/bias_precision.py \\
        --models blob bunny --bits 64
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent.parent / "speed"))
sys.path.insert(0, str(HERE.parent.parent / "paper"))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402


def load(model: str):
    if model == "bunny556k":  # bench/speed's 556k bunny (bench/paper's run.py is another)
        import importlib.util

        from meshmark.plugins.cleaning import weld_and_clean

        spec = importlib.util.spec_from_file_location("speed_run", HERE.parent.parent / "speed"
                                                      / "run.py")  # fmt: skip
        run = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(run)
        V, F, _ = run.make_mesh(556_000)
        return weld_and_clean(V, np.ascontiguousarray(F)).mesh
    import noise2

    return noise2.load(model)


def measure(model: str, n_bits: int, draws: int, n_attacks: int, level: float) -> dict:
    from meshmark.core import api
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import sample_area
    from meshmark.core.robust.cells import statistics
    from meshmark.core.robust.embedding import embedding_plan, stored_pose
    from meshmark.testing import attacks

    mesh = load(model)
    analysis = api.analyze(mesh)
    secret = hashlib.sha256(f"bias-precision {model} {n_bits}".encode()).digest()
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=60.0,
                         params={"modulation": "antipodal"})  # fmt: skip
    plan = embedding_plan(analysis, key)
    pose = stored_pose(key)
    V = analysis.mesh.vertices
    W0 = statistics(plan.u0, plan.faces, plan.area, plan.cells)[0]
    usable = float(key.params["reference_cell_area"]) * float(key.params["min_cell_weight"]) <= W0
    t = time.process_time()
    ones = np.array([informed.noise_bias(V, plan.faces, pose, plan.cells, plan.S0, pairs=1,
                                         seed=7000 + j) for j in range(draws)])  # fmt: skip
    pair_s = (time.process_time() - t) / draws
    shifts = []
    for k in range(n_attacks):
        u = np.ascontiguousarray(pose.coordinates(attacks.add_noise(mesh, level, seed=500 + k)
                                                  .vertices))  # fmt: skip
        shifts.append(statistics(u, plan.faces, sample_area(u, plan.faces), plan.cells)[1]
                      - plan.S0)  # fmt: skip
    shifts = np.array(shifts)
    b = ones.mean(axis=0)
    m = shifts.mean(axis=0)
    ok = usable & (shifts.std(axis=0) > 0)
    alpha = float(np.sum(m[ok] * b[ok]) / np.sum(b[ok] ** 2))
    var1 = ones.var(axis=0, ddof=1)[ok]
    var_att = shifts.var(axis=0, ddof=1)[ok]
    ratio = alpha**2 * var1 / var_att
    resid = m[ok] - alpha * b[ok]
    return {
        "model": model, "bits": n_bits, "vertices": len(V), "cells": int(ok.sum()),
        "alpha": alpha, "pair_cpu_s": pair_s,
        "R1_median": float(np.median(ratio)), "R1_mean": float(np.mean(ratio)),
        "bias2_over_var_att": float(np.median(m[ok] ** 2 / var_att)),
        "explained": float(1 - np.sum(resid**2) / np.sum(m[ok] ** 2)),
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["blob", "bunny"])
    ap.add_argument("--bits", nargs="+", type=int, default=[64])
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--attacks", type=int, default=8)
    ap.add_argument("--level", type=float, default=0.02)
    args = ap.parse_args(argv)
    rows = []
    for model in args.models:
        for n_bits in args.bits:
            r = measure(model, n_bits, args.draws, args.attacks, args.level)
            rows.append(r)
            print(json.dumps(r), flush=True)
    print("| model | bits | vertices | cells | alpha | R(1) median / mean | R(16) | R(2) | "
          "bias^2 / var_att | explained | one pair CPU s |")
    print("|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['model']} | {r['bits']} | {r['vertices']} | {r['cells']} | {r['alpha']:.2f} "
              f"| {r['R1_median']:.3f} / {r['R1_mean']:.3f} | {r['R1_median'] / 16:.4f} "
              f"| {r['R1_median'] / 2:.3f} | {r['bias2_over_var_att']:.2f} "
              f"| {r['explained']:.2f} | {r['pair_cpu_s']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
