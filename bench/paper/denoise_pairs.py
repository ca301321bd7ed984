"""How much smoothing the registration's smoothed copy needs (core/registration/denoise.py).

Per model and Table 9 cell (run.py's attacks on the unmarked original), the suspect is
registered on its copy smoothed by 0, and each of ``--pairs`` Taubin step pairs; each
alignment's error is measured on the suspect as it came, as in ``table9_registered.py
--diagnose`` (RMS over the diagonal of the copy's vertices mapped back, against where the crop
left them). Printed as markdown:

    MESHMARK_MODELS=/work/shared/models python bench/paper/denoise_pairs.py --models dragon \
        --shapes blob --seeds 0 --pairs 2,5,10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402
import run  # noqa: E402
from table9_registered import TABLE9, _model  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", default="", help="shared models")
    ap.add_argument("--shapes", default="blob", help="generated shapes")
    ap.add_argument("--seeds", default="0", help="shape seeds")
    ap.add_argument("--pairs", default="2,5,10", help="Taubin step pairs tried besides 0")
    args = ap.parse_args()
    from meshmark.core import registration
    from meshmark.core.metrics import bounding_box_diagonal
    from meshmark.core.registration.denoise import smoothed
    from meshmark.pipeline import registered
    from meshmark.testing import attacks

    pairs = [0] + [int(p) for p in args.pairs.split(",") if p]
    todo = [(m, 0) for m in args.models.split(",") if m]
    todo += [(s, int(x)) for s in args.shapes.split(",") if s for x in args.seeds.split(",")]
    print(f"command: `{common.command_line()}`; revision {common.git_revision()}\n")
    print("| model | seed | cell | " + " | ".join(f"{p} pairs" for p in pairs) + " |")
    print("|---|---|---|" + "---|" * len(pairs))
    for name, seed in todo:
        mesh, _, _ = _model(name, seed)
        diag = bounding_box_diagonal(mesh.vertices)
        reference = registration.Reference.from_bytes(registered.reference_blobs(mesh)[0])
        for _t, _family, label, steps, _p in TABLE9:
            truth = mesh
            for kind, arg in steps:
                if kind == "crop":
                    truth = attacks.crop(truth, arg, axis=run.CROP_AXIS)
            suspect = run.apply_attack(mesh, steps)
            row = []
            for p in pairs:
                features = registered.describe(smoothed(suspect, p) if p else suspect)
                found = [] if features is None else registration.register(reference, features)
                errors = []
                for a in found:
                    M = np.asarray(a.matrix)
                    moved = suspect.vertices @ M[:3, :3].T + M[:3, 3]
                    errors.append(np.sqrt(np.mean(np.sum((moved - truth.vertices) ** 2, 1))) / diag)
                row.append(f"{min(errors):.1e}" if errors else "none")
            shown_seed = "-" if name in common.MODEL_NAMES else seed
            print(f"| {name} | {shown_seed} | {label} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
