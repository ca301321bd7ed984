"""The single-pair noise-bias estimator's variance with Gaussian, uniform and Rademacher (+-sigma
per coordinate) noise of the same variance: R(1) of bias_precision.py for each kind, on the same
keys and attack draws (a variance-reduction check: the mean shift depends on the noise's
variance to second order; the kinds differ in how much the estimate fluctuates).

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/bias_noise_kind.py
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bias_precision as bp  # noqa: E402
import numpy as np  # noqa: E402


def one_pair(V, faces, pose, cells, S0, kind: str, rng) -> np.ndarray:
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import sample_area
    from meshmark.core.robust.cells import statistics

    radius = float(np.linalg.norm(V - V.mean(axis=0), axis=1).mean())
    sigma = informed.BIAS_LEVEL * radius / np.sqrt(3)
    if kind == "gaussian":
        xi = rng.standard_normal(V.shape) * sigma
    elif kind == "uniform":
        xi = rng.uniform(-np.sqrt(3) * sigma, np.sqrt(3) * sigma, V.shape)
    else:
        xi = np.where(rng.random(V.shape) < 0.5, -sigma, sigma)
    total = np.zeros(len(S0))
    for sign in (1.0, -1.0):
        u = np.ascontiguousarray(pose.coordinates(V + sign * xi))
        total += statistics(u, faces, sample_area(u, faces), cells)[1] - S0
    return total / 2


def main() -> int:
    from meshmark.core import api
    from meshmark.core.robust.analysis import sample_area
    from meshmark.core.robust.cells import statistics
    from meshmark.core.robust.embedding import embedding_plan, stored_pose
    from meshmark.testing import attacks

    models = sys.argv[1:] or ["blob", "bunny", "dragon"]
    print("| model | bits | R(1) gaussian | uniform | rademacher | alpha g / u / r |")
    print("|---|---:|---:|---:|---:|---|")
    for model in models:
        mesh = bp.load(model)
        analysis = api.analyze(mesh)
        for n_bits in (64, 256):
            secret = hashlib.sha256(f"bias-precision {model} {n_bits}".encode()).digest()
            key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=60.0,
                                 params={"modulation": "antipodal"})  # fmt: skip
            plan = embedding_plan(analysis, key)
            pose, V = stored_pose(key), analysis.mesh.vertices
            W0 = statistics(plan.u0, plan.faces, plan.area, plan.cells)[0]
            least = float(key.params["reference_cell_area"]) * float(key.params["min_cell_weight"])
            usable = least <= W0
            shifts = []
            for k in range(8):
                noisy = attacks.add_noise(mesh, 0.02, seed=500 + k).vertices
                u = np.ascontiguousarray(pose.coordinates(noisy))
                S = statistics(u, plan.faces, sample_area(u, plan.faces), plan.cells)[1]
                shifts.append(S - plan.S0)
            shifts = np.array(shifts)
            m, var_att = shifts.mean(axis=0), shifts.var(axis=0, ddof=1)
            ok = usable & (var_att > 0)
            out, alphas = [], []
            for kind in ("gaussian", "uniform", "rademacher"):
                rng = np.random.default_rng(11)
                ones = np.array([one_pair(V, plan.faces, pose, plan.cells, plan.S0, kind, rng)
                                 for _ in range(10)])  # fmt: skip
                b = ones.mean(axis=0)
                alpha = float(np.sum(m[ok] * b[ok]) / np.sum(b[ok] ** 2))
                out.append(float(np.median(alpha**2 * ones.var(axis=0, ddof=1)[ok] / var_att[ok])))
                alphas.append(alpha)
            print(f"| {model} | {n_bits} | {out[0]:.3f} | {out[1]:.3f} | {out[2]:.3f} | "
                  + " / ".join(f"{a:.2f}" for a in alphas) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
