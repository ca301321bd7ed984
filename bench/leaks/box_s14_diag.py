"""Session 14: every fit the registration accepts (before ``_kept`` caps them), and every reading
the scan makes in its order, each with its error against the attack's true pose and the owners'
best log10 p, for run.py's cells (same arguments as run.py; cad_s11_diag.py's true pose).

    python bench/leaks/box_s14_diag.py --shapes blob,rounded_box,box --seeds 0 --fixed-keys 1 \
        --only "box s0 b sim + crop 50%"
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import cad_s11_diag as diag  # noqa: E402
import run  # noqa: E402

from meshmark.core import robust  # noqa: E402
from meshmark.core.hashing import owner_codeword  # noqa: E402
from meshmark.core.keys import AssetKey  # noqa: E402
from meshmark.pipeline.scan import _read_analysis_mesh  # noqa: E402

_scan = diag._scan


def scan_file(path, *, settings, repo):
    from meshmark.core import registration
    from meshmark.core.registration import align
    from meshmark.pipeline import registered

    M = diag.STATE["sims"][-1][1]
    if len(diag.STATE["sims"]) > 1 and diag.STATE["sims"][-2][0] == "axes":
        M = M @ diag.STATE["sims"][-2][1]
    T = np.linalg.inv(M)
    asset = diag.STATE["assets"][-2]
    mesh = _read_analysis_mesh(Path(path), settings)
    features = registered.describe(mesh)
    key = AssetKey.from_bytes(repo.open_key(repo.sealed_keys([asset])[asset]))
    blob = repo.open_reference(repo.sealed_references([asset])[asset])
    reference = registration.Reference.from_bytes(blob)
    owners = repo.owners_of_assets([asset])[asset]
    cw = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    S = registered.symmetries(reference)

    def e(A):
        return min(diag.err(reference, s @ A, T) for s in [np.eye(4), *S])

    def e0(A):  # error of this very pose (no symmetry)
        return diag.err(reference, A, T)

    kept = align._kept

    def spy(reference_, fits, max_alignments, suspect):
        print(f"   register: {len(fits)} fits accepted, {max_alignments} kept")
        for fit, axes in sorted(fits, key=lambda f: -f[0].coverage):
            out = align._alignment(reference_, suspect, fit, axes)
            print(f"     fit: err {e(out.matrix):.4f} cov {out.coverage:.2f} "
                  f"ov {out.overlap:.2f} rmse {out.rmse:.4f} {out.model}")
        return kept(reference_, fits, max_alignments, suspect)

    others: list = []
    cands = align._candidates(reference, features, others)
    print("   RANSAC best-of-group starts (support, err, per-axis):",
          [(s_, round(e(m), 3), ax) for s_, m, ax in cands])
    print("   runners-up (support, err), nearest 5:",
          sorted(((round(e(m), 3), s_) for s_, m in others))[:5], "of", len(others))
    near = sorted(others, key=lambda c: e(c[1]))[:3]
    gated = align._gated

    def spy_gate(reference_, suspect_, fit):
        out = gated(reference_, suspect_, fit)
        print(f"     refined runner-up: err {e(np.linalg.inv(fit.map.matrix())):.4f} "
              f"cov {fit.coverage:.2f} rmse(untrimmed) {fit.rmse:.4f} scales "
              f"{np.round(fit.map.scales, 3)} accepted {out is not None}")
        return out

    align._gated = spy_gate
    for support, m in near:
        print(f"   runner-up start err {e(m):.3f} support {support}")
        align.refined(reference, features, [(m, False)])
    align._gated = gated
    align._kept = spy
    n_tests = 2 * registered.MAX_ALIGNMENTS * len(owners)
    for h in registered.readings(asset, blob, mesh, features):
        sc = robust.detect(h.analysis, key, cw, n_tests, in_original_frame=True)
        best = min(sc.items(), key=lambda kv: kv[1].log10_false_alarm)
        print(f"   reading {h.index:2d}: overlap {h.overlap:.2f} best {best[0]} "
              f"log10p {best[1].log10_false_alarm:.2f}")
    align._kept = kept
    # the readings' own poses: recompute the plan to print each pose's error
    alignments = registration.register(reference, features, max_alignments=registered.REGISTERED)
    for i, (a, Mx) in enumerate(registered.poses(reference, alignments)):
        print(f"   pose {i:2d}: err(this pose) {e0(Mx):.4f} err(any sym) {e(Mx):.4f} {a.model}")
    return _scan(path, settings=settings, repo=repo)


run.scan_file = scan_file
if __name__ == "__main__":
    sys.argv[0] = "run.py"
    run.main(sys.argv[1:] + ["--out", "/tmp/leaks14/diag.md"])
