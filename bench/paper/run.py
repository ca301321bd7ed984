"""Kuo et al. 2009, Tables 2 and 4-9, re-run on ../shared/models with meshmark's two profiles.

For each model x payload x profile: a key at the paper's Table 2 SNR, one keyed random owner
codeword embedded, the achieved SNR (eq. 29, centred), RMS and MeshLab Hausdorff distance relative
to the bounding-box diagonal; then every attack of Table 3 at the paper's levels, with the blind
bit accuracy (erased bits count as wrong) as meshmark's detection ratio, and the -log10 false-alarm
probability of the true owner against the best of 20 wrong owners (api.detect, 21 candidates).

    python bench/paper/run.py                 # everything (writes bench/paper/RESULTS.md + PNG)
    python bench/paper/run.py --quick         # bunny, 256 bits, a few attacks, no files written
    python bench/paper/run.py --models bunny --bits 256 --profiles robust
    python bench/paper/run.py --profiles robust --displacement window   # keys of another layout
    python bench/paper/run.py --profiles robust --modulation antipodal \
        --out bench/paper/RESULTS_X.md        # antipodal keys; RESULTS_X.json and .png beside it
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

# ---------------------------------------------------------------------------------------------
# The paper's numbers (PAPER.md section 4 and Table 2)

PAPER_SNR = {
    256: {"dragon": 58.42, "horse": 57.06, "bunny": 61.39},
    1024: {"dragon": 53.52, "horse": 51.08, "bunny": 55.15},
}
# meshmark's default fingerprint (64 bits) is held to the paper's strictest SNR, its 256-bit one
PAPER_SNR[64] = dict(PAPER_SNR[256])

# (table, family, label, attack spec, paper's figure per model)
# attack spec: list of steps ("crop", fraction) / ("noise", level) / ("simplify", fraction) /
# ("scale", (sx, sy, sz)), applied in order.
ATTACKS: list[tuple[str, str, str, list, dict]] = [
    ("-", "none", "none", [], {}),
    ("Table 4", "noise", "0.5 %", [("noise", 0.005)], {"dragon": 100, "horse": 100, "bunny": 100}),
    ("Table 4", "noise", "1 %", [("noise", 0.01)], {"dragon": 100, "horse": 100, "bunny": 100}),
    ("Table 4", "noise", "2 %", [("noise", 0.02)], {"dragon": 99.8, "horse": 98.8, "bunny": 99.4}),
    (
        "Table 5",
        "simplification",
        "20 %",
        [("simplify", 0.2)],
        {"dragon": 98.2, "horse": 97.2, "bunny": 97.2},
    ),
    (
        "Table 5",
        "simplification",
        "50 %",
        [("simplify", 0.5)],
        {"dragon": 94.3, "horse": 86.4, "bunny": 84.6},
    ),
    (
        "Table 5",
        "simplification",
        "70 %",
        [("simplify", 0.7)],
        {"dragon": 72.2, "horse": 73.2, "bunny": 76.7},
    ),
    (
        "Table 5",
        "simplification",
        "90 %",
        [("simplify", 0.9)],
        {"dragon": 66.6, "horse": 58.2, "bunny": 66.5},
    ),
    (
        "Table 6",
        "cropping",
        "20 %",
        [("crop", 0.2)],
        {"dragon": 99.1, "horse": 99.0, "bunny": 97.2},
    ),
    (
        "Table 6",
        "cropping",
        "30 %",
        [("crop", 0.3)],
        {"dragon": 96.0, "horse": 96.2, "bunny": 96.1},
    ),
    (
        "Table 6",
        "cropping",
        "40 %",
        [("crop", 0.4)],
        {"dragon": 88.4, "horse": 91.3, "bunny": 93.8},
    ),
    (
        "Table 6",
        "cropping",
        "50 %",
        [("crop", 0.5)],
        {"dragon": 85.3, "horse": 86.4, "bunny": 87.2},
    ),
    (
        "Table 7",
        "scaling",
        "0.5 X",
        [("scale", (0.5, 1.0, 1.0))],
        {"dragon": 100, "horse": 100, "bunny": 100},
    ),
    (
        "Table 7",
        "scaling",
        "1.5 Y",
        [("scale", (1.0, 1.5, 1.0))],
        {"dragon": 100, "horse": 99.8, "bunny": 99.6},
    ),
    (
        "Table 7",
        "scaling",
        "2.0 Z",
        [("scale", (1.0, 1.0, 2.0))],
        {"dragon": 98.2, "horse": 99.4, "bunny": 99.2},
    ),
    (
        "Table 7",
        "scaling",
        "0.5X 1.5Y 2.0Z",
        [("scale", (0.5, 1.5, 2.0))],
        {"dragon": 97.3, "horse": 98.5, "bunny": 98.9},
    ),
    (
        "Table 8",
        "crop + noise",
        "50 % / 0.5 %",
        [("crop", 0.5), ("noise", 0.005)],
        {"dragon": 83.2, "horse": 84.1, "bunny": 83.9},
    ),
    (
        "Table 8",
        "crop + noise",
        "40 % / 0.5 %",
        [("crop", 0.4), ("noise", 0.005)],
        {"dragon": 87.5, "horse": 89.4, "bunny": 89.8},
    ),
    (
        "Table 8",
        "crop + noise",
        "30 % / 1 %",
        [("crop", 0.3), ("noise", 0.01)],
        {"dragon": 92.2, "horse": 90.0, "bunny": 92.4},
    ),
    (
        "Table 8",
        "crop + noise",
        "20 % / 1 %",
        [("crop", 0.2), ("noise", 0.01)],
        {"dragon": 95.2, "horse": 94.8, "bunny": 94.2},
    ),
    (
        "Table 9",
        "crop + scale + noise",
        "50 % / 0.5X / 0.5 %",
        [("crop", 0.5), ("scale", (0.5, 1.0, 1.0)), ("noise", 0.005)],
        {"dragon": 79.2, "horse": 78.1, "bunny": 78.4},
    ),
    (
        "Table 9",
        "crop + scale + noise",
        "40 % / 1.5XY / 1 %",
        [("crop", 0.4), ("scale", (1.5, 1.5, 1.0)), ("noise", 0.01)],
        {"dragon": 82.1, "horse": 81.8, "bunny": 80.1},
    ),
    (
        "Table 9",
        "crop + scale + noise",
        "30 % / 2.0XYZ / 2 %",
        [("crop", 0.3), ("scale", (2.0, 2.0, 2.0)), ("noise", 0.02)],
        {"dragon": 85.3, "horse": 83.6, "bunny": 83.8},
    ),
]
QUICK = {
    "none",
    "noise 0.5 %",
    "simplification 50 %",
    "cropping 30 %",
    "scaling 0.5X 1.5Y 2.0Z",
    "crop + noise 40 % / 0.5 %",
    "crop + scale + noise 40 % / 1.5XY / 1 %",
}
TABLES = ["Table 4", "Table 5", "Table 6", "Table 7", "Table 8", "Table 9"]
TABLE_TITLE = {
    "Table 4": "noise (Wang et al. 2010: uniform, amplitude = level x mean vertex-centroid "
    "distance)",
    "Table 5": "simplification (MeshLab quadric edge collapse, fraction of faces removed)",
    "Table 6": "cropping (plane normal to x, fraction of vertices removed from the low-x side)",
    "Table 7": "non-uniform scaling of world axes",
    "Table 8": "cropping + noise",
    "Table 9": "cropping + scaling + noise",
}

TABLE9_NOTE = (
    "These cells are read blind (`api.extract` / `api.detect`). The same cells read as "
    "`meshmark scan` reads them, registered to the asset's stored reference (issue 9), are in "
    "[TABLE9.md](TABLE9.md) (`python bench/paper/table9_registered.py`), and why each cell "
    "registers or not in [TABLE9_DIAGNOSIS.md](TABLE9_DIAGNOSIS.md)."
)

CROP_AXIS = 0  # x
NOISE_SEED = 2009
CODEWORD_OWNER = "owner-0"
WRONG_OWNERS = [f"wrong-{i:02d}" for i in range(20)]
N_CANDIDATES = 1 + len(WRONG_OWNERS)


def attack_id(family: str, label: str) -> str:
    return family if family == "none" else f"{family} {label}"


def apply_attack(mesh, steps):
    from meshmark.testing import attacks

    for kind, arg in steps:
        if kind == "noise":
            mesh = attacks.add_noise(mesh, arg, seed=NOISE_SEED)
        elif kind == "simplify":
            mesh = attacks.simplify(mesh, arg)
        elif kind == "crop":
            mesh = attacks.crop(mesh, arg, axis=CROP_AXIS)
        elif kind == "scale":
            mesh = attacks.scale_axes(mesh, arg)
        else:
            raise ValueError(kind)
    return mesh


# ---------------------------------------------------------------------------------------------
# One job: one model x payload x profile


def run_job(
    model: str,
    n_bits: int,
    profile: str,
    attack_ids: list[str],
    displacement: str | None = None,
    modulation: str | None = None,
    salt: str | None = None,
) -> dict:
    from meshmark.core import api
    from meshmark.core.errors import MeshmarkError
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.metrics import bit_accuracy, bounding_box_diagonal, rms_relative, snr_db
    from meshmark.testing.meshlab_metrics import hausdorff_distance

    t0 = time.perf_counter()
    out: dict = {"model": model, "bits": n_bits, "profile": profile, "attacks": {}}
    mesh = common.load_mesh(model)
    out["vertices"], out["faces"] = mesh.n_vertices, mesh.n_faces
    target = PAPER_SNR[n_bits][model]
    out["target_snr_db"] = target
    try:
        t = time.perf_counter()
        analysis = api.analyze(mesh, profile)
        out["t_analyze"] = time.perf_counter() - t
        t = time.perf_counter()
        params = robust_params(profile, displacement, modulation)
        key = api.create_key(
            analysis,
            n_bits,
            secret=_secret(model, n_bits, profile, salt),
            params=params,
            target_snr_db=target,
        )
        out["t_key"] = time.perf_counter() - t
    except MeshmarkError as e:
        out["error"] = f"{type(e).__name__}: {e}"
        out["t_total"] = time.perf_counter() - t0
        return out
    bits = owner_codeword(key.secret, CODEWORD_OWNER, n_bits)
    codewords = {CODEWORD_OWNER: bits}
    codewords.update({w: owner_codeword(key.secret, w, n_bits) for w in WRONG_OWNERS})
    t = time.perf_counter()
    res = api.embed(analysis, key, bits, target_snr_db=target)
    out["t_embed"] = time.perf_counter() - t
    marked = mesh.with_vertices(res.vertices)
    diag = bounding_box_diagonal(mesh.vertices)
    hd = hausdorff_distance(mesh, marked)
    out.update(
        snr_db=snr_db(mesh.vertices, res.vertices),
        snr_reported=res.snr_db,
        strength=res.strength,
        rms_rel=rms_relative(mesh.vertices, res.vertices),
        hausdorff_max_rel=hd["max"] / diag,
        hausdorff_mean_rel=hd["mean"] / diag,
    )
    t_attacks = time.perf_counter()
    for _table, family, label, steps, _fig in ATTACKS:
        aid = attack_id(family, label)
        if aid not in attack_ids:
            continue
        t = time.perf_counter()
        row: dict = {}
        try:
            suspect = apply_attack(marked, steps)
            row["vertices"] = suspect.n_vertices
            a2 = api.analyze(suspect, profile)
            soft = api.extract(a2, key)
            row["accuracy"] = bit_accuracy(bits, soft.bits, soft.erased)
            row["erased"] = int(np.count_nonzero(soft.erased))
            scores = api.detect(a2, key, codewords, N_CANDIDATES)
            row["owner_nlog10_pfa"] = 0.0 - scores[CODEWORD_OWNER].log10_false_alarm + 0.0
            row["wrong_nlog10_pfa"] = (
                max(0.0 - scores[w].log10_false_alarm for w in WRONG_OWNERS) + 0.0
            )
        except MeshmarkError as e:
            row["error"] = f"{type(e).__name__}: {e}"
        row["seconds"] = time.perf_counter() - t
        out["attacks"][aid] = row
    out["t_attacks"] = time.perf_counter() - t_attacks
    out["t_total"] = time.perf_counter() - t0
    return out


def robust_params(profile: str, displacement: str | None, modulation: str | None) -> dict | None:
    """create_key's params: the layout and modulation asked for (robust keys only; neither asked:
    None, the product's default key). The secret does not depend on them, so a QIM and an
    antipodal run share secrets, codewords and attack draws."""
    if profile != "robust":
        return None
    params = {}
    if displacement:
        params["displacement"] = displacement
    if modulation:
        params["modulation"] = modulation
    return params or None


def side_files(out: Path) -> tuple[Path, Path]:
    """The JSON and PNG written beside the markdown: results.json and detection_ratio.png for
    RESULTS.md, <stem>.json and <stem>.png for any other name (so a side run never overwrites
    the main run's files)."""
    if out.name == "RESULTS.md":
        return out.with_name("results.json"), out.with_name("detection_ratio.png")
    return out.with_suffix(".json"), out.with_suffix(".png")


def _secret(model: str, n_bits: int, profile: str, salt: str | None = None) -> bytes:
    """A fixed 256-bit secret per job, so reruns give the same key, codeword and numbers;
    ``salt`` (``--salt``): another fixed key per job, to see a cell over more than one key."""
    import hashlib

    label = f"meshmark bench/paper {model} {n_bits} {profile}" + (f" {salt}" if salt else "")
    return hashlib.sha256(label.encode()).digest()


# ---------------------------------------------------------------------------------------------
# Reporting


def fmt_pct(x) -> str:
    return "err" if x is None else f"{100 * x:.1f}"


def cell(results: dict, model: str, bits: int, profile: str, aid: str):
    job = results.get((model, bits, profile))
    if job is None:
        return None, "-"
    if "error" in job:
        return None, "n/a"
    row = job["attacks"].get(aid)
    if row is None:
        return None, "-"
    if "accuracy" not in row:
        return None, "err"
    return row["accuracy"], f"{100 * row['accuracy']:.1f}"


def render(results: dict, args, attack_ids: list[str], wall: float, header: dict) -> str:
    models, bitss, profiles = args.models, args.bits, args.profiles
    L: list[str] = []
    L.append("# bench/paper: Kuo et al. 2009, Tables 2 and 4-9, re-run with meshmark\n")
    L.append(f"- command: `{header['command']}` (from the repository root)")
    L.append(f"- date: {header['date']}; revision {header['revision']}")
    L.append(
        f"- machine: {header['machine']}; {args.jobs} worker process(es), one BLAS thread each"
    )
    L.append(f"- total wall time: {wall:.0f} s")
    L.append(
        f"- models: `{common.MODELS_DIR}` ({', '.join(models)}; read with pymeshlab; the "
        "benchmark reads ../shared/models beside the repository, override with "
        "`MESHMARK_MODELS`)"
    )
    L.append(f"- payloads: {', '.join(map(str, bitss))} bits; profiles: {', '.join(profiles)}")
    L.append(
        "- each job: key at the paper's Table 2 SNR (`api.create_key(..., target_snr_db)`), "
        f"owner codeword `owner_codeword(secret, '{CODEWORD_OWNER}', n_bits)` (a keyed random "
        "codeword) embedded with `api.embed`; fixed secrets (SHA-256 of model/bits/profile), "
        f"noise seed {NOISE_SEED}, crop along +x (the low-x side is removed)."
        + (f" Secrets salted with `{args.salt}` (`--salt`)." if getattr(args, "salt", None) else "")
    )
    L.append(
        "- robust keys' displacement layout (key schema 4, `core/robust/layout.py`): "
        + (f"`{args.displacement}` (`--displacement`)" if getattr(args, "displacement", None)
           else "the product's default for new keys")
    )
    L.append(
        "- robust keys' modulation (`core/robust/informed.py`): "
        + (f"`{args.modulation}` (`--modulation`)" if getattr(args, "modulation", None)
           else "the product's default for new keys (`informed.DEFAULT`)")
    )
    L.append(
        "- **detection ratio** = blind bit accuracy of `api.extract` on the attacked copy, "
        "erased bits counted as wrong (`metrics.bit_accuracy`). The paper's D_w (eq. 31) counts "
        "carrier votes; meshmark's public API returns per-bit decisions, so this is the stricter "
        "per-bit figure."
    )
    L.append(
        "- **-log10 P_fa** from `api.detect(..., n_candidates=21)`: the true owner against the "
        "best of 20 wrong owners' codewords (Bonferroni over the 21 candidates and, for robust, "
        "its pose hypotheses). Owner >= 6 with wrong owners near 0 is a confident identification."
    )
    if len(bitss) > 1:
        L.append(
            "- the paper gives one figure per cell and does not say whether it is for 256 or "
            "1024 bits; every payload is compared with the same figure."
        )
    errs = [(k, v["error"]) for k, v in sorted(results.items()) if "error" in v]
    if errs:
        L.append("- jobs that could not run (`n/a` in the tables):")
        for (m, b, p), e in errs:
            L.append(f"  - {m}, {b} bits, {p}: {e}")
    L.append("")

    # Table 2
    L.append("## Table 2: imperceptibility\n")
    L.append(
        "| model | bits | profile | SNR target (paper) | SNR achieved | RMS / diag | "
        "Hausdorff max / diag | Hausdorff mean / diag | key s | embed s |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for m in models:
        for b in bitss:
            for p in profiles:
                j = results.get((m, b, p))
                if j is None:
                    continue
                if "error" in j:
                    L.append(f"| {m} | {b} | {p} | {PAPER_SNR[b][m]:.2f} | n/a | | | | | |")
                    continue
                gap = j["snr_db"] - j["target_snr_db"]
                ok = "" if gap >= 0 else f" (below by {-gap:.3f})"
                L.append(
                    f"| {m} | {b} | {p} | {j['target_snr_db']:.2f} | {j['snr_db']:.2f}{ok} | "
                    f"{j['rms_rel']:.2e} | {j['hausdorff_max_rel']:.2e} | "
                    f"{j['hausdorff_mean_rel']:.2e} | {j['t_key']:.1f} | {j['t_embed']:.1f} |"
                )
    L.append("")

    # Unattacked
    if "none" in attack_ids:
        L.append("## No attack\n")
        L.append(
            "| model | bits | robust | paper profile | robust -log10 P_fa owner / best wrong |"
        )
        L.append("|---|---|---|---|---|")
        for m in models:
            for b in bitss:
                r = cell(results, m, b, "robust", "none")[1] if "robust" in profiles else "-"
                q = cell(results, m, b, "paper", "none")[1] if "paper" in profiles else "-"
                L.append(f"| {m} | {b} | {r} | {q} | {pfa_cell(results, m, b, 'robust', 'none')} |")
        L.append("")

    # Tables 4-9
    summary_rows = []
    for table in TABLES:
        entries = [a for a in ATTACKS if a[0] == table and attack_id(a[1], a[2]) in attack_ids]
        if not entries:
            continue
        L.append(f"## {table}: {TABLE_TITLE[table]}\n")
        if table == "Table 9":
            L.append(TABLE9_NOTE + "\n")
        L.append(
            "Detection ratio, %: cells are **meshmark robust / paper profile / paper's figure**.\n"
        )
        L.append("| model | bits | " + " | ".join(e[2] for e in entries) + " |")
        L.append("|---|---|" + "---|" * len(entries))
        for m in models:
            for b in bitss:
                cells_ = []
                for _t, fam, lab, _s, fig in entries:
                    aid = attack_id(fam, lab)
                    rv, rs = (
                        cell(results, m, b, "robust", aid) if "robust" in profiles else (None, "-")
                    )
                    _, ps = (
                        cell(results, m, b, "paper", aid) if "paper" in profiles else (None, "-")
                    )
                    f = fig[m]
                    mark = ""
                    if rv is not None:
                        won = 100 * rv >= f - 1e-9
                        mark = "" if won else " ✗"
                        summary_rows.append((table, fam, lab, m, b, 100 * rv, f, won))
                    cells_.append(f"{rs} / {ps} / {f:g}{mark}")
                L.append(f"| {m} | {b} | " + " | ".join(cells_) + " |")
        avg = []
        for _t, fam, lab, _s, fig in entries:
            aid = attack_id(fam, lab)
            parts = []
            for p in ("robust", "paper"):
                vals = [cell(results, m, b, p, aid)[0] for m in models for b in bitss[:1]]
                vals = [v for v in vals if v is not None]
                parts.append(f"{100 * np.mean(vals):.1f}" if vals and p in profiles else "-")
            parts.append(f"{np.mean([fig[m] for m in models]):.1f}")
            avg.append(" / ".join(parts))
        L.append(f"| average | {bitss[0]} | " + " | ".join(avg) + " |")
        L.append("")
        if "robust" in profiles:
            L.append(
                "-log10 P_fa (robust): **true owner / best of 20 wrong owners** "
                "(eN: N bits erased by `api.extract`, counted wrong above).\n"
            )
            L.append("| model | bits | " + " | ".join(e[2] for e in entries) + " |")
            L.append("|---|---|" + "---|" * len(entries))
            for m in models:
                for b in bitss:
                    L.append(
                        f"| {m} | {b} | "
                        + " | ".join(
                            pfa_cell(results, m, b, "robust", attack_id(e[1], e[2]))
                            for e in entries
                        )
                        + " |"
                    )
            L.append("")
        L.append("(✗: meshmark robust below the paper's figure.)\n")

    # Summary
    L.append("## Summary: where the robust profile reaches the paper's figure\n")
    if summary_rows:
        for b in bitss:
            rows = [r for r in summary_rows if r[4] == b]
            if not rows:
                continue
            won = sum(r[7] for r in rows)
            L.append(f"**{b} bits: robust >= paper's figure in {won} of {len(rows)} cells.**\n")
            L.append("| table | attack | " + " | ".join(models) + " |")
            L.append("|---|---|" + "---|" * len(models))
            for _t, fam, lab, _s, _f in ATTACKS:
                if _t == "-":
                    continue
                cells_ = []
                any_ = False
                for m in models:
                    hit = [r for r in rows if r[1] == fam and r[2] == lab and r[3] == m]
                    if hit:
                        any_ = True
                        cells_.append(
                            "yes" if hit[0][7] else f"no ({hit[0][5]:.1f} < {hit[0][6]:g})"
                        )
                    else:
                        cells_.append("-")
                if any_:
                    L.append(f"| {_t} | {fam} {lab} | " + " | ".join(cells_) + " |")
            L.append("")
        ident = []
        for b in bitss:
            for m in models:
                j = results.get((m, b, "robust"))
                if not j or "error" in j:
                    continue
                for aid, row in j["attacks"].items():
                    if aid == "none" or "owner_nlog10_pfa" not in row:
                        continue
                    ident.append(row["owner_nlog10_pfa"] >= 6 and row["wrong_nlog10_pfa"] < 2)
        if ident:
            L.append(
                "Owner identification (robust: true owner -log10 P_fa >= 6, every wrong owner "
                f"< 2): "
                f"{sum(ident)} of {len(ident)} attacked cells.\n"
            )
        snr_ok = [
            (m, b, results[(m, b, "robust")]["snr_db"] >= PAPER_SNR[b][m])
            for m in models
            for b in bitss
            if (m, b, "robust") in results and "error" not in results[(m, b, "robust")]
        ]
        if snr_ok:
            L.append(
                "SNR at least the paper's Table 2 value (robust): "
                + ", ".join(f"{m} {b}: {'yes' if ok else 'no'}" for m, b, ok in snr_ok)
                + ".\n"
            )
    if args.plot:
        L.append("## Plot\n")
        L.append(f"![detection ratio vs attack strength]({Path(args.plot).name})\n")
        first, second = sorted(bitss)[:2] if len(bitss) > 1 else (bitss[0], None)
        lines = f"solid {first} bits, dashed {second} bits" if second else f"{first} bits"
        L.append(
            "Detection ratio against attack strength for noise, simplification and cropping: the "
            f"paper's figure, meshmark robust and the paper profile, averaged over the models "
            f"({lines}).\n"
        )
    L.append("## Runtime per job\n")
    L.append("| model | bits | profile | analyze s | key s | embed s | attacks s | total s |")
    L.append("|---|---|---|---|---|---|---|---|")
    for (m, b, p), j in sorted(results.items()):
        if "error" in j:
            L.append(f"| {m} | {b} | {p} | | | | | {j['t_total']:.1f} |")
            continue
        L.append(
            f"| {m} | {b} | {p} | {j['t_analyze']:.1f} | {j['t_key']:.1f} | "
            f"{j['t_embed']:.1f} | {j['t_attacks']:.1f} | {j['t_total']:.1f} |"
        )
    L.append("")
    return "\n".join(L)


def pfa_cell(results, m, b, p, aid) -> str:
    j = results.get((m, b, p))
    if not j or "error" in j:
        return "n/a"
    row = j["attacks"].get(aid)
    if row is None:
        return "-"
    if "owner_nlog10_pfa" not in row:
        return "err"
    erased = f" (e{row['erased']})" if row.get("erased") else ""
    return f"{row['owner_nlog10_pfa'] + 0.0:.1f} / {row['wrong_nlog10_pfa'] + 0.0:.1f}{erased}"


def plot(results: dict, args, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = [
        ("noise", "noise level (%)"),
        ("simplification", "faces removed (%)"),
        ("cropping", "vertices removed (%)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True)
    for ax, (fam, xlabel) in zip(axes, families, strict=False):
        entries = [a for a in ATTACKS if a[1] == fam]
        xs = [float(a[2].split()[0]) for a in entries]
        ax.plot(
            xs,
            [np.mean([a[4][m] for m in args.models]) for a in entries],
            "k-o",
            label="paper (Kuo et al. 2009)",
        )
        for p, color in (("robust", "tab:blue"), ("paper", "tab:orange")):
            if p not in args.profiles:
                continue
            for b, style in zip(sorted(args.bits), ("-s", "--^"), strict=False):
                ys, xs_ = [], []
                for x, a in zip(xs, entries, strict=False):
                    vals = [cell(results, m, b, p, attack_id(a[1], a[2]))[0] for m in args.models]
                    vals = [v for v in vals if v is not None]
                    if vals:
                        xs_.append(x)
                        ys.append(100 * np.mean(vals))
                if ys:
                    name = "meshmark robust" if p == "robust" else "meshmark paper profile"
                    ax.plot(xs_, ys, style, color=color, label=f"{name}, {b} bits")
        ax.set_title(fam)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        ax.axhline(50, color="grey", lw=0.8, ls=":")
    axes[0].set_ylabel("detection ratio (%)")
    axes[0].set_ylim(0, 102)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(f"Detection ratio vs attack strength ({', '.join(args.models)}; mean over models)")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--models",
        default=None,
        help="comma-separated (default dragon,horse,bunny; bunny with --quick)",
    )
    ap.add_argument(
        "--bits", default=None, help="comma-separated payloads (default 256,1024; 256 with --quick)"
    )
    ap.add_argument("--profiles", default="robust,paper", help="comma-separated: robust,paper")
    ap.add_argument(
        "--paper-bits",
        default=None,
        help="payloads for the paper profile (default: same as --bits)",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="bunny, 256 bits, 7 attacks; prints, writes nothing unless --out is given",
    )
    ap.add_argument(
        "--from-json",
        default=None,
        help="re-render RESULTS.md and the PNG from a results.json, no measuring",
    )
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument(
        "--displacement",
        default=None,
        choices=("window", "normal", "matched"),
        help="robust keys' displacement layout (default: the product's default for new keys)",
    )
    ap.add_argument(
        "--modulation",
        default=None,
        choices=("qim", "antipodal"),
        help="robust keys' modulation (default: the product's default for new keys)",
    )
    ap.add_argument(
        "--salt",
        default=None,
        help="another fixed secret per job (default: the secrets of every run before the option)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="results markdown (default bench/paper/RESULTS.md; none with --quick)",
    )
    args = ap.parse_args(argv)
    common.models_dir()  # fail early and clearly

    if args.models is None:
        args.models = "bunny" if args.quick else ",".join(common.MODEL_NAMES)
    if args.bits is None:
        args.bits = "256" if args.quick else "256,1024"
    args.models = [m.strip() for m in args.models.split(",") if m.strip()]
    args.bits = [int(b) for b in args.bits.split(",") if b.strip()]
    args.profiles = [p.strip() for p in args.profiles.split(",") if p.strip()]
    paper_bits = [int(b) for b in args.paper_bits.split(",")] if args.paper_bits else args.bits
    attack_ids = [attack_id(a[1], a[2]) for a in ATTACKS]
    if args.quick:
        attack_ids = [a for a in attack_ids if a in QUICK]
    for m in args.models:
        if m not in common.MODEL_NAMES:
            sys.exit(f"unknown model {m!r} (known: {', '.join(common.MODEL_NAMES)})")
    for b in args.bits:
        if b not in PAPER_SNR:
            sys.exit(f"unsupported payload {b} (256, 1024 as Table 2; 64 at 256's SNR)")
    out = Path(args.out) if args.out else (None if args.quick else HERE / "RESULTS.md")
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
    args.plot = str(side_files(out)[1]) if out else None

    header = {
        "command": common.command_line(),
        "date": common.now(),
        "machine": common.machine(),
        "revision": common.git_revision(),
    }
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        header, wall = saved["header"], saved["wall"]
        for k in ("models", "bits", "profiles", "jobs"):
            setattr(args, k, saved["args"][k])
        args.displacement = saved["args"].get("displacement")
        args.modulation = saved["args"].get("modulation")
        args.salt = saved["args"].get("salt")
        attack_ids = saved["args"]["attack_ids"]
        results = {}
        for name, v in saved["results"].items():
            m, b, p = name.split("/")
            results[(m, int(b), p)] = v
        return finish(results, args, attack_ids, wall, header, out)
    jobs = [
        (m, b, p)
        for p in args.profiles
        for b in args.bits
        for m in args.models
        if p != "paper" or b in paper_bits
    ]
    # longest first (robust keys at 1024 bits), so two workers finish together
    jobs.sort(key=lambda j: (j[2] != "robust", -j[1]))
    print(
        f"[bench/paper] {len(jobs)} jobs x {len(attack_ids)} attacks, {args.jobs} workers; "
        f"models from {common.MODELS_DIR}",
        flush=True,
    )
    t0 = time.perf_counter()
    results: dict = {}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = {
            pool.submit(
                run_job, m, b, p, attack_ids, args.displacement, args.modulation, args.salt
            ): (
                m,
                b,
                p,
            )
            for m, b, p in jobs
        }
        for fut in as_completed(futs):
            m, b, p = futs[fut]
            j = fut.result()
            results[(m, b, p)] = j
            el = time.perf_counter() - t0
            if "error" in j:
                print(f"[{el:6.0f}s] {m:6s} {b:4d} {p:6s}: n/a ({j['error']})", flush=True)
                continue
            print(
                f"[{el:6.0f}s] {m:6s} {b:4d} {p:6s}: SNR {j['snr_db']:.2f} dB (paper "
                f"{j['target_snr_db']:.2f}), job {j['t_total']:.0f}s",
                flush=True,
            )
            for aid, row in j["attacks"].items():
                acc = fmt_pct(row.get("accuracy"))
                pf = (
                    f"  -log10Pfa owner {row['owner_nlog10_pfa']:.1f} wrong "
                    f"{row['wrong_nlog10_pfa']:.1f}"
                    if "owner_nlog10_pfa" in row
                    else ""
                )
                print(f"           {aid:42s} {acc:>6s} %{pf}", flush=True)
    wall = time.perf_counter() - t0
    if out:
        saved = {
            "header": header,
            "wall": wall,
            "args": {
                "models": args.models,
                "bits": args.bits,
                "profiles": args.profiles,
                "jobs": args.jobs,
                "displacement": args.displacement,
                "modulation": args.modulation,
                "salt": args.salt,
                "attack_ids": attack_ids,
            },
            "results": {f"{m}/{b}/{p}": v for (m, b, p), v in sorted(results.items())},
        }
        side_files(out)[0].write_text(json.dumps(saved, indent=1))
    return finish(results, args, attack_ids, wall, header, out)


def finish(results, args, attack_ids, wall, header, out) -> int:
    if args.plot:
        plot(results, args, Path(args.plot))
    text = render(results, args, attack_ids, wall, header)
    print(text)
    if out:
        out.write_text(text)
        print(f"[bench/paper] wrote {out}, {args.plot} in {wall / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
