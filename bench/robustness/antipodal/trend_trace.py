# ruff: noqa  (a one-off diagnostic kept to reproduce ANTIPODAL_DEFAULT.md's figure as it was run)
"""The smoothing-trend and bias fits of cell_llr on dragon 64 Laplacian 50 (noise2.py's antipodal keys, seeds
from the command line): per fit, alpha, the sigma^2 ratio, the log-likelihood gain and BIC's
penalty (run from the repository root: MESHMARK_MODELS=/work/shared/models python
bench/robustness/antipodal/trend_trace.py 0 1)."""
import hashlib, sys
sys.path.insert(0, "bench/robustness")
import numpy as np
import noise2
from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.metrics import bit_accuracy
from meshmark.core.robust import informed
orig_fit_trend = informed._fit_trend
log = []
def ft(x, half, area, floor, b):
    r = orig_fit_trend(x, half, area, floor, b)
    base = informed._fit(x, half, area, floor)
    log.append((r[0], r[1] / base[0], r[2] - base[1], 0.5*np.log(len(x)), np.sqrt(base[0])/ (2*np.max(np.abs(half)))))
    return r
informed._fit_trend = ft
model = "dragon"; n_bits = 64
mesh = noise2.load(model); analysis = api.analyze(mesh)
snr = noise2.target_snr(model, n_bits, 60.0, False)
for seed in [int(s) for s in sys.argv[1:]]:
    secret = hashlib.sha256(f"noise2 {model} {n_bits} {seed}".encode()).digest()
    code = owner_codeword(secret, "owner-0", n_bits)
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr, params={"modulation": "antipodal"})
    marked = mesh.with_vertices(api.embed(analysis, key, code, snr).vertices)
    suspect = api.analyze(noise2.attacked("laplacian 50", marked, mesh, seed))
    log.clear()
    soft = api.extract(suspect, key)
    print(seed, "acc", round(bit_accuracy(code, soft.bits, soft.erased), 3))
    for l in log: print("   alpha %.3g sigma2 ratio %.3f dloglik %.1f penalty %.1f sigma/step %.2f" % l)
