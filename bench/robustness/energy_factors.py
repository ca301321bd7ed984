"""Where the window layout's energy goes, to first order, per model: the world energy a unit
move of every cell's statistic costs under each displacement layout (core/robust/layout.py),
from the plan of a key (no embedding, no attack), and how the statistic's read response
(windows where the moved samples are) compares with its fixed-window gain.

Columns: ``normal/window`` = energy of the normal layout over the window's, summed over the cells
(the tangential part of the window layout's move: canonical normals are not world normals on a
model whose principal variances differ); ``matched/window`` (also the amplitude shaped as the
statistic's weights); ``read/fixed`` the read response over the fixed-window gain of a small
move, regression over cells, per layout (what the fixed-point rounds must make up). Cells the
embedding cannot move under a layout (gain below half of ``cells.MIN_GAIN``) are left out of its
sum.

    python bench/robustness/energy_factors.py --models blob rounded_box horse dragon --bits 64
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def factors(model: str, n_bits: int) -> dict:
    from meshmark.core import kernels
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import embedding, layout
    from meshmark.core.robust.analysis import analyze
    from meshmark.core.robust.cells import MIN_GAIN, measured_gain, statistics
    from meshmark.core.robust.key import key_params, stored_pose, table_and_survey, with_params

    analysis = analyze(load(model))
    secret = hashlib.sha256(f"energy factors {model} {n_bits}".encode()).digest()
    energy, read = {}, {}
    for name in layout.LAYOUTS:
        key = AssetKey(secret, "robust", n_bits, key_params(analysis, n_bits,
                                                            {"displacement": name}))
        table, survey = table_and_survey(analysis, key)
        key = with_params(key, table)
        plan = embedding.embedding_plan(analysis, key, survey)
        cell, amp, direction = plan.move
        delta = 1e-5
        gain = measured_gain(plan.u0, plan.faces, plan.cells, (cell, amp), plan.samples, delta,
                             plan.S0, directions=direction)  # fmt: skip
        inverse = np.linalg.inv(stored_pose(key).frame)
        world = np.sum((direction @ inverse.T) ** 2, axis=1)
        per_cell = np.bincount(cell[cell >= 0], amp[cell >= 0] ** 2, len(gain)) * world
        movable = gain > 0.5 * MIN_GAIN  # as the embedding: the others are not moved
        energy[name] = float(np.sum(per_cell[movable] / gain[movable] ** 2))
        sign = np.random.default_rng(0).choice([-1.0, 1.0], len(gain))
        u = kernels.normal_move(plan.u0, sign * delta, cell, amp, direction)
        response = (statistics(u, plan.faces, plan.area, plan.cells)[1] - plan.S0) / (sign * delta)
        read[name] = float(np.sum(response * gain) / np.sum(gain**2))
    return {"model": model, "bits": n_bits,
            "normal/window": energy["normal"] / energy["window"],
            "matched/window": energy["matched"] / energy["window"],
            **{f"read/fixed {k}": v for k, v in read.items()}}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["blob", "rounded_box", "horse", "dragon"])
    parser.add_argument("--bits", nargs="+", type=int, default=[64])
    args = parser.parse_args(argv)
    rows = [factors(m, b) for m in args.models for b in args.bits]
    keys = [k for k in rows[0] if k not in ("model", "bits")]
    print(f"- command: `{common.command_line()}`; revision {common.git_revision()}")
    print("\n| model | bits | " + " | ".join(keys) + " |")
    print("|---|---:|" + "---:|" * len(keys))
    for r in rows:
        print(f"| {r['model']} | {r['bits']} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
