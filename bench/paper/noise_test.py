"""When the scan registers a suspect's smoothed copy: ``denoise.noise_correlation`` on clean,
noisy, simplified and Table 9 copies of generated shapes and the shared models.

The smoothed copy (``core/registration/denoise.py``) is registered for a suspect that registers
nowhere only when its neighbouring vertices' normal offsets anti-correlate (per-vertex noise
outweighs the surface's own detail: the sign alone); this script shows where each kind of copy
falls, and what a clean file that registers nowhere costs with and without the retry.

    MESHMARK_MODELS=/work/shared/models python bench/paper/noise_test.py
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()


NOISE = (0.001, 0.003, 0.005, 0.01, 0.02)


def _shapes(with_models: bool) -> list:
    from meshmark.testing import shapes

    out = [("blob s0", shapes.blob(seed=0)), ("blob s5", shapes.blob(seed=5)),
           ("blob(4) s9", shapes.blob(subdivisions=4, seed=9)),
           ("rounded_box", shapes.rounded_box()), ("box(40)", shapes.box(divisions=40)),
           ("icosphere(5)", shapes.icosphere(5)), ("l_bracket", shapes.l_bracket()),
           ("stepped_block", shapes.stepped_block()), ("tube", shapes.tube()),
           ("extruded_polygon", shapes.extruded_polygon())]  # fmt: skip
    if with_models:
        out += [(name, common.load_mesh(name)) for name in common.MODEL_NAMES]
    return out


def _retry_cost(seeds: list[int]) -> list[tuple[int, float, float, bool]]:
    """(seed, CPU s with the noise test, CPU s always retrying, looks noisy) for a clean blob
    never registered, against four references."""
    from meshmark.pipeline import registered
    from meshmark.testing import shapes

    refs = [registered.reference_blobs(shapes.blob(seed=s))[0] for s in (1, 2, 3)]
    refs.append(registered.reference_blobs(shapes.rounded_box())[0])
    rows = []
    test = registered.looks_noisy
    for seed in seeds:
        suspect = shapes.blob(seed=100 + seed)
        times = []
        for always in (False, True, False):
            registered.looks_noisy = (lambda m, f: True) if always else test
            features = registered.describe(suspect)
            t = time.process_time()
            for r in refs:
                registered.hypotheses("a", r, suspect, features)
            times.append(time.process_time() - t)
        registered.looks_noisy = test
        rows.append((seed, times[2], times[1], test(suspect, registered.describe(suspect))))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", action="store_true", default=bool(os.environ.get(
        "MESHMARK_MODELS")), help="also bunny, horse, dragon (default: MESHMARK_MODELS is set)")
    parser.add_argument("--out", type=Path, default=HERE / "NOISE_TEST.md")
    args = parser.parse_args(argv)
    import run  # bench/paper/run.py: Table 9's attacks

    from meshmark.core.registration.denoise import noise_correlation
    from meshmark.testing import attacks

    lines = ["# When the scan registers a suspect's smoothed copy (`noise_test.py`)", "",
             f"- command: `{common.command_line()}`",
             f"- date: {common.now()}; revision {common.git_revision()}; {common.machine()}",
             "- `denoise.noise_correlation` (the smoothed copy is tried for a suspect that "
             "registers nowhere when it is below 0); noise: `attacks.add_noise` (uniform, of the "
             "mean radius, seed 1); simplified: 50 % (MeshLab); Table 9: run.py's attacks", "",
             "| shape | vertices | clean | " + " | ".join(f"{100 * x:g} %" for x in NOISE)
             + " | simplified 50 % | Laplacian 10 |",
             "|---|---:|---:|" + "---:|" * (len(NOISE) + 2)]
    shapes = _shapes(args.models)
    for name, mesh in shapes:
        row = [noise_correlation(mesh)]
        row += [noise_correlation(attacks.add_noise(mesh, x, seed=1)) for x in NOISE]
        row += [noise_correlation(attacks.simplify(mesh, 0.5)),
                noise_correlation(attacks.laplacian_smooth(mesh, 10))]
        lines.append(f"| {name} | {mesh.n_vertices:,} | " + " | ".join(f"{x:+.2f}" for x in row)
                     + " |")
        print(lines[-1], flush=True)
    table9 = [a for a in run.ATTACKS if a[0] == "Table 9"]
    lines += ["", "Table 9's copies (crop, axis scaling, noise):", "",
              "| shape | " + " | ".join(a[2] for a in table9) + " |",
              "|---|" + "---:|" * len(table9)]
    for name, mesh in shapes:
        if name.startswith(("blob s", "bunny", "horse", "dragon")):
            vals = [noise_correlation(run.apply_attack(mesh, a[3])) for a in table9]
            lines.append(f"| {name} | " + " | ".join(f"{x:+.2f}" for x in vals) + " |")
    lines += ["", "A clean blob never registered, against four references (process CPU s of "
              "`registered.hypotheses`, warm):", "",
              "| suspect seed | with the noise test | always retrying | looks noisy |",
              "|---:|---:|---:|---|"]
    for seed, with_test, always, noisy in _retry_cost([1, 2, 3]):
        lines.append(f"| {100 + seed} | {with_test:.2f} | {always:.2f} | {noisy} |")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
