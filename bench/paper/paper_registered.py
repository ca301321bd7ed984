"""The ``paper`` profile read through the scan's registration (issue 9, lever 5).

The paper's carriers are edge vertices found again on the suspect by their edge strength, which
a crop keeps (a local feature) but an axis scaling or a rescale by the moments' fixed support may
move across hash buckets. This script asks whether registering the suspect to the original first
(the scan's own ``registered.describe`` / ``registered.hypotheses``, the suspect's part moved into
the original's frame) lets the paper profile re-find its carriers: per model and attack, the
paper profile's bit accuracy read blind on the attacked copy and read on each registered
hypothesis (the best over hypotheses, an upper bound on what a scan could report, and the
hypothesis of largest overlap), beside the unattacked copy's.

    python bench/paper/paper_registered.py --shapes blob,rounded_box --seeds 0,1,2
    MESHMARK_MODELS=/work/shared/models python bench/paper/paper_registered.py --models \
        --shapes "" --seeds 0
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

N_BITS = 64  # the paper profile's buckets carry one bit each: the product's default payload
GENERATED_SNR = 60.0
# (label, steps): run.py-style steps, then an optional similarity (seeded per model and seed)
ATTACKS = [
    ("none", [], False),
    ("crop 30 %", [("crop", 0.3)], False),
    ("crop 30 % + similarity", [("crop", 0.3)], True),
    ("crop 30 % + 0.5X + similarity", [("crop", 0.3), ("scale", (0.5, 1.0, 1.0))], True),
]


def _similarity(mesh, seed: int):
    """A random rotation, scale in [0.2, 5] and translation of 10 radii."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    s = float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
    v = np.asarray(mesh.vertices, np.float64)
    radius = float(np.mean(np.linalg.norm(v - v.mean(axis=0), axis=1)))
    t = rng.normal(size=3)
    t *= 10.0 * radius / np.linalg.norm(t)
    return mesh.with_vertices((v @ R.T) * s + t)


def _attack(mesh, steps, similarity: bool, seed: int):
    from meshmark.testing import attacks

    for kind, arg in steps:
        if kind == "crop":
            mesh = attacks.crop(mesh, arg, axis=0)
        elif kind == "scale":
            mesh = attacks.scale_axes(mesh, arg)
    return _similarity(mesh, seed) if similarity else mesh


def _model(name: str, seed: int):
    if name in common.MODEL_NAMES:
        import run  # noqa: PLC0415  (bench/paper/run.py: the paper's SNRs)

        return common.load_mesh(name), run.PAPER_SNR[256][name]
    import inspect

    from meshmark.testing import shapes

    make = getattr(shapes, name)  # a shape without a seed varies only the key and the attack
    takes_seed = "seed" in inspect.signature(make).parameters
    return (make(seed=seed) if takes_seed else make()), GENERATED_SNR


def _accuracy(analysis, key, bits) -> float:
    from meshmark.core import api
    from meshmark.core.metrics import bit_accuracy

    soft = api.extract(analysis, key)
    return float(bit_accuracy(bits, soft.z > 0, soft.erased))


def run_job(name: str, seed: int) -> dict:
    from meshmark.core import api
    from meshmark.core.errors import MeshmarkError
    from meshmark.core.hashing import owner_codeword
    from meshmark.pipeline import registered

    t0 = time.perf_counter()
    mesh, snr = _model(name, seed)
    secret = hashlib.sha256(f"meshmark paper_registered {name} {seed}".encode()).digest()
    analysis = api.analyze(mesh, "paper")
    key = api.create_key(analysis, N_BITS, secret=secret, target_snr_db=snr)
    bits = owner_codeword(key.secret, "owner-0", N_BITS)
    marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
    reference, _ = registered.reference_blobs(mesh)
    out: dict = {"model": name, "seed": seed, "snr": snr, "cells": {}}
    for label, steps, similarity in ATTACKS:
        suspect = _attack(marked, steps, similarity, seed)
        row: dict = {}
        try:
            row["blind"] = _accuracy(api.analyze(suspect, "paper"), key, bits)
        except MeshmarkError as exc:
            row["blind_error"] = type(exc).__name__
        features = registered.describe(suspect)
        found = [] if features is None else registered.hypotheses(
            "asset", reference, suspect, features)  # fmt: skip
        row["hypotheses"] = len(found)
        accs, overlaps = [], []
        for h in found:
            try:
                accs.append(_accuracy(api.analyze(h.analysis.mesh, "paper"), key, bits))
                overlaps.append(h.overlap)
            except MeshmarkError as exc:
                row.setdefault("read_errors", []).append(type(exc).__name__)
        if accs:
            row["registered_best"] = max(accs)
            row["registered_top_overlap"] = accs[int(np.argmax(overlaps))]
        out["cells"][label] = row
    out["seconds"] = time.perf_counter() - t0
    return out


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def render(results: list[dict], header: str) -> str:
    lines = [header, "", "Paper-profile bit accuracy, %: **blind / registered (largest overlap) / "
             "registered (best of the hypotheses)**; `-`: nothing read (no alignment found, or "
             "the profile found no carrier).", "",
             "| model | seed | " + " | ".join(a[0] for a in ATTACKS) + " |",
             "|---|---|" + "---|" * len(ATTACKS)]
    for r in results:
        cells = []
        for label, _, _ in ATTACKS:
            c = r["cells"][label]
            cells.append(f"{_pct(c.get('blind'))} / {_pct(c.get('registered_top_overlap'))} / "
                         f"{_pct(c.get('registered_best'))}")
        lines.append(f"| {r['model']} | {r['seed']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    global GENERATED_SNR
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", default="blob,rounded_box")
    parser.add_argument("--models", action="store_true", help="also bunny, horse, dragon")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--snr", type=float, default=None,
                        help=f"target SNR of generated shapes (default {GENERATED_SNR:g} dB)")
    parser.add_argument("--out", type=Path, default=HERE / "PAPER_REGISTERED.md")
    parser.add_argument("--json", type=Path, default=HERE / "paper_registered.json")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    GENERATED_SNR = args.snr if args.snr is not None else GENERATED_SNR
    jobs = [(s, seed) for s in args.shapes.split(",") if s for seed in seeds]
    if args.models:
        jobs += [(m, seeds[0]) for m in common.MODEL_NAMES]
    t = time.perf_counter()
    results = []
    for name, seed in jobs:
        results.append(run_job(name, seed))
        print(f"{name} s{seed}: {results[-1]['cells']}", flush=True)
    header = "\n".join([
        "# The paper profile through the scan's registration (`paper_registered.py`)", "",
        f"- command: `{common.command_line()}`",
        f"- date: {common.now()}; revision {common.git_revision()}; {common.machine()}",
        f"- {N_BITS} bits, the paper profile's key at the paper's Table 2 SNR for the shared "
        f"models (256-bit figure) and {GENERATED_SNR:g} dB for generated shapes; the copy "
        "attacked as each column says (crop 30 % along x; similarity: random rotation, scale "
        "0.2-5, translation of 10 radii); wall "
        f"{time.perf_counter() - t:.0f} s",
    ])
    args.out.write_text(render(results, header))
    args.json.write_text(json.dumps(results, indent=1))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
