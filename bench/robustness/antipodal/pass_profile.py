# ruff: noqa  (a one-off diagnostic kept to reproduce ANTIPODAL_DEFAULT.md's figure as it was run)
"""One statistics pass of the noise bias on bench/speed's 551k bunny, part by part (CPU s, medians of 4;
run from the repository root: MESHMARK_MODELS=/work/shared/models python
bench/robustness/antipodal/pass_profile.py)."""
import sys, time
sys.path.insert(0, "bench"); sys.path.insert(0, "bench/speed"); sys.path.insert(0, "bench/robustness/antipodal")
import numpy as np
import bias_precision as bp
from meshmark.core import api
from meshmark.core.robust.analysis import sample_area
from meshmark.core.robust.cells import statistics
from meshmark.core.robust.embedding import embedding_plan, stored_pose
mesh = bp.load("bunny556k")
an = api.analyze(mesh)
key = api.create_key(an, 64, secret=b"x"*32, target_snr_db=60.0)
plan = embedding_plan(an, key); pose = stored_pose(key); V = an.mesh.vertices
rng = np.random.default_rng(1)
T = {}
def tm(name, f):
    t = time.process_time(); r = f(); T.setdefault(name, []).append(time.process_time() - t); return r
for _ in range(4):
    xi = tm("normal", lambda: rng.standard_normal(V.shape))
    tm("uniform", lambda: rng.uniform(-1, 1, V.shape))
    tm("normal32", lambda: rng.standard_normal(V.shape, dtype=np.float32))
    W = tm("add", lambda: V + xi)
    u = tm("coords", lambda: np.ascontiguousarray(pose.coordinates(W)))
    a = tm("area", lambda: sample_area(u, plan.faces))
    tm("stats", lambda: statistics(u, plan.faces, a, plan.cells))
print({k: round(float(np.median(v)), 4) for k, v in T.items()})
