# ruff: noqa  (a diagnostic script, kept as it was run: bench/robustness/NOISE2_S12.md)
"""The product's in-place soft bits after uniform noise, with the owner's codeword, for
weights.py (5 models x seeds 0-3 x 6 draws; keys as noise2_s12_headroom.py's).

    python bench/robustness/noise2_s12/collect.py 0.02 64 /tmp/z64.pkl   # from the repository root
"""

import hashlib
import pickle
import sys

sys.path.insert(0, "bench")
sys.path.insert(0, "bench/robustness")
import numpy as np
from noise2_s12_headroom import load

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust.analysis import c_order
from meshmark.core.robust.cells import reader_of
from meshmark.core.robust.key import read_key, stored_pose
from meshmark.core.robust.reading import read_pose
from meshmark.testing import attacks

out = []
level = float(sys.argv[1])
bits = int(sys.argv[2])
for model in ["blob", "rounded_box", "bunny", "dragon", "horse"]:
    mesh = load(model)
    an = api.analyze(mesh)
    faces = c_order(mesh.faces)
    for seed in range(4):
        key = read_key(
            api.create_key(
                an,
                bits,
                secret=hashlib.sha256(f"noise2_s12 {model} {bits} {seed}".encode()).digest(),
                target_snr_db=60,
            )
        )
        code = owner_codeword(key.secret, "owner-0", bits)
        marked = mesh.with_vertices(api.embed(an, key, code, target_snr_db=60).vertices)
        reader = reader_of(key)
        pose = stored_pose(key)
        for d in range(6):
            s = attacks.add_noise(marked, level, seed=3000 + 100 * seed + d)
            u = np.ascontiguousarray(pose.coordinates(s.vertices))
            soft = read_pose(u, faces, key, reader)
            out.append((model, seed, d, soft.z.copy(), soft.erased.copy(), np.asarray(code, bool)))
    print(model, flush=True)
pickle.dump(out, open(sys.argv[3], "wb"))
