"""The best owner -log10 p the product's score could give at the information bound: per model,
payload and noise level, the bound's whole-codeword deflection D = sqrt(E) / sigma
(bench/paper/BOUND.md's uncoded bound; E the mark's energy at the SNR, sigma the noise's
per-coordinate deviation), spread evenly over the bits as consistent Gaussian LLRs
(L_b ~ N(+-m, 2m), m = 2 D^2 / bits), scored by meshmark.core.statistics.score (exact given
|z|: the mark's own spread counts in its null) over ``--trials`` codewords, less
log10(owners x the model's pose count) (the scan's correction). SNR: the paper's Table 2 for the
shared models (64 bits as 256), 60 dB for the generated shape.

    python bench/robustness/noise2_ceiling.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "paper"))

import common  # noqa: E402


def main(argv=None) -> int:
    from run import PAPER_SNR

    from meshmark.core import api
    from meshmark.core.robust import pose_count
    from meshmark.core.robust.analysis import own
    from meshmark.core.statistics import SoftBits, score
    from meshmark.testing import shapes

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["blob", "horse", "dragon", "bunny"])
    parser.add_argument("--trials", type=int, default=400)
    parser.add_argument("--owners", type=int, default=10)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    lines = ["| model | bits | noise | SNR dB | poses | bound D | ceiling -log10 p (median / "
             "10th percentile) | less the scan's correction |",
             "|---|---:|---:|---:|---:|---:|---|---:|"]  # fmt: skip
    for name in args.models:
        mesh = shapes.blob(subdivisions=5) if name == "blob" else common.load_mesh(name)
        poses = pose_count(own(api.analyze(mesh)))
        V = mesh.vertices
        radius = float(np.linalg.norm(V - V.mean(axis=0), axis=1).mean())
        for bits in (64, 256):
            snr = PAPER_SNR[bits].get(name, 60.0)
            energy = float(np.sum((V - V.mean(axis=0)) ** 2)) * 10 ** (-snr / 10)
            for level in (0.01, 0.02):
                D = np.sqrt(energy) / (level * radius / np.sqrt(3))
                m = 2 * D**2 / bits
                got = []
                for _ in range(args.trials):
                    code = rng.random(bits) < 0.5
                    L = np.where(code, m, -m) + rng.standard_normal(bits) * np.sqrt(2 * m)
                    soft = SoftBits(L / 2, np.zeros(bits, bool), np.ones(bits, np.int64))
                    got.append(-score(soft, code, 1).log10_false_alarm)
                med, p10 = float(np.median(got)), float(np.percentile(got, 10))
                lines.append(f"| {name} | {bits} | {100 * level:g} % | {snr:.2f} | {poses} | "
                             f"{D:.2f} | {med:.1f} / {p10:.1f} | "
                             f"{med - np.log10(args.owners * poses):.1f} |")  # fmt: skip
    print(f"- command: `{common.command_line()}`; date {common.now()}; {common.machine()}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
