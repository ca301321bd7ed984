"""Diagnose the informed reading of a quantised copy: synchronisation or reading, and which cells.

For model x seed (scan.py's registration and attacks, same cache layout): reads the owner's copy
and its attacked copies in the key's stored pose (the in-place hypothesis: quantisation keeps the
world frame, so this is the exact pose; the scan's own verdict is printed beside it), and per
table cell compares the attacked copy's offset S with the marked copy's and the key's S0:

- ``keep``: the regression slope of the attack's offset move on the mark's (S - S0 on
  S_marked - S0): 1 = the mark survived, 0 = erased;
- cells split by how the attacked suspect's samples in the cell sit on the quantisation grid
  (from the suspect alone): ``planes`` = the number of distinct grid values, along the world axis
  nearest the cell's normal, of the cell's sample vertices (1: the whole patch snapped to one
  plane);
- the owner's -log10 p read as the product reads (``informed.soft_bits``, no trend), and with
  reading variants (see ``VARIANTS``), each one a function of the suspect and the key alone
  except the ``oracle`` ones, which say what the information allows.

    python bench/robustness/q7_diag.py --model rounded_box --seeds 0,1 --cache /tmp/wang11-cache
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402
import scan as S  # noqa: E402


def grid_steps(V: np.ndarray) -> np.ndarray | None:
    """(3,) the per-axis spacing of a coordinate grid the suspect's vertices sit on, or None:
    quantise()'s grid is lo + k * span / levels, so the distinct values' gaps are multiples of
    one step; the step is the smallest gap if every gap is a near-integer multiple of it."""
    out = []
    for a in range(3):
        vals = np.unique(V[:, a])
        gaps = np.diff(vals)
        if len(gaps) == 0:
            return None
        q = float(np.min(gaps))
        span = float(vals[-1] - vals[0])
        if q <= 1e-9 * span:
            return None
        ratio = gaps / q
        if np.max(np.abs(ratio - np.round(ratio))) > 1e-3 or span / q > 1 << 16:
            return None
        out.append(q)
    return np.array(out)


def quantisation_variance(V, verts, lay, g, q, n_cells, grouping="plane"):
    """(c,) the variance quantisation to the grid ``q`` (3,) adds to each cell's offset, from
    the suspect alone: the offset is the weighted mean of its samples, each rounded on every
    axis with a uniform error of variance q_a^2 / 12 seen through the cell's normal covector
    ``g`` (c, 3); samples in one group share one error (``plane``: the samples whose vertices
    sit on the same grid plane of that axis, as a flat patch snapped whole; ``vertex``: one
    vertex's samples only, independent errors), so var = sum_a g_a^2 q_a^2 / 12 *
    sum_groups (w_group / W)^2."""
    out = np.zeros(n_cells)
    total = np.bincount(lay.cell, lay.weight, n_cells)
    for a in range(3):
        if grouping == "plane":
            level = np.round((V[verts, a] - V[:, a].min()) / q[a]).astype(np.int64)
        else:
            level = verts.astype(np.int64)
        key = lay.cell.astype(np.int64) * (int(level.max()) + 1) + level
        uniq, inv = np.unique(key, return_inverse=True)
        wg = np.bincount(inv, lay.weight, len(uniq))
        cell_of = (uniq // (int(level.max()) + 1)).astype(np.int64)
        share = np.bincount(cell_of, wg**2, n_cells) / np.maximum(total, 1e-300) ** 2
        out += g[:, a] ** 2 * q[a] ** 2 / 12.0 * share
    return out


def cell_llr_q(S, W, S0, dither, params, usable, v, mode, single=None):
    """informed.cell_llr (no trend, no bias) with each cell's variance sigma^2 / area + v_c:
    ``add``: sigma^2 as the product fits it (the quantisation already in it: counted twice);
    ``refit``: sigma^2 re-fitted as the spread beyond v (the same EM as informed._fit)."""
    from meshmark.core.robust import informed as I

    step = float(params["qim_step"])
    t0, t1 = I.hypotheses(S0, dither, step, float(params.get("compensation", 1.0)),
                          I.modulation_of(params))
    x = (S - 0.5 * (t0 + t1))[usable]
    half = 0.5 * (t1 - t0)[usable]
    ref = float(params["reference_cell_area"])
    area = np.minimum(W[usable], ref) / ref
    vq = v[usable]
    floor = (I.SIGMA_FLOOR * step) ** 2
    sigma2, _ = I._fit(x, half, area, floor)
    if mode in ("refit", "uniform", "hybrid"):
        terms = I._terms(x, half)
        beyond = (terms[3] - half**2 - vq) * area
        nearer = ((np.abs(x) - np.abs(half)) ** 2 - vq) * area
        sigma2 = max(I.median(beyond) / 0.455, I.median(nearer) / 0.455, floor)
        for _ in range(I.SIGMA_ROUNDS):
            resp = I._responsibilities(x, half, sigma2 / area + vq, terms)[2]
            tot = max(float(np.sum(resp)), 1e-12)
            sigma2 = max(float(np.sum(resp * beyond)) / tot,
                         float(np.sum(resp * nearer)) / tot, floor)
    if mode == "uniform":  # refit's sigma^2; the quantisation as a uniform of variance v
        l0, l1, lo = _uniform_log_densities(x, half, sigma2 / area, vq)
    elif mode == "hybrid":  # uniform where one grid plane holds the cell, Gaussian elsewhere
        one = single[usable]
        g0, g1, go = I._log_densities(x, half, sigma2 / area + vq)
        u0, u1, uo = _uniform_log_densities(x, half, sigma2 / area, vq)
        l0, l1, lo = (np.where(one, a, b) for a, b in ((u0, g0), (u1, g1), (uo, go)))
    else:
        l0, l1, lo = I._log_densities(x, half, sigma2 / area + vq)
    out = np.zeros(len(S))
    out[usable] = np.clip(np.logaddexp(l1, lo) - np.logaddexp(l0, lo), -I.CELL_CLIP, I.CELL_CLIP)
    return out


def _log_diff_ndtr(a, b):
    """log(Phi(a) - Phi(b)) for a > b, computed on the tail that keeps precision."""
    from scipy.special import log_ndtr

    flip = (a + b) > 0  # both far right: Phi(-b) - Phi(-a)
    hi = np.where(flip, -b, a)
    lo = np.where(flip, -a, b)
    lh, ll = log_ndtr(hi), log_ndtr(lo)
    return lh + np.log1p(-np.exp(np.minimum(ll - lh, -1e-300)))


def _uniform_log_densities(x, half, var, v):
    """As informed._log_densities (same constant terms dropped consistently), with each
    hypothesis's Gaussian of variance ``var`` convolved with a uniform of variance ``v`` (width
    sqrt(12 v)): the density of a Gaussian reading rounded to a grid; the outlier component
    stays the product's (variance OUTLIER_WIDTH^2 (var + v))."""
    from meshmark.core.robust import informed as I

    s = np.sqrt(var)
    w = np.sqrt(12.0 * v)
    small = w < 1e-6 * s
    out = []
    for m in (-half, half):
        d = x - m
        a, b = (d + 0.5 * w) / s, (d - 0.5 * w) / s
        # Gaussian limit where the uniform is negligible; both as log density * sqrt(2 pi var)
        lu = _log_diff_ndtr(a, b) - np.log(np.maximum(w, 1e-300)) + 0.5 * np.log(2 * np.pi * var)
        lg = -0.5 * d**2 / var
        out.append(I._LOG_INLIER + np.where(small, lg, lu))
    vt = var + v
    lo = I._LOG_OUTLIER - 0.5 * x**2 / (I.OUTLIER_WIDTH**2 * vt) + 0.5 * np.log(var / vt)
    return out[0], out[1], lo


