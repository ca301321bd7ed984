"""Is the best wrong owner of bench/paper's bunny 256-bit Table 7 cells (10^-2.1, scored as a
colluder with the true owner) chance or a bias? The same job as bench/paper/run.py (the paper's
Table 2 SNR, 20 wrong owners, ``api.detect(..., n_candidates=21)``) under other key secrets: an
exact tail and an honest correction give the best of 20 innocents a corrected p below 1e-2 in
at most about 1 % of keys, and the same owner would not come back key after key.
WANG_MISSES.md has the run.

    python bench/robustness/wrong_owner_draws.py --model bunny --bits 256 --secrets 6
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "paper"))
sys.path.insert(0, str(HERE.parent))

import run as R  # noqa: E402  (bench/paper/run.py)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="bunny")
    ap.add_argument("--bits", type=int, default=256)
    ap.add_argument("--secrets", type=int, default=6)
    args = ap.parse_args(argv)
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword

    mesh = R.common.load_mesh(args.model)
    target = R.PAPER_SNR[args.bits][args.model]
    analysis = api.analyze(mesh, "robust")
    attacks = [("none", []), ("scaling 1.5 Y", [("scale", (1.0, 1.5, 1.0))]),
               ("scaling 0.5X 1.5Y 2.0Z", [("scale", (0.5, 1.5, 2.0))])]  # fmt: skip
    print("| secret | " + " | ".join(a for a, _ in attacks) + " |")
    print("|---|" + "---|" * len(attacks))
    for s in range(args.secrets):
        if s == 0:  # bench/paper/run.py's own secret
            secret = R._secret(args.model, args.bits, "robust")
        else:
            seed = f"wrong_owner_draws {args.model} {args.bits} {s}"
            secret = hashlib.sha256(seed.encode()).digest()
        key = api.create_key(analysis, args.bits, secret=secret, target_snr_db=target)
        owners = [R.CODEWORD_OWNER] + R.WRONG_OWNERS
        cw = {o: owner_codeword(key.secret, o, args.bits) for o in owners}
        marked = mesh.with_vertices(
            api.embed(analysis, key, cw[R.CODEWORD_OWNER], target_snr_db=target).vertices
        )
        cells = []
        for _, steps in attacks:
            sc = api.detect(api.analyze(R.apply_attack(marked, steps), "robust"), key, cw,
                            R.N_CANDIDATES)  # fmt: skip
            lp, w = min((v.log10_false_alarm, o) for o, v in sc.items() if o != R.CODEWORD_OWNER)
            k = len(sc[w].colluders) + 1
            cells.append(f"{-sc[R.CODEWORD_OWNER].log10_false_alarm:.1f} / {-lp + 0.0:.2f} "
                         f"({w}, k={k})")
        print(f"| {'run.py' if s == 0 else s} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
