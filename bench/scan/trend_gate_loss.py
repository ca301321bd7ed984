"""What the Taubin-trend reading's lean gate (``reading.TREND_LEAN``, commit 3c1fa10 of
wip14-crawl14 only: not kept) loses: a rounded box (``rounded_box(5, exponent=9)``) marked for
one of 10 owners, 200 of MeshLab's Taubin steps, keys from fixed secrets 3..10, each scored by
``robust.detect`` (10 owners, early stop at 1e-6, as the scan) with the gate off and on; with
``--why``, each pose's gate decision for the copies the gate loses (the guilty owner's and the
best owner's uncorrected single-owner log10 p). bench/scan/CRAWL_S14.md has the run.

    python bench/scan/trend_gate_loss.py [--secrets 3-10] [--why]
"""

from __future__ import annotations

import argparse

import numpy as np

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.core.robust import reading
from meshmark.testing import attacks
from meshmark.testing.shapes import rounded_box

OWNERS = [f"owner-{i}" for i in range(10)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--secrets", default="3-10")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--why", action="store_true")
    args = ap.parse_args()
    lo, hi = map(int, args.secrets.split("-"))
    mesh = rounded_box(5, exponent=9.0)
    analysis = api.analyze(mesh)
    lean, real = reading.TREND_LEAN, reading.trend_leans
    for secret in range(lo, hi + 1):
        key = api.create_key(analysis, secret=bytes([secret]) * 32)
        codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in OWNERS}
        for guilty in (1, 2):
            marked = api.embed(analysis, key, codewords[OWNERS[guilty]]).vertices
            copy = Mesh.from_arrays(np.asarray(marked), np.asarray(mesh.faces))
            suspect = api.analyze(attacks.taubin_smooth(copy, args.steps))
            out = []
            for gate in (None, lean):
                reading.TREND_LEAN = gate
                got = robust.detect(suspect, key, codewords, len(OWNERS), stop_below=1e-6)
                out.append(got[OWNERS[guilty]].log10_false_alarm + 0.0)
            reading.TREND_LEAN = lean
            print(f"secret {secret} owner {guilty}: guilty log10 p gate off {out[0]:.2f}, "
                  f"on {out[1]:.2f}", flush=True)
            if args.why and out[0] <= -6 < out[1]:

                def traced(singles, g=guilty):
                    best = min(s.log10_false_alarm for s in singles)
                    print(f"  pose: guilty {singles[g].log10_false_alarm:.2f}, best {best:.2f}, "
                          f"x {len(singles)} owners {best + np.log10(len(singles)):.2f}: "
                          f"read {real(singles)}")
                    return real(singles)

                reading.trend_leans = traced
                robust.detect(suspect, key, codewords, len(OWNERS), stop_below=1e-6)
                reading.trend_leans = real


if __name__ == "__main__":
    main()
