"""Why antipodal keys read 90 % simplification lower than QIM keys on dragon (issue 10): per
cell, what the simplification does to the mark, read in the key's stored pose (no pose search).

For each shape x seed, one secret and one owner codeword; a QIM key and an antipodal key of it
at the same SNR; each copy simplified by 90 % (and the unmarked original too). In the stored
pose, per usable cell: ``D_emb = S_marked - S0`` (what the embedder moved), ``D_att =
S_attacked - S0``, ``h = S_unmarked_attacked - S0`` (the host's own shift under the attack).
Fits ``D_att = h + g * D_emb + e``: the mark's gain ``g`` through the attack and the residual
``e``; both in units of the half-distance between the cell's two hypotheses. ``d' = g / std(e)``
is the per-cell deflection the reader can at best use. Also: the reader's own figures
(informed.cell_llr's sigma^2, whether the bias fit was kept, the cells' sign accuracy) and the
owner's -log10 P_fa read in the stored pose (``in_original_frame``) and as api.detect reads it.

    MESHMARK_MODELS=/work/shared/models python bench/paper/antipodal_simplify.py \\
        --shapes dragon blob4 rough --seeds 0 1 2 --bits 256 --json /tmp/x.json
    ... --shapes dragon --seeds 0 1 2 3 4 5 --secrets noise2   # noise2.py's six dragon keys

Shapes: the shared models by name; ``blob4``: testing.shapes.blob(subdivisions=4) (2,562
vertices: 90 % leaves ~1 vertex per cell); ``rough``: blob(5) with 400 keyed small bumps (a
generated shape with dragon-like detail at ~10k vertices).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SNR = {"dragon": 58.42, "horse": 57.06, "bunny": 61.39}  # Table 2 at 256 bits
GENERATED_SNR = 60.0


def rough_blob(seed: int = 11):
    from meshmark.core.mesh import Mesh
    from meshmark.testing import shapes

    base = shapes.blob(5)
    V = base.vertices.copy()
    n = V / np.linalg.norm(V, axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    radius = np.ones(len(V))
    for _ in range(400):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        radius += rng.uniform(-0.04, 0.06) * np.exp(-np.sum((n - c) ** 2, axis=1) / 0.08**2)
    return Mesh.from_arrays(V * radius[:, None], base.faces)


def load(name: str):
    from meshmark.testing import shapes

    if name == "blob4":
        return shapes.blob(4)
    if name == "blob":
        return shapes.blob(5)
    if name == "rough":
        return rough_blob()
    return common.load_mesh(name)


def stored_pose_stats(mesh, key):
    """(W, S) of ``mesh`` in the key's stored pose, on the samples the reader would use."""
    from meshmark.core import api
    from meshmark.core.robust.analysis import c_order, own, sample_area
    from meshmark.core.robust.cells import reader_of, statistics
    from meshmark.core.robust.key import read_key
    from meshmark.core.robust.poses import original_frame_hypothesis, samples

    key = read_key(key)
    a = own(api.analyze(mesh))
    reader = reader_of(key)
    _, u, area, _ = next(iter(original_frame_hypothesis(a, key)))
    u, faces, area = samples(a, key, u, c_order(a.mesh.faces), area)
    u = np.ascontiguousarray(u)
    if area is None:
        area = sample_area(u, faces)
    W, S = statistics(u, faces, area, reader.cells)
    stored_pose_stats.last = (u, faces)  # for the trend of the last call's mesh
    return (W, S), reader