def score(llr: np.ndarray, ctx: dict, usable: np.ndarray, tries: int) -> str:
    """Owner-0's / the best other owner's -log10 p of per-cell LLRs (as informed.soft_bits
    sums them; scored as the product scores: owner_scores with its colluder hypotheses) and
    the bits right of those read."""
    from meshmark.core.robust import informed
    from meshmark.core.robust.collusion import DEFAULT_COLLUDERS, owner_scores
    from meshmark.core.statistics import SoftBits

    bits, n = ctx["reader"].table_bits, ctx["key"].n_bits
    z = informed.Z_SCALE * np.bincount(bits, llr, n)
    count = np.bincount(bits, usable.astype(float), n)
    soft = SoftBits(z=np.where(count > 0, z, 0.0), erased=count == 0,
                    carriers=count.astype(np.int64))
    owners = ctx["owners"]
    sc = owner_scores(soft, ctx["expected"], owners, tries, DEFAULT_COLLUDERS)
    o = -sc[owners.index(S.OWNERS[0])].log10_false_alarm + 0.0
    w = -min(x.log10_false_alarm for oo, x in zip(owners, sc, strict=True)
             if oo != S.OWNERS[0]) + 0.0
    right = int(np.sum(((z > 0) == ctx["truth"]) & (count > 0)))
    return f"{o:5.2f} / {w:4.2f} ({right}/{int(np.sum(count > 0))})"


