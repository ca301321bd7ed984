"""Where the informed reading loses against the bound under uniform noise: one figure per
stage, on the same key, copy and noise draws.

For each model x payload: a key at ``--snr`` (default 60 dB) as the product makes it, owner 0's
copy, ``--draws`` noise draws per level (Wang et al.'s uniform noise, seeds 2009 + draw), every
cell read in the true pose (the key's stored pose: noise leaves the copy in place). Columns:

* ``bound_sigmas``: sqrt(E) / sigma_n, E the copy's squared displacement, sigma_n^2 the noise's
  per-coordinate variance: the whole codeword's deflection the uncoded bound of
  bench/paper/BOUND.md allows (the bound is invariant under the canonical frame's affine map);
* ``cells_sigmas``: sqrt(sum_c half_c^2 / var_c), the deflection any per-cell reading of the
  key's statistic can reach, var_c each cell's mean squared noise over the draws (the mean
  shift included; 1 / var corrected for the draws' degrees of freedom); ``acc_ideal`` its
  per-bit accuracy Phi(cells_sigmas / sqrt(bits));
* where bound -> cells goes: ``qim_share`` (the two hypotheses' distance against the mark's
  move: informed QIM spends move^2 for half^2), ``capture`` (the cells' first-order deflection
  of the mark's move against the bound's: energy the statistic does not see), ``excess`` (a
  cell's measured noise against its first-order value), ``bias_share`` (the share of the cells'
  squared noise that is their mean shift over draws: the statistic's non-linearity);
* per-cell LLR variants, each summed per bit and scored exactly (-log10 p, one candidate, true
  pose) with its bit accuracy ``acc_*``: ``oracle`` (Gaussian LLR with the true spread,
  area-scaled), ``debiased`` (the same less the mean shift measured on the other draws),
  ``fit`` (the suspect's own fitted spread, no mixture), ``vertex`` (spread from the cells'
  first-order response to i.i.d. vertex noise, oracle scale), ``vertex_loo``/``vertex_self``
  (that, less the mean shift of the other draws / of antithetic self-noise on the suspect);
* ``product``: :func:`meshmark.core.robust.reading.read_pose` in the true pose; ``found``: the
  best pose the scan's hypotheses read; ``scan``/``wrong``: the product's detect (21
  candidates, Bonferroni over the pose count) for the owner / the best of 20 wrong owners;
  ``fit_over_true``: the fitted spread against the true one; ``noise_over_half``: the cells'
  noise against half the hypotheses' distance.

Medians over the draws. ``--displacement``: the keys' layout of the mark's displacement
(:mod:`meshmark.core.robust.layout`; bench/robustness/ENERGY_LAYOUT.md); ``--modulation``: QIM
or antipodal (:mod:`meshmark.core.robust.informed`; bench/robustness/NOISE2.md).

    python bench/robustness/noise_gap.py --models blob rounded_box horse dragon --draws 8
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

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


PAIRS = 4  # antithetic self-noise pairs


def noise_profile(u, faces, cells) -> np.ndarray:
    """(c,) each cell's offset variance per unit of i.i.d. isotropic vertex variance, to first
    order (windows and areas held fixed)."""
    from meshmark.core import kernels
    from meshmark.core.lattice import sample_points
    from meshmark.core.robust.analysis import sample_area

    pts = sample_points(u, faces)
    cell, window = kernels.vertex_cells(pts, cells.M, cells.offset, cells.index)
    g = np.repeat(sample_area(u, faces), 3) * window
    keep = cell >= 0
    corner = faces.reshape(-1)  # sample 3f+k sits nearest corner faces[f, k]
    others = np.stack([np.roll(faces, -1, axis=1).reshape(-1), np.roll(faces, -2, axis=1)
                       .reshape(-1)])  # fmt: skip
    n = len(u)
    keys = [cell[keep] * n + corner[keep]]
    vals = [g[keep] * (2.0 / 3.0)]
    for o in others:
        keys.append(cell[keep] * n + o[keep])
        vals.append(g[keep] / 6.0)
    k = np.concatenate(keys)
    uniq, inv = np.unique(k, return_inverse=True)
    h = np.bincount(inv, np.concatenate(vals))
    c = len(cells.centres)
    num = np.bincount(uniq // n, h**2, c)
    G = np.bincount(cell[keep], g[keep], c)
    return np.where(G > 0, num / np.where(G > 0, G, 1.0) ** 2, 0.0)


def job(model: str, n_bits: int, levels: list[float], draws: int, snr: float,
        displacement: str = "window", modulation: str = "qim") -> list[dict]:  # fmt: skip
    from scipy.stats import norm

    from meshmark.core import api as scheme
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import c_order, own, sample_area
    from meshmark.core.robust.cells import reader_of, statistics
    from meshmark.core.robust.key import read_key, stored_pose
    from meshmark.core.robust.reading import extract_all, read_pose
    from meshmark.core.statistics import SoftBits, score
    from meshmark.testing import attacks

    mesh = load(model)
    analysis = scheme.analyze(mesh)
    secret = hashlib.sha256(f"meshmark noise_gap {model} {n_bits}".encode()).digest()
    key = read_key(scheme.create_key(analysis, n_bits, secret=secret, target_snr_db=snr,
                                     params={"displacement": displacement,
                                             "modulation": modulation}))  # fmt: skip
    code = owner_codeword(key.secret, "owner-0", n_bits)
    wrong = {f"w{i}": owner_codeword(key.secret, f"w{i}", n_bits) for i in range(20)}
    marked = mesh.with_vertices(scheme.embed(analysis, key, code, target_snr_db=snr).vertices)
    energy = float(np.sum((marked.vertices - mesh.vertices) ** 2))
    reader = reader_of(key)
    faces = c_order(mesh.faces)
    pose = stored_pose(key)
    params = key.params
    step = float(params["qim_step"])
    t0, t1 = informed.hypotheses(reader.offsets, reader.dither, step, float(params["compensation"]),
                                 informed.modulation_of(params))  # fmt: skip
    mid, half = 0.5 * (t0 + t1), 0.5 * (t1 - t0)
    reference = float(params["reference_cell_area"])

    def read(m):
        u = np.ascontiguousarray(pose.coordinates(m.vertices))
        W, S = statistics(u, faces, sample_area(u, faces), reader.cells)
        return u, W, S

    _, W1, S1 = read(marked)
    usable = reference * float(params["min_cell_weight"]) <= W1
    rows = []
    for level in levels:
        amplitude = level * np.linalg.norm(
            marked.vertices - marked.vertices.mean(axis=0), axis=1).mean()
        sigma_n2 = amplitude**2 / 3.0
        suspects = [attacks.add_noise(marked, level, seed=2009 + d) for d in range(draws)]
        reads = [read(s) for s in suspects]
        E = np.array([S - S1 for _, _, S in reads])  # (draws, c) the noise in each cell
        use = usable & np.all([reference * float(params["min_cell_weight"]) <= W
                               for _, W, _ in reads], axis=0)  # fmt: skip
        var_c = E.var(axis=0, ddof=1)
        bias_c = E.mean(axis=0)
        # the mean shift's share of the cells' squared noise (its square unbiased: minus var / n)
        bias2 = np.maximum(bias_c**2 - var_c / draws, 0.0)
        bias_share = float(np.sum(bias2[use]) / np.sum((var_c + bias2)[use]))
        # 1 / var_c from draws - 1 degrees of freedom overstates the precision by (n-1)/(n-3)
        unbias = (draws - 3) / (draws - 1)
        cells_ideal = float(np.sqrt(unbias * np.sum(half[use] ** 2 / (var_c[use] + bias2[use]))))
        # the spread an area model predicts: var_c * W_c / reference, pooled
        area = np.minimum(W1, reference) / reference
        pooled = float(np.median((var_c * area)[use]))
        for d, (u, W, S) in enumerate(reads):
            x = S - mid
            var_model = pooled / area  # the true spread, area-scaled (oracle sigma)
            loo = (E.sum(axis=0) - E[d]) / max(draws - 1, 1)  # the bias, from the other draws
            llr_oracle = np.where(use, 2.0 * x * half / var_model, 0.0)
            llr_debiased = np.where(use, 2.0 * (x - loo) * half / var_model, 0.0)
            u_ok = reference * float(params["min_cell_weight"]) <= W
            sigma2_fit, _ = informed._fit(x[u_ok], half[u_ok], np.minimum(W[u_ok], reference)
                                          / reference, (informed.SIGMA_FLOOR * step) ** 2)
            llr_fit = np.where(u_ok, 2.0 * x * half * np.minimum(W, reference) / reference
                               / sigma2_fit, 0.0)  # fmt: skip
            soft = read_pose(u, faces, key, reader)
            r = noise_profile(u, faces, reader.cells)  # var_c / sigma_v^2 to first order
            ok = use & (r > 0)
            scale_v = float(np.median(var_c[ok] / r[ok]))  # oracle sigma_v^2
            var_v = np.where(ok, scale_v * r, np.inf)
            llr_vertex = np.where(ok, 2.0 * x * half / var_v, 0.0)
            # antithetic self-noise at the attack's spread: the bias, free of its linear noise
            rng = np.random.default_rng(7)
            shift = np.zeros(len(S))
            for _ in range(PAIRS):
                xi = rng.standard_normal(u.shape) * np.sqrt(sigma_n2)
                for sgn in (1.0, -1.0):
                    uu = np.ascontiguousarray(u + sgn * xi)
                    shift += statistics(uu, faces, sample_area(uu, faces), reader.cells)[1] - S
            shift /= 2 * PAIRS
            llr_self = np.where(ok, 2.0 * (x - shift) * half / var_v, 0.0)
            llr_vloo = np.where(ok, 2.0 * (x - loo) * half / var_v, 0.0)
            variants = {"oracle": llr_oracle, "debiased": llr_debiased, "fit": llr_fit,
                        "vertex": llr_vertex, "vertex_loo": llr_vloo, "vertex_self": llr_self}
            got = {}
            for name, llr in variants.items():
                z = 0.5 * np.bincount(reader.table_bits, llr, n_bits)
                sb = SoftBits(z, np.zeros(n_bits, bool), np.ones(n_bits, np.int64))
                got[name] = -score(sb, code, 1).log10_false_alarm
                got["acc_" + name] = float(np.mean((z > 0) == code))
            a2 = scheme.analyze(suspects[d])
            found = extract_all(own(a2), key)
            best_found = max((-score(s, code, 1).log10_false_alarm for _, s in found), default=0.0)
            cands = {"owner-0": code, **wrong}
            det = scheme.detect(a2, key, cands, len(cands))
            # where the bound's deflection goes: QIM (the mark's move against the two hypotheses'
            # distance), the statistic's capture of the copy's energy, the spread beyond the
            # first-order model
            # canonical coordinates are an affine map of the world's: world noise of variance
            # sigma_n^2 reaches cell c's normal with variance sigma_n^2 |A n_c|^2 r_c
            A = pose.coordinates(np.eye(3)) - pose.coordinates(np.zeros((1, 3)))
            gain2 = np.sum((reader.cells.normals @ A.T) ** 2, axis=1)[ok]
            move = (S1 - reader.offsets)[ok]
            qim_share = float(np.sum(half[ok] ** 2 / r[ok] / gain2)
                              / np.sum(move**2 / r[ok] / gain2))  # fmt: skip
            capture = float(np.sum(move**2 / r[ok] / gain2) / energy)
            excess = float(np.median(var_c[ok] / (sigma_n2 * r[ok] * gain2)))
            rows.append({
                "qim_share": qim_share, "capture": capture, "excess": excess,
                "model": model, "bits": n_bits, "level": level, "draw": d,
                "bound_sigmas": float(np.sqrt(energy / sigma_n2)),
                "cells_sigmas": cells_ideal,
                "acc_ideal": float(norm.cdf(cells_ideal / np.sqrt(n_bits))),
                **got,
                "product": -score(soft, code, 1).log10_false_alarm,
                "acc_product": float(np.mean((soft.z > 0) == code)),
                "found": best_found,
                "scan": -det["owner-0"].log10_false_alarm,
                "wrong": max(-det[w].log10_false_alarm for w in wrong),
                "bias_share": bias_share,
                "fit_over_true": float(np.sqrt(sigma2_fit / pooled)),
                "noise_over_half": float(np.sqrt(pooled) / np.median(np.abs(half[use]))),
            })
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["blob", "rounded_box"])
    parser.add_argument("--bits", nargs="+", type=int, default=[64])
    parser.add_argument("--levels", nargs="+", type=float, default=[0.01, 0.02])
    parser.add_argument("--draws", type=int, default=8)
    parser.add_argument("--snr", type=float, default=60.0)
    parser.add_argument("--displacement", default="window",
                        help="the keys' displacement layout (meshmark.core.robust.layout)")
    parser.add_argument("--modulation", default="qim",
                        help="the keys' modulation (qim, antipodal: core/robust/informed.py)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    import json

    machine, start = common.machine(), time.perf_counter()
    rows = []
    for model in args.models:
        for bits in args.bits:
            rows += job(model, bits, args.levels, args.draws, args.snr, args.displacement,
                        args.modulation)
    keys = ["bound_sigmas", "cells_sigmas", "acc_ideal", "acc_oracle", "acc_debiased",
            "acc_fit", "acc_vertex", "acc_vertex_self", "acc_product", "oracle", "debiased",
            "fit", "vertex", "vertex_loo", "vertex_self", "product", "found", "scan",
            "wrong", "qim_share", "capture", "excess", "bias_share", "fit_over_true",
            "noise_over_half"]  # fmt: skip
    lines = [
        "# Where the informed reading loses against the bound under noise (`noise_gap.py`)",
        "",
        f"- command: `{common.command_line()}` (with `MESHMARK_MODELS=/work/shared/models`)",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {machine}; wall {time.perf_counter() - start:.0f} s",
        "- what: this script's docstring (medians over the draws)",
        "",
        "| model | bits | noise | " + " | ".join(keys) + " |",
        "|---|---:|---:|" + "---:|" * len(keys),
    ]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["model"], r["bits"], r["level"]), []).append(r)
    for (model, bits, level), rs in groups.items():
        cells = [f"{np.median([r[k] for r in rs]):.2f}" for k in keys]
        lines.append(f"| {model} | {bits} | {100 * level:g} % | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
