# ruff: noqa  (a diagnostic script, kept as it was run: bench/robustness/NOISE2_S12.md)
"""Per pose hypothesis: mean |z|, sum z^2 and the owner's -log10 p (one candidate), noisy,
unmarked and smoothed copies: how clearly the confidence picks the pose the mark is read in.

    python bench/robustness/noise2_s12/perpose.py blob rounded_box bunny dragon
"""

import hashlib
import sys

sys.path.insert(0, "bench")
sys.path.insert(0, "bench/robustness")
import numpy as np
from noise2_s12_headroom import load

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust.analysis import own
from meshmark.core.robust.key import read_key
from meshmark.core.robust.reading import extract_all
from meshmark.core.statistics import score
from meshmark.testing import attacks

for model in sys.argv[1:]:
    mesh = load(model)
    an = api.analyze(mesh)
    key = read_key(
        api.create_key(
            an,
            64,
            secret=hashlib.sha256(f"noise2_s12 {model} 64 0".encode()).digest(),
            target_snr_db=60,
        )
    )
    code = owner_codeword(key.secret, "owner-0", 64)
    marked = mesh.with_vertices(api.embed(an, key, code, target_snr_db=60).vertices)
    for name, s in [
        ("noise2", attacks.add_noise(marked, 0.02, seed=1)),
        ("noise1", attacks.add_noise(marked, 0.01, seed=1)),
        ("unmarked-noise2", attacks.add_noise(mesh, 0.02, seed=1)),
        ("unmarked", mesh),
        ("lap30", attacks.laplacian_smooth(marked, 30)),
    ]:
        for pname, soft in extract_all(own(api.analyze(s)), key):
            print(
                model,
                name,
                pname,
                f"mean|z| {np.mean(np.abs(soft.z)):.2f} sum z^2 {np.sum(soft.z**2):.1f} owner {-score(soft, code, 1).log10_false_alarm:.2f}",
            )
