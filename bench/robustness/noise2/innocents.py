"""Innocent draws on antipodal copies of a shared model under noise (bench/robustness/NOISE2.md,
section 6): SEEDS keys of MODEL at BITS and SNR (noise2.py's secrets), owner 0's copy under 2 %
noise (noise2.py's draw), 1,500 random codewords each scored by the product's detect
(n_candidates 1, colluder hypotheses as shipped: the owners are owner 0..9 and the random ones);
the share at or below 0.1, 0.01, 0.001 and the smallest p.

    python bench/robustness/noise2/innocents.py horse 256 57.06 3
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
    from meshmark.testing import attacks

    model, bits, snr, seeds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    mesh = common.load_mesh(model)
    analysis = api.analyze(mesh)
    rng = np.random.default_rng(20261225)
    p = []
    for seed in range(seeds):
        secret = hashlib.sha256(f"noise2 {model} {bits} {seed}".encode()).digest()
        key = api.create_key(analysis, bits, secret=secret, target_snr_db=snr,
                             params={"modulation": "antipodal"})  # fmt: skip
        owners = {f"owner-{i}": owner_codeword(key.secret, f"owner-{i}", bits) for i in range(10)}
        marked = mesh.with_vertices(api.embed(analysis, key, owners["owner-0"], snr).vertices)
        suspect = api.analyze(attacks.add_noise(marked, 0.02, seed=2009 + seed))
        codewords = {**owners, **{f"w{i}": rng.random(bits) < 0.5 for i in range(1500)}}
        scores = api.detect(suspect, key, codewords, n_candidates=1)
        p += [s.false_alarm_probability for o, s in scores.items() if o.startswith("w")]
    p = np.array(p)
    print(f"{model} {bits} bits, {seeds} keys, {len(p)} innocent draws: "
          + ", ".join(f"<= {lv}: {np.mean(p <= lv):.4f}" for lv in (0.1, 0.01, 0.001))
          + f", smallest {p.min():.2e}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
