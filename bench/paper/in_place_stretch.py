"""Crops stretched in place, beyond Table 9's: does the registration find them (issue 9)?

Table 9 crops along +x and scales about the origin along x, y, z. Here, per model and trial, a
copy of the unmarked original is cropped by a random plane (30 % or 50 % of the vertices gone),
scaled along x, y, z by random factors (log-uniform in 0.5-2, about a random point within a
radius of the centroid), optionally noised (0.5 % of the radius, uniform), and, in the last
variant, re-posed by a random similarity (the limit of the in-place starts). Each is registered
(``registered.describe`` + ``registration.register``, then ``align.register_in_place`` when
that found nothing) with and without the in-place starts (``align._in_place_starts`` patched
out in this process only); an alignment is right when the
copy's vertices mapped back lie within 1e-2 of the diagonal (RMS) of where the crop left them,
up to one of the original's self-symmetries (``Reference.symmetries``: a box's alignment turned
by its symmetry reads the same).

    MESHMARK_MODELS=/work/shared/models python bench/paper/in_place_stretch.py \
        --models bunny,dragon,horse --shapes blob,rounded_box,box --seeds 0,1 --trials 2
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

RIGHT = 1e-2  # RMS error over the diagonal below which an alignment is the right one
VARIANTS = ("in place", "in place + noise 0.5 %", "re-posed")


def _shape(name: str, seed: int):
    from meshmark.testing import shapes

    if name in common.MODEL_NAMES:
        return common.load_mesh(name)
    if name == "blob":
        return shapes.blob(seed=seed)
    if name == "rounded_box":
        return shapes.rounded_box()
    if name == "box":
        return shapes.box()
    raise SystemExit(f"unknown shape {name!r}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", default="", help="shared models")
    ap.add_argument("--shapes", default="blob,rounded_box,box", help="generated shapes")
    ap.add_argument("--seeds", default="0,1", help="shape seeds (blob) and trial seeds")
    ap.add_argument("--trials", type=int, default=2, help="random crops per model and seed")
    args = ap.parse_args()
    from meshmark.core import registration
    from meshmark.core.metrics import bounding_box_diagonal
    from meshmark.core.registration import align
    from meshmark.core.registration.sampling import rms_radius
    from meshmark.pipeline import registered
    from meshmark.testing import attacks

    seeds = [int(s) for s in args.seeds.split(",") if s]
    todo = [(m, 0) for m in args.models.split(",") if m]
    todo += [(s, x) for s in args.shapes.split(",") if s for x in seeds]
    print(f"command: `{common.command_line()}`; revision {common.git_revision()}; "
          f"{common.now()}; {common.machine()}\n")  # fmt: skip
    print("| model | seed | trial | crop | scales | variant | without | with | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    found = {v: [0, 0, 0] for v in VARIANTS}  # without, with, cases
    original = align._in_place_starts
    for name, seed in todo:
        mesh = _shape(name, seed)
        diag = bounding_box_diagonal(mesh.vertices)
        centre, radius = rms_radius(mesh.vertices)
        reference = registration.Reference.from_bytes(registered.reference_blobs(mesh)[0])
        sym = np.zeros((0, 4, 4)) if reference.symmetries is None else reference.symmetries
        sym = np.asarray(sym, np.float64).reshape(-1, 4, 4)
        selves = [np.eye(4)] + [m for S in sym for m in (S, np.linalg.inv(S))]
        for trial in range(args.trials):
            rng = np.random.default_rng([seed, trial, 2026])
            direction = rng.normal(size=3)
            fraction = (0.3, 0.5)[trial % 2]
            truth = attacks.crop(mesh, fraction, axis=direction / np.linalg.norm(direction))
            scales = np.exp(rng.uniform(np.log(0.5), np.log(2.0), 3))
            about = centre + rng.normal(size=3) * 0.3 * radius
            stretched = truth.with_vertices((truth.vertices - about) * scales + about)
            q, r = np.linalg.qr(rng.normal(size=(3, 3)))
            q = q * np.sign(np.diag(r))
            q[:, 0] *= np.sign(np.linalg.det(q))
            posed = stretched.with_vertices(1.7 * stretched.vertices @ q.T + 10 * radius)
            copies = {VARIANTS[0]: stretched,
                      VARIANTS[1]: attacks.add_noise(stretched, 0.005, seed=trial),
                      VARIANTS[2]: posed}  # fmt: skip
            for variant, suspect in copies.items():
                t = time.perf_counter()
                features = registered.describe(suspect)
                cells = []
                for patched in (True, False):
                    align._in_place_starts = (lambda r, s: []) if patched else original
                    try:
                        alignments = [] if features is None else (
                            registration.register(reference, features,
                                                  max_alignments=registered.REGISTERED)
                            or align.register_in_place(reference, features,
                                                       max_alignments=registered.REGISTERED))
                    finally:
                        align._in_place_starts = original
                    errors = []
                    for a in alignments:
                        for T in selves:
                            M = T @ np.asarray(a.matrix)
                            moved = suspect.vertices @ M[:3, :3].T + M[:3, 3]
                            errors.append(float(np.sqrt(np.mean(np.sum(
                                (moved - truth.vertices) ** 2, axis=1))) / diag))  # fmt: skip
                    best = min(errors, default=None)
                    cells.append("none" if best is None else f"{best:.1e}")
                    found[variant][0 if patched else 1] += best is not None and best < RIGHT
                found[variant][2] += 1
                print(f"| {name} | {seed} | {trial} | {int(fraction * 100)} % | "
                      f"{' '.join(f'{s:.2f}' for s in scales)} | {variant} | {cells[0]} | "
                      f"{cells[1]} | {time.perf_counter() - t:.0f} |", flush=True)  # fmt: skip
    print()
    for variant, (without, with_, cases) in found.items():
        print(f"- {variant}: right alignment in {without} of {cases} without the in-place "
              f"starts, {with_} of {cases} with them")  # fmt: skip


if __name__ == "__main__":
    main()
