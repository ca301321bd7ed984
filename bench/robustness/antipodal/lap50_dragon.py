"""Dragon 64 bits seed 0 under Laplacian 50 (noise2.py's secret and copy): the owner's evidence
through detect, and each key's bit accuracy read in the stored pose (no pose search), QIM and
antipodal, to tell a lost pose from a lost mark.

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/lap50_dragon.py [seed]
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import noise2  # noqa: E402


def main() -> int:
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.metrics import bit_accuracy
    from meshmark.core.robust import reading

    seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    model, n_bits = (sys.argv[2] if len(sys.argv) > 2 else "dragon"), 64
    attack = sys.argv[3] if len(sys.argv) > 3 else "laplacian 50"
    mesh = noise2.load(model)
    analysis = api.analyze(mesh)
    snr = noise2.target_snr(model, n_bits, 60.0, False)
    secret = hashlib.sha256(f"noise2 {model} {n_bits} {seed}".encode()).digest()
    owners = {f"owner-{i}": owner_codeword(secret, f"owner-{i}", n_bits) for i in range(10)}
    for params in ({}, {"modulation": "antipodal"}):
        key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr, params=params)
        marked = mesh.with_vertices(api.embed(analysis, key, owners["owner-0"], snr).vertices)
        suspect = api.analyze(noise2.attacked(attack, marked, mesh, seed))
        det = api.detect(suspect, key, owners, len(owners))
        soft = api.extract(suspect, key)  # the stored pose only
        print(params or "qim", "detect -log10 p", round(-det["owner-0"].log10_false_alarm, 2),
              "acc", round(det["owner-0"].bit_accuracy, 3), "| stored pose acc",
              round(bit_accuracy(owners["owner-0"], soft.bits, soft.erased), 3), flush=True)
        _ = reading
    return 0


if __name__ == "__main__":
    sys.exit(main())
