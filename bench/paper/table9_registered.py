"""Table 9 (crop + axis scaling + noise) read as ``meshmark scan`` reads it: blind, then registered.

run.py reads every cell blind (``api.extract`` / ``api.detect``), and a cropped, axis-scaled copy
fills no pose of the key's table. The scan also registers the suspect to the asset's stored
reference (issue 9); this script reads the same cells that way, with run.py's attacks, keys
(``run._secret``), owner and 20 wrong owners:

* the reference is built once per model from the unmarked original, as ingest does
  (``registered.reference_blobs``);
* each attacked copy is described and registered with ``registered.describe`` /
  ``registered.hypotheses`` (the scan's functions, the asset taken without the shortlist, as
  ``verify`` does), and every hypothesis is read with
  ``robust.detect(..., in_original_frame=True)`` corrected for the scan's ``n_tests``:
  ``STAGES`` x ``MAX_ALIGNMENTS`` x 21, planned whatever is found (the blind stage's 21
  candidates x pose count are corrected ``STAGES`` x too: the two stages share the budget);
* per cell: bit accuracy of the hypothesis the scan would report first (its best candidate),
  -log10 p of the owner and of the best wrong owner over all hypotheses (and the blind stage's),
  named = owner p <= 1e-6 and every wrong owner above 1e-2; and, to say why a cell fails, the
  hypotheses found, their overlap, and the registration error against the truth (each suspect
  vertex moved by the hypothesis against where the crop left it on the marked original, RMS
  over the bounding-box diagonal).

    python bench/paper/table9_registered.py --bits 64,256 --shapes blob --seeds 0,1
    python bench/paper/table9_registered.py --models bunny --bits 64 --shapes ""  # one cell set
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402
import run  # noqa: E402  (bench/paper/run.py: its attacks, SNRs, secrets and owners)

NAMED_P = -6.0  # log10: owner at most 1e-6
WRONG_P = -2.0  # log10: every wrong owner above 1e-2
GENERATED_SNR = 60.0  # generated shapes have no Table 2 figure: the product's default SNR
TABLE9 = [a for a in run.ATTACKS if a[0] == "Table 9"]


def _model(name: str, seed: int):
    """(mesh, target SNR, secret) of a shared model (run.py's key) or a generated shape."""
    import hashlib

    if name in common.MODEL_NAMES:
        return common.load_mesh(name), None, None
    from meshmark.testing import shapes

    if name == "blob":
        mesh = shapes.blob(seed=seed)
    elif name == "rounded_box":
        mesh = shapes.rounded_box()
    else:
        raise SystemExit(f"unknown shape {name!r} (blob, rounded_box)")
    secret = hashlib.sha256(f"meshmark bench/paper table9 {name} {seed}".encode()).digest()
    return mesh, GENERATED_SNR, secret


def run_job(name: str, seed: int, n_bits: int, open_gates: bool = False) -> dict:
    """Every Table 9 cell of one model x payload (x shape seed). ``open_gates``: a diagnostic,
    not the product: the registration's residual and coverage gates opened in this process
    (as :func:`diagnose_job`), to measure what a registered reading would give if they let the
    alignment through."""
    if open_gates:
        from meshmark.core.registration import align

        align.MAX_RMSE, align.MIN_COVERAGE = float("inf"), 0.0
    from meshmark.core import api, robust
    from meshmark.core.errors import MeshmarkError
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.metrics import bit_accuracy, bounding_box_diagonal
    from meshmark.pipeline import registered, scan
    from meshmark.testing import attacks

    t0 = time.perf_counter()
    mesh, snr, secret = _model(name, seed)
    shared = snr is None
    if shared:
        snr, secret = run.PAPER_SNR[n_bits][name], run._secret(name, n_bits, "robust")
    out: dict = {"model": name, "seed": None if shared else seed, "bits": n_bits,
                 "target_snr_db": snr, "vertices": mesh.n_vertices, "cells": {}}  # fmt: skip
    analysis = api.analyze(mesh, "robust")
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr)
    bits = owner_codeword(key.secret, run.CODEWORD_OWNER, n_bits)
    codewords = {run.CODEWORD_OWNER: bits}
    codewords.update({w: owner_codeword(key.secret, w, n_bits) for w in run.WRONG_OWNERS})
    marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
    t = time.perf_counter()
    reference_bytes, _ = registered.reference_blobs(mesh)  # ingest: the unmarked original
    out["t_reference"] = time.perf_counter() - t
    out["reference_kb"] = len(reference_bytes) / 1024
    diag = bounding_box_diagonal(mesh.vertices)
    for _table, family, label, steps, paper in TABLE9:
        aid = run.attack_id(family, label)
        row: dict = {"paper": paper.get(name)}
        t = time.perf_counter()
        suspect = run.apply_attack(marked, steps)
        truth = marked
        for kind, arg in steps:  # where each suspect vertex lies on the marked original
            if kind == "crop":
                truth = attacks.crop(truth, arg, axis=run.CROP_AXIS)
        # blind stage, as the scan's first pass
        a2 = api.analyze(suspect, "robust")
        stages = scan.STAGES  # the registry holds a reference: both stages share the budget
        blind = api.detect(a2, key, codewords, run.N_CANDIDATES * stages)
        row["blind_owner"] = -blind[run.CODEWORD_OWNER].log10_false_alarm + 0.0
        row["blind_wrong"] = max(-blind[w].log10_false_alarm for w in run.WRONG_OWNERS) + 0.0
        n_tests = stages * registered.MAX_ALIGNMENTS * run.N_CANDIDATES  # as scan's stage
        row["n_tests"] = n_tests
        features = registered.describe(suspect)
        found = [] if features is None else registered.hypotheses(
            "asset", reference_bytes, suspect, features)  # fmt: skip
        row["features"] = features is not None
        row["hypotheses"] = len(found)
        owner_best, wrong_best, top = 0.0, 0.0, None  # -log10 p
        errors, overlaps = [], []
        for h in found:
            try:
                scores = robust.detect(h.analysis, key, codewords, n_tests,
                                       in_original_frame=True)  # fmt: skip
            except MeshmarkError as exc:
                row.setdefault("read_errors", []).append(f"{type(exc).__name__}: {exc}")
                continue
            o = -scores[run.CODEWORD_OWNER].log10_false_alarm + 0.0
            w = max(-scores[x].log10_false_alarm for x in run.WRONG_OWNERS) + 0.0
            owner_best, wrong_best = max(owner_best, o), max(wrong_best, w)
            if top is None or max(o, w) > top[0]:
                best_owner = run.CODEWORD_OWNER if o >= w else max(
                    run.WRONG_OWNERS, key=lambda x: -scores[x].log10_false_alarm)  # fmt: skip
                top = (max(o, w), h, best_owner)
            moved = np.asarray(h.analysis.mesh.vertices)
            if moved.shape == truth.vertices.shape:
                err = np.sqrt(np.mean(np.sum((moved - truth.vertices) ** 2, axis=1))) / diag
                errors.append(float(err))
            overlaps.append(h.overlap)
        row["registered_owner"], row["registered_wrong"] = owner_best, wrong_best
        row["error_min"] = min(errors) if errors else None
        row["overlap_max"] = max(overlaps) if overlaps else None
        if top is not None:
            _, h, best_owner = top
            cells = robust.read_cells(h.analysis, key, codewords, best_owner, n_tests,
                                      in_original_frame=True)  # fmt: skip
            if cells is not None:
                row["accuracy"] = bit_accuracy(bits, cells.soft.z > 0, cells.soft.erased)
                row["erased"] = int(np.count_nonzero(cells.soft.erased))
            row["top_overlap"], row["top_rmse"] = h.overlap, h.rmse
            moved = np.asarray(h.analysis.mesh.vertices)
            if moved.shape == truth.vertices.shape:
                row["top_error"] = float(
                    np.sqrt(np.mean(np.sum((moved - truth.vertices) ** 2, axis=1))) / diag
                )
        # the scan's verdict: every candidate of both stages (the registration stage runs only
        # when the blind one named nobody; it would not change a blind match)
        owner = max(row["blind_owner"], owner_best)
        wrong = max(row["blind_wrong"], wrong_best)
        row["owner"], row["wrong"] = owner, wrong
        row["named"] = owner >= -NAMED_P and wrong < -WRONG_P
        row["seconds"] = time.perf_counter() - t
        out["cells"][aid] = row
    out["t_total"] = time.perf_counter() - t0
    return out


