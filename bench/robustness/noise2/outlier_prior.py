"""The informed reading's outlier prior (core/robust/informed.py OUTLIER) at 2 % noise and 90 %
simplification (bench/robustness/NOISE2.md, section 5): 3 antipodal keys of MODEL at BITS and
SNR, one noise draw (seed 3000 + key) and one simplification each, read with OUTLIER 0.1 (as
shipped), 0.03 and 0.01; owner -log10 p (10 owners).

    python bench/robustness/noise2/outlier_prior.py bunny 64 61.39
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
    from meshmark.core.robust import informed
    from meshmark.testing import attacks

    model, bits, snr = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    mesh = common.load_mesh(model)
    analysis = api.analyze(mesh)
    res: dict[tuple[str, float], list[float]] = {}
    for seed in range(3):
        secret = hashlib.sha256(f"noise2 {model} {bits} {seed}".encode()).digest()
        key = api.create_key(analysis, bits, secret=secret, target_snr_db=snr,
                             params={"modulation": "antipodal"})  # fmt: skip
        owners = {f"o{i}": owner_codeword(key.secret, f"o{i}", bits) for i in range(10)}
        marked = mesh.with_vertices(api.embed(analysis, key, owners["o0"], snr).vertices)
        for name, suspect in (("noise 2 %", attacks.add_noise(marked, 0.02, seed=3000 + seed)),
                              ("simplify 90 %", attacks.simplify(marked, 0.9))):  # fmt: skip
            read = api.analyze(suspect)
            for prior in (0.1, 0.03, 0.01):
                informed.OUTLIER = prior
                det = api.detect(read, key, owners, 10)
                res.setdefault((name, prior), []).append(-det["o0"].log10_false_alarm)
            informed.OUTLIER = 0.1
    for (name, prior), v in res.items():
        print(model, bits, name, prior, f"{np.mean(v):.2f}", np.round(v, 1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