def offsets(ctx: dict, path: Path):
    """(mesh, W, S, sample layout, faces) of the copy at ``path`` in the key's stored pose."""
    from meshmark.core.robust.analysis import c_order, sample_area
    from meshmark.core.robust.cells import recorded_statistics

    m = S.read_copy(path)
    u = np.ascontiguousarray(ctx["pose"].coordinates(m.vertices))
    faces = c_order(m.faces)
    W, St, lay = recorded_statistics(u, faces, sample_area(u, faces), ctx["reader"].cells)
    return m, W, St, lay, faces


def context(args, seed: int) -> dict:
    """The registration of ``seed`` (made if missing) and its key's reading data."""
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust.cells import reader_of
    from meshmark.core.robust.key import read_key, stored_pose
    from meshmark.core.signature import shape_signature
    from meshmark.pipeline.scan import _read_analysis_mesh

    root = Path(args.cache) / S.embed_hash() / f"{args.model}-{args.bits}-s{seed}"
    root.mkdir(parents=True, exist_ok=True)
    settings, repo, copies = S.register(root, args.model, args.bits, seed)
    marked = Path(copies[S.OWNERS[0]])
    aid = repo.shortlist(shape_signature(_read_analysis_mesh(marked, settings)), 5)[0]
    key = read_key(AssetKey.from_bytes(repo.open_key(repo.sealed_keys([aid])[aid])))
    owners = repo.owners_of_assets([aid])[aid]
    cw = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    return {"root": root, "settings": settings, "repo": repo, "copies": copies,
            "marked": marked, "key": key, "owners": owners,
            "expected": np.array([cw[o] for o in owners], bool),
            "truth": cw[S.OWNERS[0]].astype(bool), "reader": reader_of(key),
            "pose": stored_pose(key)}


