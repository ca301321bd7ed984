"""CPU cost of the quantisation variance (meshmark.core.robust.quantisation) in ``api.detect``:
on generated 10k-vertex shapes (rounded_box(5), blob(5)) marked at 64 bits, a 7-bit quantised
copy (on a grid: the extra statistics pass and cell_variance in every pose) and a noised copy
(no grid: the detector's np.unique alone), each read with ``quantisation.ENABLED`` off and on,
interleaved, ``--repeats`` times, fresh analyses (the grid is made once per analysis, as a scan
makes it). Medians of CPU seconds (process time) per detect.

    python bench/robustness/quant_variance_cost.py --repeats 5
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust import quantisation
    from meshmark.testing import attacks
    from meshmark.testing.shapes import blob, rounded_box

    print("| suspect | vertices | grid | detect CPU s off | on | on / off | grid detector s |")
    print("|---|---|---|---|---|---|---|")
    for name, mesh in (("rounded_box(5)", rounded_box(5)), ("blob(5)", blob(5))):
        analysis = api.analyze(mesh)
        key = api.create_key(analysis, 64, secret=b"\x05" * 32)
        alice = owner_codeword(key.secret, "alice", 64)
        marked = mesh.with_vertices(api.embed(analysis, key, alice).vertices)
        for label, sus in (("quantise 7 bits", attacks.quantise(marked, 7)),
                           ("noise 0.5 %", attacks.add_noise(marked, 0.005, seed=1))):  # fmt: skip
            times: dict[bool, list[float]] = {False: [], True: []}
            detector = []
            for _ in range(args.repeats):
                for enabled in (False, True):
                    quantisation.ENABLED = enabled
                    a = api.analyze(sus)
                    t = time.process_time()
                    api.detect(a, key, {"alice": alice}, n_candidates=1)
                    times[enabled].append(time.process_time() - t)
                quantisation.ENABLED = True
                t = time.process_time()
                quantisation.grid_of(sus.vertices)
                detector.append(time.process_time() - t)
            off, on = (float(np.median(times[e])) for e in (False, True))
            found = quantisation.grid_steps(sus.vertices) is not None
            print(f"| {name} {label} | {len(sus.vertices)} | {found} | {off:.3f} | {on:.3f} | "
                  f"{on / off:.2f} | {float(np.median(detector)):.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
