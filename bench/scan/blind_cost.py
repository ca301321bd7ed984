"""CPU seconds of the blind key tests (``api.detect`` of each shortlisted asset's key, as
``pipeline.scan._scan_file`` runs them) on a suspect that matches nothing and on a marked copy.

16 generated blob assets (``shortlist_k``), 4 owners each; keys made and kept under ``--work``
(the second run reuses them, so before/after runs read the same keys). Prints CPU seconds per
suspect of the whole blind stage (key parse, codewords, detect), the scores' digest (the same
digest before and after a change means the same probabilities, to the bit), and with
``--profile`` the top of a cProfile of the unrelated suspect's stage.

    python bench/scan/blind_cost.py --work /tmp/blindcost [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import os
import pickle
import pstats
import time
from pathlib import Path

import numpy as np

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.testing.shapes import blob, box, rounded_box

N_ASSETS = 16
OWNERS = [f"owner-{i}" for i in range(4)]


ROUNDED_EVERY = 4  # --rounded-every: one asset in this many is a rescaled rounded box


def asset_mesh(i: int):
    """As bench/scan/crawl.py's registry: three blobs in four, a rescaled rounded box (all
    rounded boxes with ``--rounded-every 1``: the shortlist a rounded box meets in a registry
    of 60, 15 of them rounded boxes)."""
    if i % ROUNDED_EVERY == ROUNDED_EVERY - 1:
        rng = np.random.default_rng(i)
        mesh = rounded_box(5, exponent=float(rng.uniform(3.0, 10.0)))
        return mesh.with_vertices(mesh.vertices * rng.uniform(0.6, 1.6, 3))
    return blob(5, seed=100 + i)


def keys(work: Path) -> tuple[list[bytes], np.ndarray, np.ndarray]:
    """The assets' serialised keys and one marked copy (asset 0, owner 1) as (vertices, faces)."""
    path = work / "keys.pkl"
    if path.is_file():
        return pickle.loads(path.read_bytes())
    work.mkdir(parents=True, exist_ok=True)
    out = []
    marked = None
    for i in range(N_ASSETS):
        mesh = asset_mesh(i)
        analysis = api.analyze(mesh)
        key = api.create_key(analysis)
        out.append(key.to_bytes())
        if i == 0:
            bits = owner_codeword(key.secret, OWNERS[1], key.n_bits)
            result = api.embed(analysis, key, bits)
            marked = (np.asarray(result.vertices), np.asarray(mesh.faces))
    data = (out, *marked)
    path.write_bytes(pickle.dumps(data))
    return data


def blind_stage(mesh, raw_keys: list[bytes], threshold: float) -> list:
    """What ``_scan_file`` does per shortlisted asset (no early stop on a match, so the two
    suspects cost the same number of keys: the marked copy's first key matches)."""
    analyses: dict = {}
    n_candidates = len(raw_keys) * len(OWNERS)
    scores = []
    for raw in raw_keys:
        key = AssetKey.from_bytes(raw)
        if key.profile not in analyses:
            analyses[key.profile] = api.analyze(mesh, profile=key.profile)
        codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in OWNERS}
        got = api.detect(analyses[key.profile], key, codewords, n_candidates=n_candidates,
                         stop_below=threshold)  # fmt: skip
        scores.append(sorted(got.items()))  # every field of every MatchScore
    return scores


def main() -> int:
    from meshmark.core.mesh import Mesh

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--profile-suspect", default="unrelated")
    parser.add_argument("--rounded-every", type=int, default=4)
    args = parser.parse_args()
    global ROUNDED_EVERY
    ROUNDED_EVERY = args.rounded_every
    raw_keys, mv, mf = keys(args.work)
    threshold = 1e-6
    rb = rounded_box(5, exponent=6.0)
    suspects = {
        "unrelated": blob(5, seed=5001),
        "unrelated rounded box": rb.with_vertices(rb.vertices * np.array([1.4, 0.8, 1.1])),
        "unrelated box": box(40, size=(1.5, 0.7, 1.2)),
        "marked": Mesh.from_arrays(mv, mf),
    }
    print(f"load average {os.getloadavg()}")
    for name, mesh in suspects.items():
        analysis = api.analyze(mesh)  # warm the kernels; the stage re-analyses as a scan would
        blind_stage(mesh, raw_keys[:1], threshold)
        times = []
        for _ in range(args.repeats):
            t0 = time.process_time()
            scores = blind_stage(mesh, raw_keys, threshold)
            times.append(time.process_time() - t0)
        digest = hashlib.sha256(repr(scores).encode()).hexdigest()[:16]
        a0 = time.process_time()
        api.analyze(mesh)
        analyse_s = time.process_time() - a0
        best = min(s.log10_false_alarm for asset in scores for _, s in asset)
        print(f"{name}: {len(mesh.vertices)} vertices, blind stage CPU s min {min(times):.3f} "
              f"median {sorted(times)[len(times) // 2]:.3f} (of which analyse {analyse_s:.3f}); "
              f"best log10 p {best:.2f}; scores digest {digest}")
        del analysis
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        blind_stage(suspects[args.profile_suspect], raw_keys, threshold)
        pr.disable()
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats("cumulative").print_stats(45)
        print(s.getvalue())
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(25)
        print(s.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
