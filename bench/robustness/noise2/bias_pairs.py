"""Antithetic pairs of the stored noise bias (bench/robustness/NOISE2.md, section 5): 3 antipodal
keys of MODEL at BITS and SNR, each copy under 2 draws of 2 % noise, read by the key with its bias
of 6 pairs and by the same key given a bias of 24; owner -log10 p (10 owners).

    python bench/robustness/noise2/bias_pairs.py bunny 64 61.39
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import common  # noqa: E402


def main() -> int:
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import informed
    from meshmark.core.robust.analysis import own
    from meshmark.core.robust.embedding import embedding_plan
    from meshmark.core.robust.key import stored_pose
    from meshmark.testing import attacks, shapes

    model, bits, snr = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    mesh = shapes.blob(subdivisions=5) if model == "blob" else common.load_mesh(model)
    analysis = api.analyze(mesh)
    res: dict[str, list[float]] = {}
    for seed in range(3):
        secret = hashlib.sha256(f"noise2 {model} {bits} {seed}".encode()).digest()
        informed.BIAS_PAIRS = 6
        key = api.create_key(analysis, bits, secret=secret, target_snr_db=snr,
                             params={"modulation": "antipodal"})  # fmt: skip
        owners = {f"o{i}": owner_codeword(key.secret, f"o{i}", bits) for i in range(10)}
        marked = mesh.with_vertices(api.embed(analysis, key, owners["o0"], snr).vertices)
        plan = embedding_plan(own(analysis), key)
        keys = {"6": key}
        informed.BIAS_PAIRS = 24
        bias = informed.noise_bias(mesh.vertices, plan.faces, stored_pose(key), plan.cells,
                                   plan.S0)  # fmt: skip
        keys["24"] = AssetKey(key.secret, key.profile, key.n_bits,
                              {**key.params, **informed.bias_param(bias)})  # fmt: skip
        for d in range(2):
            suspect = api.analyze(attacks.add_noise(marked, 0.02, seed=3000 + 10 * seed + d))
            for name, k in keys.items():
                det = api.detect(suspect, k, owners, 10)
                res.setdefault(name, []).append(-det["o0"].log10_false_alarm)
    for name, v in res.items():
        print(model, bits, "pairs", name, f"mean {np.mean(v):.2f}", np.round(v, 1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