def diagnose_job(name: str, seed: int) -> dict:
    """Why a cell registers or not, per model (registration only, on the unmarked original: the
    mark moves the surface by about 1e-3 of its radius): each Table 9 attack as run, without its
    noise, and without its scaling; and the attack as run with the registration's coverage and
    residual gates opened (``align.MAX_RMSE``, ``align.MIN_COVERAGE`` patched in this process
    only, a diagnostic: the product never reads these alignments), to tell an alignment that
    was found and refused from one that was never found; and the attack as run registered on
    its smoothed copy (``denoise.smoothed``). Error as in :func:`run_job`."""
    from meshmark.core import registration
    from meshmark.core.metrics import bounding_box_diagonal
    from meshmark.core.registration import align
    from meshmark.core.registration.denoise import smoothed
    from meshmark.pipeline import registered
    from meshmark.testing import attacks

    mesh, _, _ = _model(name, seed)
    diag = bounding_box_diagonal(mesh.vertices)
    reference = registration.Reference.from_bytes(registered.reference_blobs(mesh)[0])
    out: dict = {"model": name, "seed": None if name in common.MODEL_NAMES else seed,
                 "max_rmse": align.MAX_RMSE, "min_coverage": align.MIN_COVERAGE,
                 "cells": {}}  # fmt: skip

    def fits(suspect, truth, described=None) -> list[dict]:
        """Alignments of ``described`` (default: ``suspect``), each applied to ``suspect``."""
        features = registered.describe(suspect if described is None else described)
        if features is None:
            return []
        rows = []
        for a in registration.register(reference, features, max_alignments=registered.REGISTERED):
            M = np.asarray(a.matrix)
            moved = suspect.vertices @ M[:3, :3].T + M[:3, 3]
            err = np.sqrt(np.mean(np.sum((moved - truth.vertices) ** 2, axis=1))) / diag
            rows.append({"model": a.model, "coverage": a.coverage, "rmse": a.rmse,
                         "error": float(err)})  # fmt: skip
        return rows

    for _table, family, label, steps, _paper in TABLE9:
        truth = mesh
        for kind, arg in steps:
            if kind == "crop":
                truth = attacks.crop(truth, arg, axis=run.CROP_AXIS)
        cell = {}
        for variant, kept in (("as run", steps),
                              ("no noise", [x for x in steps if x[0] != "noise"]),
                              ("no scaling", [x for x in steps if x[0] != "scale"])):  # fmt: skip
            cell[variant] = fits(run.apply_attack(mesh, kept), truth)
        noisy = run.apply_attack(mesh, steps)
        cell["smoothed"] = fits(noisy, truth, smoothed(noisy))
        gates = align.MAX_RMSE, align.MIN_COVERAGE
        align.MAX_RMSE, align.MIN_COVERAGE = float("inf"), 0.0
        try:
            cell["gates open"] = fits(run.apply_attack(mesh, steps), truth)
        finally:
            align.MAX_RMSE, align.MIN_COVERAGE = gates
        out["cells"][run.attack_id(family, label)] = cell
    return out