def one(name: str, seed: int, n_bits: int, modulation: str, secrets: str = "own") -> dict:
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust import informed, reading
    from meshmark.testing import attacks

    mesh = load(name)
    snr = SNR.get(name, GENERATED_SNR)
    analysis = api.analyze(mesh)
    label = "noise2" if secrets == "noise2" else "antipodal_simplify"  # noise2.py's keys, or own
    secret = hashlib.sha256(f"{label} {name} {n_bits} {seed}".encode()).digest()
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr,
                         params={"modulation": modulation})  # fmt: skip
    owners = {f"owner-{i}": owner_codeword(key.secret, f"owner-{i}", n_bits) for i in range(10)}
    bits = owners["owner-0"]
    marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
    suspect = attacks.simplify(marked, 0.9)
    unmarked_att = attacks.simplify(mesh, 0.9)
    p = key.params
    step = float(p["qim_step"])
    (W_m, S_m), reader = stored_pose_stats(marked, key)
    (W_a, S_a), _ = stored_pose_stats(suspect, key)
    from meshmark.core.robust.reading import smoothing_trend

    trend = smoothing_trend(*stored_pose_stats.last, reader.cells, S_a)
    (W_h, S_h), _ = stored_pose_stats(unmarked_att, key)
    S0 = reader.offsets
    t0, t1 = informed.hypotheses(S0, reader.dither, step, float(p.get("compensation", 1.0)),
                                 informed.modulation_of(p))  # fmt: skip
    cell_bit = bits[reader.table_bits].astype(bool)
    half = 0.5 * np.abs(t1 - t0)
    reference = float(p["reference_cell_area"])
    usable = reference * float(p["min_cell_weight"]) <= W_a
    usable_h = usable & (reference * float(p["min_cell_weight"]) <= W_h)
    # the mark's gain through the attack, with the host's own shift removed
    sel = usable_h
    D_emb = (S_m - S0)[sel] / half[sel]
    D_att = (S_a - S0)[sel] / half[sel]
    h = (S_h - S0)[sel] / half[sel]
    y = D_att - h
    g = float(np.dot(D_emb, y) / np.dot(D_emb, D_emb))
    e = y - g * D_emb
    mad = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    # how much of the noise the reader sees (host shift + residual) a multiple of the suspect's
    # smoothing trend, or of the key's noise bias, would explain (R^2 of the best multiple)
    noise = y + h - g * D_emb + 0.0
    explained = {}
    extra = {"trend": trend}
    if informed.stored_bias(p) is not None:
        extra["bias"] = informed.stored_bias(p)
    for label, b in extra.items():
        bb = b[sel] / half[sel]
        c = float(np.dot(bb, noise) / max(float(np.dot(bb, bb)), 1e-300))
        explained[label] = 1.0 - float(np.var(noise - c * bb) / np.var(noise))
        explained[label + "_host"] = 1.0 - float(
            np.var(h - float(np.dot(bb, h) / max(float(np.dot(bb, bb)), 1e-300)) * bb) / np.var(h)
        )
    # the gain by the size of the move (absolute, in QIM steps): is a small move erased more?
    move = np.abs(S_m - S0)[sel] / step
    gains = {}
    for lo, hi in ((0.0, 0.1), (0.1, 0.2), (0.2, 0.3), (0.3, 1.0)):
        m = (move >= lo) & (move < hi)
        if m.sum() >= 20:
            fit = float(np.dot(D_emb[m], y[m]) / np.dot(D_emb[m], D_emb[m]))
            gains[f"{lo:.1f}-{hi:.1f}"] = (fit, int(m.sum()))
    # absolute figures, in QIM steps of this key and in units of the mean vertex-centroid radius
    scale = float(np.linalg.norm(mesh.vertices - mesh.vertices.mean(axis=0), axis=1).mean())
    # the reader's view: x relative to the midpoint, in units of half; sign towards the truth
    mid = 0.5 * (t0 + t1)
    towards = np.where(cell_bit, np.sign(t1 - t0), np.sign(t0 - t1))
    xr = ((S_a - mid) * towards / half)[usable]  # +1: on the true hypothesis, -1: on the other
    x_h = ((S_h - mid) * towards / half)[usable_h]  # the unmarked original's, attacked
    llr = informed.cell_llr(S_a, W_a, S0, reader.dither, p, usable)
    right = (llr * np.where(cell_bit, 1.0, -1.0))[usable]
    area = np.minimum(W_a[usable], reference) / reference
    x = (S_a - mid)[usable]
    hh = (0.5 * (t1 - t0))[usable]
    sigma2, _ = informed._fit(x, hh, area, (informed.SIGMA_FLOOR * step) ** 2)
    bias = informed.stored_bias(p)
    bias_kept = None
    if bias is not None:
        alpha, _, ll_b = informed._fit_trend(x, hh, area, (informed.SIGMA_FLOOR * step) ** 2,
                                             bias[usable])  # fmt: skip
        bias_kept = {"alpha": alpha}
    det = reading.detect(api.analyze(suspect), key, owners, len(owners), in_original_frame=True)
    det_pose = api.detect(api.analyze(suspect), key, owners, len(owners))
    innocents = [o for o in owners if o != "owner-0"]
    return {
        "shape": name, "seed": seed, "bits": n_bits, "modulation": modulation,
        "vertices": mesh.n_vertices, "suspect_vertices": suspect.n_vertices,
        "step": step, "cells": int(len(S0)), "usable": int(usable.sum()),
        "samples_weight_median": float(np.median(W_a[usable] / reference)),
        "gain": g, "gain_by_move": gains, "explained": explained,
        "half_abs": float(np.median(half[sel])) / scale,
        "mark_abs": g * float(np.median(half[sel])) / scale,
        "resid_abs": float(np.std(e * half[sel])) / scale,
        "resid_std": float(np.std(e)), "resid_mad": mad,
        "host_shift_std": float(np.std(h)), "dprime": g / float(np.std(e)),
        "dprime_mad": g / mad,
        "x_true_median": float(np.median(xr)), "x_unmarked_median": float(np.median(x_h)),
        "cells_right": float(np.mean(right > 0)), "cells_wrong": float(np.mean(right < 0)),
        "llr_right_sum": float(np.sum(right)),
        "sigma_over_half": float(np.sqrt(sigma2) / (0.5 * (0.5 * step))),
        "bias_alpha": None if bias_kept is None else bias_kept["alpha"],
        "owner_stored_pose": -det["owner-0"].log10_false_alarm,
        "innocent_stored_pose": max(-det[o].log10_false_alarm for o in innocents),
        "owner": -det_pose["owner-0"].log10_false_alarm,
        "innocent": max(-det_pose[o].log10_false_alarm for o in innocents),
        "accuracy": det_pose["owner-0"].bit_accuracy,
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--shapes", nargs="+", default=["dragon"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--bits", type=int, default=256)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--secrets",
        default="own",
        choices=("own", "noise2"),
        help="noise2: bench/robustness/noise2.py's secrets (its seeds' keys)",
    )
    args = ap.parse_args(argv)
    rows = []
    cols = ["gain", "resid_std", "resid_mad", "host_shift_std", "dprime", "dprime_mad",
            "x_true_median", "cells_right", "cells_wrong", "sigma_over_half",
            "owner_stored_pose", "owner", "innocent"]  # fmt: skip
    print("shape seed mod " + " ".join(cols), flush=True)
    for name in args.shapes:
        for seed in args.seeds:
            for mod in ("qim", "antipodal"):
                r = one(name, seed, args.bits, mod, args.secrets)
                rows.append(r)
                print(name, seed, mod[:4], " ".join(f"{r[c]:.3f}" for c in cols),
                      r["gain_by_move"], r["explained"], f"mark_abs {r['mark_abs']:.2e} resid_abs "
                      f"{r['resid_abs']:.2e}", flush=True)  # fmt: skip
                if args.json:
                    Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