def diagnose(ctx: dict, attack: str, seed: int, unmarked: bool) -> None:
    """Print one attacked copy's diagnosis (the module docstring)."""
    from meshmark.core import api
    from meshmark.core.robust import informed, poses
    from meshmark.core.robust.analysis import own
    from meshmark.pipeline.scan import _read_analysis_mesh, scan_file
    from meshmark.plugins.formats import write_ply_mesh

    key, reader, settings = ctx["key"], ctx["reader"], ctx["settings"]
    step = float(key.params["qim_step"])
    S0 = reader.offsets
    side = "unmarked" if unmarked else "marked"
    path = ctx["root"] / "suspects" / f"{side}-{S.slug(attack)}.ply"
    if not path.is_file():
        path.parent.mkdir(exist_ok=True)
        src = Path(ctx["copies"]["source"]) if unmarked else ctx["marked"]
        sus = S.attack_fn(attack, seed)(S.read_copy(src))
        write_ply_mesh(path, sus.vertices, sus.faces)
    res = scan_file(path, settings=settings, repo=ctx["repo"])
    best: dict[str, float] = {}  # each owner's best candidate (not its last)
    for c in res.candidates:
        best[c.owner_id] = min(best.get(c.owner_id, 0.0), c.score.log10_false_alarm)
    _, _, Sm, _, _ = offsets(ctx, ctx["marked"])
    mesh, W, Sq, lay, faces = offsets(ctx, path)
    an = own(api.analyze(_read_analysis_mesh(path, settings), profile=key.profile))
    tries = len(ctx["owners"]) * poses.pose_count(an)
    ref = float(key.params["reference_cell_area"])
    usable = ref * float(key.params["min_cell_weight"]) <= W
    dm, dq, shift = Sm - S0, Sq - S0, Sq - Sm
    g = reader.cells.normals @ ctx["pose"].frame  # world covector of each cell's normal
    axis = np.argmax(np.abs(g), axis=1)
    aligned = np.max(np.abs(g), axis=1) / np.linalg.norm(g, axis=1)
    # per cell: distinct grid planes along the axis nearest its normal (suspect alone)
    verts = faces.reshape(-1)[lay.sample]
    V = mesh.vertices
    planes = np.zeros(len(S0), np.int64)
    for c in np.unique(lay.cell):
        planes[c] = len(np.unique(V[verts[(lay.cell == c) & (lay.weight > 0)], axis[c]]))
    q = grid_steps(V)
    along = "-" if q is None else f"{np.median(np.max(np.abs(g) * q, axis=1)) / step:.2f}"
    llr = informed.cell_llr(Sq, W, S0, reader.dither, key.params, usable)
    cell_bit = ctx["truth"][reader.table_bits]
    print(f"-- {side} {attack}: scan {-best.get(S.OWNERS[0], 0.0):.2f} "
          f"(best other {-min((v for o, v in best.items() if o != S.OWNERS[0]), default=0.0):.2f}"
          f"); grid found: {q is not None} (in the marked copy: "
          f"{grid_steps(S.read_copy(ctx['marked']).vertices) is not None}); its step along the "
          f"cells' normals' main axis, median {along} QIM steps")
    print(f"   in-place product reading (no trend): {score(llr, ctx, usable, tries)}")
    u_ = usable
    sl = float(np.sum(dq[u_] * dm[u_]) / np.sum(dm[u_] ** 2))
    print(f"   all usable cells {int(u_.sum())}: keep {sl:.2f}, shift rms "
          f"{np.sqrt(np.mean(shift[u_] ** 2)) / step:.3f} steps")
    cos5 = np.cos(np.radians(5))
    for label, sel in (
        ("1 plane", u_ & (planes == 1)),
        ("2 planes", u_ & (planes == 2)),
        ("3-5 planes", u_ & (planes >= 3) & (planes <= 5)),
        (">5 planes", u_ & (planes > 5)),
        ("normal within 5 deg of an axis", u_ & (aligned > cos5)),
        ("normal further", u_ & (aligned <= cos5)),
    ):
        if not sel.any():
            continue
        k = float(np.sum(dq[sel] * dm[sel]) / np.sum(dm[sel] ** 2))
        right = np.sign(llr[sel]) == np.where(cell_bit[sel], 1, -1)
        print(f"   {label:32s} {int(sel.sum()):4d} cells: keep {k:5.2f}, shift rms "
              f"{np.sqrt(np.mean(shift[sel] ** 2)) / step:.3f} steps, cell votes right "
              f"{right.mean():.2f}, mean |llr| {np.mean(np.abs(llr[sel])):.2f}")
    for label, sel in (("drop 1-plane cells (suspect alone)", u_ & (planes > 1)),
                       ("drop <=2-plane cells (suspect alone)", u_ & (planes > 2)),
                       ("oracle: drop axis-aligned cells", u_ & (aligned <= cos5))):
        llr2 = informed.cell_llr(Sq, W, S0, reader.dither, key.params, sel)
        print(f"   {label:44s}: {score(llr2, ctx, usable, tries)}")
    if q is not None:
        for grouping in ("plane", "vertex"):
            v = quantisation_variance(V, verts, lay, g, q, len(S0), grouping)
            one = v[u_ & (planes == 1)]
            print(f"   quantisation sd ({grouping} groups), median / 90th pct: "
                  f"{np.median(np.sqrt(v[u_])) / step:.3f} / "
                  f"{np.quantile(np.sqrt(v[u_]), 0.9) / step:.3f} steps; 1-plane cells "
                  f"{np.median(np.sqrt(one)) / step if one.size else float('nan'):.3f}")
            for mode in ("add", "refit", "uniform", "hybrid"):
                llr3 = cell_llr_q(Sq, W, S0, reader.dither, key.params, usable, v, mode,
                                  planes == 1)
                print(f"   + quantisation variance ({grouping}, {mode}){'':18s}: "
                      f"{score(llr3, ctx, usable, tries)}")
    llr_m = informed.cell_llr(Sm, W, S0, reader.dither, key.params, usable)
    print(f"   oracle: the unattacked copy's S in place of S: {score(llr_m, ctx, usable, tries)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="rounded_box")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--bits", type=int, default=64)
    ap.add_argument("--attacks", default="quantise 7 bits,quantise 8 bits,noise 1 %")
    ap.add_argument("--cache", default="/tmp/wang11-cache")
    ap.add_argument("--unmarked", action="store_true",
                    help="the source's attacked copies (every owner innocent)")
    args = ap.parse_args(argv)
    for seed in map(int, args.seeds.split(",")):
        ctx = context(args, seed)
        step = float(ctx["key"].params["qim_step"])
        print(f"== {args.model} s{seed}: {len(ctx['reader'].offsets)} cells, step {step:.3g}")
        try:
            for attack in args.attacks.split(","):
                diagnose(ctx, attack, seed, args.unmarked)
        finally:
            ctx["repo"].close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
