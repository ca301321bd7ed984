"""Why the ``paper`` profile reads chance on its own unattacked copy: each carrier followed
through embedding and re-analysis.

The paper's detector refits the two planes and the edge strength (ES) on the marked mesh
(docs/PAPER.md 3); its embedder moves each carrier against the original's planes (22)-(26). This
script measures, on generated shapes (several seeds) and the shared models, what survives that
round trip: the vote's sign in the original's planes and in the refitted ones, how many carriers
stay edge vertices, how many keep their bit (ES bucket), and the bit accuracy, at the smallest
strength of the profile's range (the mildest mark it can make) and 1, 2 and 4 passes.

    MESHMARK_MODELS=/work/shared/models python bench/paper/paper_profile_diagnosis.py \
        --out bench/paper/PAPER_PROFILE.md
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

PASSES = (1, 2, 4)
HEADER = (
    "| mesh | bits | passes | SNR dB | wrong sign before | after, original planes | "
    "after, refitted planes | carriers kept | of them same bit | bit accuracy | "
    "median move / mean edge |"
)


def _shapes(with_models: bool) -> list:
    from meshmark.testing import shapes

    out = [(f"blob(4) s{s}", shapes.blob(subdivisions=4, seed=s)) for s in (0, 1, 2)]
    out += [(f"blob(5) s{s}", shapes.blob(seed=s)) for s in (3, 4)]
    out += [("icosphere(5)", shapes.icosphere(5))]
    if with_models:
        out += [(name, common.load_mesh(name)) for name in common.MODEL_NAMES]
    return out


def _row(name: str, mesh, n_bits: int, passes: int, seed: int) -> str:
    from meshmark.core.metrics import snr_db
    from meshmark.core.paper import profile as paper

    original = paper.analyze(mesh)
    key = paper.create_key(original, n_bits, b"diagnosis" * 4, params={"passes": passes})
    bits = np.random.default_rng(seed).integers(0, 2, n_bits).astype(bool)
    carriers, bit = paper.carrier_bits(original, key)
    want = bits[bit]

    def wrong(planes, V) -> float:
        h1, h2 = planes.distances(V)
        return float(np.mean(((np.abs(h1) - np.abs(h2))[carriers] >= 0) != want))

    alpha = paper.STRENGTH_RANGE[0]
    V = paper.mark(original, key, bits, alpha)
    marked = paper.analyze(mesh.with_vertices(V), key.params)
    after, after_bit = paper.carrier_bits(marked, key)
    bit_after = dict(zip(after.tolist(), after_bit.tolist(), strict=True))
    kept = [i for i, v in enumerate(carriers.tolist()) if v in bit_after]
    same = np.mean([bit_after[carriers[i]] == bit[i] for i in kept]) if kept else float("nan")
    accuracy = float(np.mean((paper.extract(marked, key).z > 0) == bits))
    edges = mesh.vertices[mesh.faces] - mesh.vertices[np.roll(mesh.faces, 1, axis=1)]
    mean_edge = float(np.linalg.norm(edges, axis=2).mean())
    moved = np.linalg.norm(V - mesh.vertices, axis=1)
    return (
        f"| {name} | {n_bits} | {passes} | {snr_db(mesh.vertices, V):.1f} | "
        f"{wrong(original.planes, mesh.vertices):.2f} | {wrong(original.planes, V):.2f} | "
        f"{wrong(marked.planes, V):.2f} | {len(kept)} / {len(carriers)} | {same:.2f} | "
        f"{accuracy:.2f} | {np.median(moved[moved > 0]) / mean_edge:.2f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bits", type=int, default=32)
    ap.add_argument("--no-models", action="store_true", help="generated shapes only")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    start = time.time()
    lines = [
        "# The paper profile on its own unattacked copy: what survives embedding",
        "",
        f"- command: `{common.command_line()}` (from the repository root)",
        f"- date: {common.now()}; revision {common.git_revision()}; machine: {common.machine()}",
        "- strength: alpha = the smallest of the profile's range (`STRENGTH_RANGE`, in local edge "
        "lengths); random "
        "bits (seed 0); the key's other parameters are the profile's defaults",
        "",
        HEADER,
        "|" + "---|" * (HEADER.count("|") - 1),
    ]
    for name, mesh in _shapes(not args.no_models):
        for passes in PASSES:
            try:
                lines.append(_row(name, mesh, args.bits, passes, seed=0))
            except Exception as exc:  # a mesh too small for the paper's buckets
                lines.append(f"| {name} | {args.bits} | {passes} | {type(exc).__name__}: {exc} |")
            print(lines[-1], flush=True)
    lines += ["", f"total wall time {time.time() - start:.0f} s."]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
