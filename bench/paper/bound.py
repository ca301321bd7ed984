"""What a detector could reach on the paper's noise attacks, at the paper's SNR: a bound.

    /work/venv/bin/python bench/paper/bound.py [--results bench/paper/results.json]
                                               [--out bench/paper/BOUND.md]

Table 4 asks 100 % of 256 bits at 1 % uniform noise and 99.8 % at 2 %. This script computes the
best mean bit accuracy that noise of the same variance allows, and sets it beside the paper's
figure and meshmark's measured one (``bench/paper/results.json``, from ``bench/paper/run.py``).

The bound, per model, payload and noise-bearing attack (Tables 4, 8 and 9):

* mark energy E = sum |v - c|^2 x 10^(-SNR / 10), the SNR being the paper's Table 2 value
  (eq. 29, centred: what the benchmark embeds at), placed as favourably for the detector as the
  attack allows: spread over the vertices (a crop of a fraction of them removes that fraction of
  it: the embedder does not know where the cut will be) and put on the axis a scaling stretches
  most (a scaling by f multiplies it by max(f^2));
* noise as the benchmark adds it (Wang et al. 2010): per coordinate, amplitude A = level x mean
  vertex-centroid distance of the mesh it is added to (cropped and scaled first), variance
  sigma^2 = A^2 / 3;
* **uncoded**: a bit decided from a statistic linear in the displacement (a correlation with the
  bit's mark; the paper's votes and any QIM of averaged quantities are of this kind) has an SNR
  of at most E_b / sigma^2 (Cauchy-Schwarz), and is near Gaussian when it sums many vertices;
  an equal split E_b = E' / B is best for the mean accuracy (Q(sqrt(x)) is convex): accuracy
  <= Phi(sqrt(E' / B) / sigma);
* **coded**: the whole payload coded jointly, through Gaussian noise of that variance: Fano's
  inequality with the capacity of the 3N' coordinates, C = 3N' / 2 log2(1 + P / sigma^2), gives
  a bit error rate p with H(p) >= 1 - C / B. This also bounds every uncoded decoder, and holds
  for any detector, blind or not, if the noise is Gaussian;
* the bound printed is the larger (the more permissive) of the two.

What it does not cover: the benchmark's noise is uniform, and for a given variance Gaussian noise
is the hardest; a decoder that knew the host to a fraction of the mark and looked at single
coordinates could use the edges of the uniform distribution and do better. The bound is for
noise of the benchmark's variance, and for detectors that see it through sums over many
vertices, as the paper's and meshmark's do.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import brentq
from scipy.stats import norm

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # bench/common.py

import common  # noqa: E402
from common import command_line, git_revision, machine, now  # noqa: E402
from run import ATTACKS, CROP_AXIS, PAPER_SNR, attack_id  # noqa: E402

MODELS = ["dragon", "horse", "bunny"]
PAYLOADS = [256, 1024]


def binary_entropy(p: float) -> float:
    return 0.0 if p <= 0.0 or p >= 1.0 else -p * math.log2(p) - (1 - p) * math.log2(1 - p)


def accuracy_bound(energy: float, n_coordinates: int, n_bits: int, sigma: float) -> dict:
    """Best mean bit accuracy, uncoded and coded (see the module docstring)."""
    uncoded = float(norm.cdf(math.sqrt(energy / n_bits) / sigma))
    capacity = 0.5 * n_coordinates * math.log2(1.0 + energy / n_coordinates / sigma**2)
    if capacity >= n_bits:
        coded = 1.0
    else:
        floor = 1.0 - capacity / n_bits  # H(p) must be at least this
        coded = 1.0 - brentq(lambda p: binary_entropy(p) - floor, 1e-12, 0.5)
    return {"uncoded": uncoded, "coded": coded, "capacity_bits": capacity,
            "bound": max(uncoded, coded)}  # fmt: skip


def geometry_after(vertices: np.ndarray, steps: list) -> tuple[np.ndarray, float, np.ndarray]:
    """The original after the attack's crop and scale steps (noise is what is bounded): its
    vertices, the fraction kept, and the axis factors."""
    V, kept, factors = vertices, 1.0, np.ones(3)
    for kind, arg in steps:
        if kind == "crop":  # as plugins.attacks.crop: a fraction of the vertices removed
            height = V[:, CROP_AXIS]
            keep = height >= np.quantile(height, arg)
            kept *= keep.mean()
            V = V[keep]
        elif kind == "scale":
            factors = factors * np.asarray(arg, float)
            V = V * np.asarray(arg, float)
    return V, kept, factors


def noise_level(steps: list) -> float | None:
    levels = [arg for kind, arg in steps if kind == "noise"]
    return levels[0] if levels else None


def measured(results: dict, model: str, bits: int, aid: str) -> str:
    """meshmark robust's bit accuracy in that cell, "-" if not measured."""
    job = results.get(f"{model}/{bits}/robust", {})
    row = job.get("attacks", {}).get(aid, {})
    if row.get("accuracy") is None:
        return "-"
    if row.get("erased") == bits:
        return "0 (all erased: no pose read)"
    return f"{100 * row['accuracy']:.1f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=HERE / "results.json")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    results = json.loads(args.results.read_text())["results"] if args.results.exists() else {}
    meshes = {m: common.load_mesh(m).vertices for m in MODELS}  # as bench/paper reads them
    rows, beyond, cells = [], {b: 0 for b in PAYLOADS}, {b: 0 for b in PAYLOADS}
    for table, family, label, steps, paper in ATTACKS:
        level = noise_level(steps)
        if level is None:
            continue
        aid = attack_id(family, label)
        for bits in PAYLOADS:
            for model in MODELS:
                V0 = meshes[model]
                energy = np.sum((V0 - V0.mean(axis=0)) ** 2) * 10 ** (-PAPER_SNR[bits][model] / 10)
                V, kept, factors = geometry_after(V0, steps)
                energy *= kept * float(np.max(factors**2))
                sigma = level * np.linalg.norm(V - V.mean(axis=0), axis=1).mean() / math.sqrt(3)
                b = accuracy_bound(energy, 3 * len(V), bits, sigma)
                over = paper[model] > 100 * b["bound"] + 0.05
                cells[bits] += 1
                beyond[bits] += over
                rows.append((table, aid, bits, model, paper[model], b, over,
                             measured(results, model, bits, aid)))  # fmt: skip
    lines = [
        "# bench/paper: the best a detector could do on the noise attacks, at the paper's SNR",
        "",
        f"- command: `{command_line()}` (from the repository root)",
        f"- date: {now()}; revision {git_revision()}",
        f"- machine: {machine()}",
        f"- models: `{common.models_dir()}` (read as bench/paper reads them); meshmark's "
        f"figures from `{args.results}` (bench/paper/run.py's last run)",
        "- how the bound is computed, and what it does not cover: the docstring of "
        "`bench/paper/bound.py` (mark energy at the paper's Table 2 SNR placed as favourably as "
        "the attack allows; noise of the benchmark's variance; uncoded Phi(sqrt(E/B)/sigma) for "
        "a linear statistic, or coded by Fano with the Gaussian capacity, whichever is larger; "
        "not covered: a non-blind decoder exploiting the edges of the uniform noise).",
        "",
        "Bit accuracy, %: **paper's figure / upper bound / meshmark robust (measured)**; "
        "**over** = the paper's figure is above the bound.",
        "",
        "| table | attack | bits | model | paper | bound (uncoded / coded) | meshmark | |",
        "|---|---|---:|---|---:|---|---:|---|",
    ]
    for table, aid, bits, model, fig, b, over, got_s in rows:
        lines.append(
            f"| {table} | {aid} | {bits} | {model} | {fig:g} | {100 * b['bound']:.1f} "
            f"({100 * b['uncoded']:.1f} / {100 * b['coded']:.1f}) | {got_s} | "
            f"{'**over**' if over else ''} |"
        )
    lines += [""]
    for bits in PAYLOADS:
        lines.append(
            f"- {bits} bits: the paper's figure is above the bound in **{beyond[bits]} of "
            f"{cells[bits]}** noise-bearing cells (of the 66 cells of Tables 4-9)."
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