def render_diagnosis(results: list[dict], header: dict) -> str:
    aids = [run.attack_id(a[1], a[2]) for a in TABLE9]
    gate = results[0] if results else {"max_rmse": float("nan"), "min_coverage": float("nan")}
    lines = [
        "# Table 9, why a cell registers or not (bench/paper/table9_registered.py --diagnose)",
        "",
        f"- command: `{header['command']}`; date {header['date']}; revision {header['revision']}",
        f"- machine: {header['machine']}; load average at end {header['load_end']}",
        "- registration only (`registered.describe` + `registration.register`, as "
        "`registered.hypotheses` calls it), on the unmarked original. Each entry: the "
        "alignment nearest the truth, as model / coverage / trimmed rmse (reference radii) / "
        "error (RMS over the diagonal of the copy's vertices mapped back, against where the crop "
        "left them); `none` = no alignment returned. **gates open**: the same attack with the "
        f"registration's gates `MAX_RMSE` ({gate['max_rmse']:g} radii) and `MIN_COVERAGE` "
        f"({gate['min_coverage']:g}) opened in the benchmark's process only. An error near the "
        "noise level (below about 1e-2) is the right alignment; above it, a wrong one. "
        "**smoothed**: the attack as run, registered on its smoothed copy "
        "(`core/registration/denoise.smoothed`, as `registered.hypotheses` tries it), each "
        "alignment applied to the copy as it came.",
        "",
        "| model | seed | cell | as run | no noise | no scaling | gates open | smoothed |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def best(rows: list[dict]) -> str:
        if not rows:
            return "none"
        r = min(rows, key=lambda x: x["error"])
        return f"{r['model']} / {r['coverage']:.2f} / {r['rmse']:.4f} / {r['error']:.1e}"

    for r in sorted(results, key=lambda r: (r["model"] not in common.MODEL_NAMES, r["model"],
                                            r["seed"] or 0)):  # fmt: skip
        for aid in aids:
            c = r["cells"][aid]
            lines.append(
                f"| {r['model']} | {'-' if r['seed'] is None else r['seed']} | "
                f"{aid.removeprefix('crop + scale + noise ')} | {best(c['as run'])} | "
                f"{best(c['no noise'])} | {best(c['no scaling'])} | {best(c['gates open'])} | "
                f"{best(c.get('smoothed', []))} |"
            )
    return "\n".join([*lines, ""])


def _f(x, fmt=".1f") -> str:
    return "-" if x is None else format(x, fmt)


def render(results: list[dict], header: dict) -> str:
    aids = [run.attack_id(a[1], a[2]) for a in TABLE9]
    title = "# bench/paper Table 9, read as the scan reads it (blind + registered to the original)"
    if header.get("open_gates"):
        title = (
            "# bench/paper Table 9, DIAGNOSTIC: registration gates opened (`align.MAX_RMSE`, "
            "`align.MIN_COVERAGE` patched in the benchmark's processes; not what the product "
            "reads)"
        )
    lines = [
        title,
        "",
        f"- command: `{header['command']}` (from the repository root)",
        f"- date: {header['date']}; revision {header['revision']}",
        f"- machine: {header['machine']}; load average at end {header['load_end']} (2 cores "
        "shared with other sessions: the times are loaded)",
        f"- wall time: {header['wall']:.0f} s",
        "- per model x payload: run.py's key (`run._secret`, the model's Table 2 SNR; generated "
        f"shapes: {GENERATED_SNR:g} dB, their own secret per shape seed), owner-0 embedded, 20 "
        "wrong owners; the attacks are run.py's Table 9 (`run.apply_attack`: crop along +x, "
        "scale about the origin, uniform noise seed 2009).",
        "- reading: the reference is built from the unmarked original "
        "(`pipeline.registered.reference_blobs`, as ingest); each copy through "
        "`registered.describe` + `registered.hypotheses` and every hypothesis read by "
        "`robust.detect(..., in_original_frame=True)` corrected for n_tests = STAGES (2) x "
        "MAX_ALIGNMENTS (24) x 21 (what the scan plans for a 1-asset, 21-owner registry); the "
        "blind stage (`api.detect`, 21 candidates x STAGES: the two stages share the budget) "
        "is read too. The asset is "
        "taken without the partial-match shortlist (as `verify` does).",
        "- **acc**: bit accuracy (erased bits wrong) of the hypothesis the scan reports first; "
        "**owner / wrong**: -log10 p of owner-0 and of the best of 20 wrong owners over every "
        "hypothesis of both stages; **named**: owner >= 6 and wrong < 2; **hyp**: hypotheses "
        "read; **overlap**: of the best hypothesis; **reg err**: RMS distance, over the diagonal, "
        "of the copy's vertices moved by the reported hypothesis from where the crop left them on "
        "the marked original (the attack's noise included); **blind**: owner / wrong of the "
        "blind stage alone.",
        "",
        "| model | seed | bits | cell | paper % | acc % | owner | wrong | named | hyp | "
        "overlap | reg err | blind | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    results = sorted(results, key=lambda r: (r["model"] not in common.MODEL_NAMES, r["model"],
                                             r["seed"] or 0, r["bits"]))  # fmt: skip
    named = total = 0
    for r in results:
        for aid in aids:
            c = r["cells"].get(aid)
            if c is None:
                continue
            total += 1
            named += bool(c["named"])
            acc = None if c.get("accuracy") is None else 100 * c["accuracy"]
            lines.append(
                f"| {r['model']} | {'-' if r['seed'] is None else r['seed']} | {r['bits']} | "
                f"{aid.removeprefix('crop + scale + noise ')} | {_f(c['paper'], 'g')} | "
                f"{_f(acc)} | {c['owner']:.1f} | {c['wrong']:.1f} | "
                f"{'yes' if c['named'] else '**no**'} | {c['hypotheses']} | "
                f"{_f(c.get('top_overlap'), '.2f')} | {_f(c.get('top_error'), '.2e')} | "
                f"{c['blind_owner']:.1f} / {c['blind_wrong']:.1f} | {c['seconds']:.0f} |"
            )
    lines += ["", f"Owner named in {named} of {total} cells.", ""]
    refs = ", ".join(f"{r['model']}{'' if r['seed'] is None else '/' + str(r['seed'])} "
                     f"{r['bits']}: {r['reference_kb']:.0f} KB" for r in results)  # fmt: skip
    lines += [f"Reference sizes: {refs}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", default=",".join(common.MODEL_NAMES), help="shared models")
    ap.add_argument("--shapes", default="blob", help="generated shapes (blob, rounded_box)")
    ap.add_argument("--seeds", default="0,1", help="shape seeds (generated shapes)")
    ap.add_argument("--bits", default="64,256", help="payloads (64, 256)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--out", default=None, help="markdown (default: print only)")
    ap.add_argument(
        "--diagnose",
        action="store_true",
        help="registration only, per model: why a cell registers or not",
    )
    ap.add_argument(
        "--open-gates",
        action="store_true",
        help="diagnostic: open the registration's residual and coverage gates (not the product)",
    )
    args = ap.parse_args(argv)
    models = [m for m in args.models.split(",") if m]
    for m in models:
        if m not in common.MODEL_NAMES:
            sys.exit(f"unknown model {m!r} (known: {', '.join(common.MODEL_NAMES)})")
    bits = [int(b) for b in args.bits.split(",") if b]
    for b in bits:
        if b not in run.PAPER_SNR:
            sys.exit(f"unsupported payload {b} (64, 256, 1024)")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    jobs = [(m, 0, b) for m in models for b in bits]
    jobs += [(s, seed, b) for s in args.shapes.split(",") if s for seed in seeds for b in bits]
    if models:
        common.models_dir()
    header = {"command": common.command_line(), "date": common.now(),
              "machine": common.machine(), "revision": common.git_revision()}  # fmt: skip
    t0 = time.perf_counter()
    results = []
    if args.diagnose:
        todo = sorted({(m, s) for m, s, _ in jobs})
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            results = list(pool.map(diagnose_job, *zip(*todo, strict=True)))
        header["load_end"] = " / ".join(f"{x:.1f}" for x in os.getloadavg())
        text = render_diagnosis(results, header)
        print(text)
        if args.out:
            Path(args.out).write_text(text)
        return 0
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = {pool.submit(run_job, *j, args.open_gates): j for j in jobs}
        for fut in as_completed(futs):
            r = fut.result()
            results.append(r)
            for aid, c in r["cells"].items():
                print(f"[{time.perf_counter() - t0:5.0f}s] {r['model']} {r['seed']} {r['bits']} "
                      f"{aid}: owner {c['owner']:.1f} wrong {c['wrong']:.1f} hyp "
                      f"{c['hypotheses']} named {c['named']}", flush=True)  # fmt: skip
    header["wall"] = time.perf_counter() - t0
    header["open_gates"] = args.open_gates
    header["load_end"] = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = render(results, header)
    print(text)
    if args.out:
        out = Path(args.out)
        out.write_text(text)
        out.with_suffix(".json").write_text(json.dumps({"header": header, "results": results},
                                                       indent=1, default=float))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
