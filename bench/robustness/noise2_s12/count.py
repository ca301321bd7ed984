# ruff: noqa  (a diagnostic script, kept as it was run: bench/robustness/NOISE2_S12.md)
"""Which pose hypotheses a suspect reads (the gates) against pose_count, per attack.

python bench/robustness/noise2_s12/count.py blob rounded_box bunny dragon horse
"""

import hashlib
import sys

sys.path.insert(0, "bench")
sys.path.insert(0, "bench/robustness")
from noise2_s12_headroom import load

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust.analysis import own
from meshmark.core.robust.cells import reader_of
from meshmark.core.robust.key import read_key
from meshmark.core.robust.poses import pose_count, pose_hypotheses
from meshmark.testing import attacks

for model in sys.argv[1:]:
    mesh = load(model)
    an = api.analyze(mesh)
    key = read_key(
        api.create_key(an, 64, secret=hashlib.sha256(model.encode()).digest(), target_snr_db=60)
    )
    code = owner_codeword(key.secret, "owner-0", 64)
    marked = mesh.with_vertices(api.embed(an, key, code, target_snr_db=60).vertices)
    for name, s in [
        ("none", marked),
        ("noise2", attacks.add_noise(marked, 0.02, seed=1)),
        ("noise1", attacks.add_noise(marked, 0.01, seed=1)),
        ("simp90", attacks.simplify(marked, 0.9)),
        ("lap30", attacks.laplacian_smooth(marked, 30)),
        ("unmarked", mesh),
    ]:
        a = own(api.analyze(s))
        names = [h[0] for h in pose_hypotheses(a, key, reader_of(key))]
        print(model, name, pose_count(a), names)
