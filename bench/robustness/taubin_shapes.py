"""Heavier Taubin smoothing than the Wang benchmark's 10 MeshLab steps, on generated shapes: the
owner's and the best innocent's -log10 p of ``robust.detect`` (3 owners, no early stop) with and
without the Taubin-trend reading hypothesis (``reading.TAUBIN_TREND``), on a 64-bit key of a
blob (2,562 vertices) and of the rounded box (default size), Taubin 10 / 30 / 60 / 150 steps,
with and without 0.4 % noise after it. TAUBIN_TREND.md has the run.

    nice -n 10 python bench/robustness/taubin_shapes.py
"""

from __future__ import annotations

from meshmark.core import api, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import reading
from meshmark.testing import attacks
from meshmark.testing.shapes import blob, rounded_box

OWNERS = ("alice", "bob", "carol")


def main() -> int:
    print("| shape | Taubin steps | noise after | before: owner / wrong | after: owner / wrong |")
    print("|---|---|---|---|---|")
    shapes = (("blob", lambda: blob(subdivisions=4, seed=3)), ("rounded_box", rounded_box))
    for shape, make in shapes:
        mesh = make()
        analysis = api.analyze(mesh)
        key = api.create_key(analysis, 64, secret=b"\x07" * 32)
        codewords = {o: owner_codeword(key.secret, o, 64) for o in OWNERS}
        marked = mesh.with_vertices(api.embed(analysis, key, codewords["alice"]).vertices)
        for steps in (10, 30, 60, 150):
            for noise in (0.0, 0.004):
                suspect = attacks.taubin_smooth(marked, steps)
                if noise:
                    suspect = attacks.add_noise(suspect, noise, seed=1)
                suspect_analysis = api.analyze(suspect)
                cells = []
                for flag in (False, True):
                    reading.TAUBIN_TREND = flag
                    s = robust.detect(suspect_analysis, key, codewords, len(OWNERS))
                    cells.append(f"{-s['alice'].log10_false_alarm + 0.0:.2f} / "
                                 f"{max(-s[o].log10_false_alarm + 0.0 for o in OWNERS[1:]):.2f}")
                reading.TAUBIN_TREND = True
                print(f"| {shape} | {steps} | {noise:.1%} | {cells[0]} | {cells[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
