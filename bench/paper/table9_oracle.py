"""Table 9's cells read through the scan's registration and through the TRUE transform.

Does the registration or the reading limit a Table 9 cell (crop + axis scaling + noise)? Each
copy is read twice with the same key, codewords and vertices: through the hypotheses the scan
finds (``registered.hypotheses``, as ``table9_registered.py``), and through the attack's own
inverse (the crop moved nothing; the scaling was about the origin, so the suspect -> original
map is ``diag(1 / factors)``), put through the same ``registered_part`` + ``robust.analyze`` +
``robust.detect(..., in_original_frame=True)`` with the same ``n_tests``. The attack's noise is
drawn with several seeds (run.py uses 2009).

Per copy: bit accuracy (erased bits wrong) and owner / best-wrong -log10 p of the found and of
the true reading, and the **transform error**: RMS over the copy's vertices of the found map's
image against the true map's image, over the bounding-box diagonal (the registration's own
error, the noise excluded; ``table9_registered.py``'s reg err includes it).

    python bench/paper/table9_oracle.py --models bunny,dragon,horse --shapes blob --seeds 0,1 \
        --noise-seeds 2009,1,2 --bits 64,256 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402
import run  # noqa: E402
import table9_registered as t9  # noqa: E402


def _read(analysis, key, codewords, bits, n_tests) -> dict:
    from meshmark.core import robust
    from meshmark.core.metrics import bit_accuracy

    scores = robust.detect(analysis, key, codewords, n_tests, in_original_frame=True)
    owner = -scores[run.CODEWORD_OWNER].log10_false_alarm + 0.0
    wrong = max(-scores[w].log10_false_alarm for w in run.WRONG_OWNERS) + 0.0
    cells = robust.read_cells(analysis, key, codewords, run.CODEWORD_OWNER, n_tests,
                              in_original_frame=True)  # fmt: skip
    acc = None if cells is None else bit_accuracy(bits, cells.soft.z > 0, cells.soft.erased)
    return {"owner": owner, "wrong": wrong, "accuracy": acc}


def oracle_job(name: str, seed: int, n_bits: int, noise_seeds: list[int], cells: list[str]) -> dict:
    from meshmark.core import api, registration, robust
    from meshmark.core.errors import MeshmarkError
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.metrics import bounding_box_diagonal
    from meshmark.pipeline import registered

    mesh, snr, secret = t9._model(name, seed)
    if snr is None:
        snr, secret = run.PAPER_SNR[n_bits][name], run._secret(name, n_bits, "robust")
    analysis = api.analyze(mesh, "robust")
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr)
    bits = owner_codeword(key.secret, run.CODEWORD_OWNER, n_bits)
    codewords = {run.CODEWORD_OWNER: bits}
    codewords.update({w: owner_codeword(key.secret, w, n_bits) for w in run.WRONG_OWNERS})
    marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
    reference_bytes, _ = registered.reference_blobs(mesh)
    reference = registration.Reference.from_bytes(reference_bytes)
    diag = bounding_box_diagonal(mesh.vertices)
    out = {"model": name, "seed": None if name in common.MODEL_NAMES else seed,
           "bits": n_bits, "rows": []}  # fmt: skip
    for _table, family, label, steps, _paper in t9.TABLE9:
        aid = run.attack_id(family, label).removeprefix("crop + scale + noise ")
        if cells and aid not in cells:
            continue
        factors = np.ones(3)
        for kind, arg in steps:
            if kind == "scale":
                factors = factors * np.asarray(arg, float)
        true_matrix = np.eye(4)
        true_matrix[:3, :3] = np.diag(1.0 / factors)
        for ns in noise_seeds:
            t = time.perf_counter()
            run.NOISE_SEED = ns
            suspect = run.apply_attack(marked, steps)
            truth_image = suspect.vertices / factors
            a2 = api.analyze(suspect, "robust")
            n_tests = (run.N_CANDIDATES * robust.pose_count(a2)
                       + registered.MAX_ALIGNMENTS * run.N_CANDIDATES)  # fmt: skip
            row: dict = {"cell": aid, "noise_seed": ns, "n_tests": n_tests}
            # the true transform
            part = registration.registered_part(
                suspect, reference, registration.Alignment(true_matrix, 1.0, 0.0),
                keep_vertices=True)  # fmt: skip
            row["true"] = _read(robust.analyze(part), key, codewords, bits, n_tests)
            # the scan's hypotheses
            features = registered.describe(suspect)
            found = [] if features is None else registered.hypotheses(
                "asset", reference_bytes, suspect, features)  # fmt: skip
            best = None
            for i, h in enumerate(found):
                try:
                    r = _read(h.analysis, key, codewords, bits, n_tests)
                except MeshmarkError:
                    continue
                moved = np.asarray(h.analysis.mesh.vertices)
                r["transform_error"] = float(
                    np.sqrt(np.mean(np.sum((moved - truth_image) ** 2, axis=1))) / diag
                )
                r["index"], r["rmse"], r["overlap"] = i, h.rmse, h.overlap
                if best is None or max(r["owner"], r["wrong"]) > max(best["owner"], best["wrong"]):
                    best = r
            row["found"] = best
            row["hypotheses"] = len(found)
            row["seconds"] = time.perf_counter() - t
            got = "nothing"
            if best is not None:
                err = best["transform_error"]
                got = f"{best['owner']:.1f} (acc {best['accuracy']}, err {err:.2e})"
            print(f"{name} {out['seed']} {n_bits} {aid} noise {ns}: true {row['true']['owner']:.1f}"
                  f" (acc {row['true']['accuracy']}), found {got}", flush=True)  # fmt: skip
            out["rows"].append(row)
    return out


def _f(x, fmt=".1f") -> str:
    return "-" if x is None else format(x, fmt)


def render(results: list[dict], header: dict) -> str:
    lines = [
        "| model | seed | bits | cell | noise seed | acc % found / true | owner found / true | "
        "wrong found / true | transform err | hyp |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(results, key=lambda r: (r["model"] not in common.MODEL_NAMES, r["model"],
                                            r["seed"] or 0, r["bits"])):  # fmt: skip
        for row in r["rows"]:
            f, t = row["found"] or {}, row["true"]
            acc_f = None if f.get("accuracy") is None else 100 * f["accuracy"]
            acc_t = None if t.get("accuracy") is None else 100 * t["accuracy"]
            lines.append(
                f"| {r['model']} | {'-' if r['seed'] is None else r['seed']} | {r['bits']} | "
                f"{row['cell']} | {row['noise_seed']} | {_f(acc_f)} / {_f(acc_t)} | "
                f"{_f(f.get('owner'))} / {t['owner']:.1f} | {_f(f.get('wrong'))} / "
                f"{t['wrong']:.1f} | {_f(f.get('transform_error'), '.2e')} | {row['hypotheses']} |"
            )
    head = [f"- command: `{header['command']}`", f"- date: {header['date']}; revision "
            f"{header['revision']}", f"- machine: {header['machine']}; load average at end "
            f"{header['load_end']}; wall {header['wall']:.0f} s", ""]  # fmt: skip
    return "\n".join(head + lines + [""])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", default="bunny,dragon,horse")
    ap.add_argument("--shapes", default="blob")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--bits", default="64,256")
    ap.add_argument("--noise-seeds", default="2009,1,2")
    ap.add_argument("--cells", default="", help="cell labels, ';'-separated (default: all)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default=None, help="markdown table (and .json beside it)")
    args = ap.parse_args(argv)
    models = [m for m in args.models.split(",") if m]
    bits = [int(b) for b in args.bits.split(",") if b]
    noise = [int(s) for s in args.noise_seeds.split(",") if s]
    cells = [c.strip() for c in args.cells.split(";") if c.strip()]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    jobs = [(m, 0, b) for m in models for b in bits]
    jobs += [(s, seed, b) for s in args.shapes.split(",") if s for seed in seeds for b in bits]
    header = {"command": common.command_line(), "date": common.now(),
              "machine": common.machine(), "revision": common.git_revision()}  # fmt: skip
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = [pool.submit(oracle_job, *j, noise, cells) for j in jobs]
        results = [f.result() for f in futs]
    header["wall"] = time.perf_counter() - t0
    header["load_end"] = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = render(results, header)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
        Path(args.out).with_suffix(".json").write_text(
            json.dumps({"header": header, "results": results}, indent=1, default=float)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
