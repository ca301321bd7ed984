"""Same-process A/B of describing a suspect (``registration.describe_suspect``) against a
revision: ``core/registration/features.py`` is loaded from ``--base``'s sources (``git show``)
next to this tree's, and every suspect is described with one and the other alternately, so the
load of a shared machine falls on both alike. Suspects: the kinds of bench/scan/crawl.py's
unrelated files (``blob(5)`` of other seeds, stretched rounded boxes, boxes of random
proportions), each also with uniform noise (a crop or a noisy copy is described the same way).
Prints CPU ms per suspect of each and a digest of every array of every view (keypoints,
descriptors, wide descriptors, kinds, points, normals): equal digests = the same features, to
the bit.

    python bench/scan/describe_ab.py --base 639d459 [--per-kind 4] [--rounds 3]
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from meshmark.core.registration import suspect
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.testing.shapes import blob, box, rounded_box

ROOT = Path(__file__).resolve().parents[2]


def base_features(base: str) -> types.ModuleType:
    path = "core/registration/features.py"
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{base}:{path}"], check=True,
                            capture_output=True, text=True).stdout  # fmt: skip
    module = types.ModuleType("base_features")
    module.__file__ = f"{base}:{path}"
    sys.modules["base_features"] = module
    exec(compile(source, module.__file__, "exec"), module.__dict__)  # noqa: S102
    return module


def suspects(per_kind: int) -> list[tuple[str, object]]:
    rng = np.random.default_rng(2026)
    out = []
    for j in range(per_kind):
        out.append(("blob", blob(5, seed=7000 + j)))
        m = rounded_box(5, exponent=float(rng.uniform(3.0, 10.0)))
        out.append(("rounded box", m.with_vertices(m.vertices * rng.uniform(0.6, 1.6, 3))))
        out.append(("box", box(40, size=tuple(float(x) for x in rng.uniform(0.5, 2.0, 3)))))
    noisy = []
    for kind, m in out:
        scale = float(np.mean(np.linalg.norm(m.vertices - m.vertices.mean(0), axis=1)))
        noise = rng.uniform(-1, 1, m.vertices.shape) * 0.001 * scale
        noisy.append((kind + " + noise", m.with_vertices(m.vertices + noise)))
    return [(k, weld_and_clean(m.vertices, m.faces).mesh) for k, m in out + noisy]


def digest(features: suspect.SuspectFeatures) -> str:
    h = hashlib.sha256()
    views = list(features.views) + ([features.affine] if features.affine is not None else [])
    for v in views:
        for a in (v.points, v.normals, v.keypoints, v.descriptors, v.kinds, v.wide):
            h.update(np.ascontiguousarray(a).tobytes())
    h.update(features.whitening.tobytes())
    h.update(features.centre.tobytes())
    return h.hexdigest()[:16]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--per-kind", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    import os

    trees = {"base": base_features(args.base), "branch": suspect.features}
    meshes = suspects(args.per_kind)
    print("load", os.getloadavg(), "suspects", len(meshes))
    cpu = {name: [] for name in trees}
    digests = {name: [] for name in trees}
    for rnd in range(args.rounds + 1):  # round 0: warm-up (numba caches), not counted
        for name, module in (list(trees.items()) if rnd % 2 else list(trees.items())[::-1]):
            suspect.features = module
            t0 = time.process_time()
            out = [suspect.describe_suspect(m) for _, m in meshes]
            spent = time.process_time() - t0
            if rnd:
                cpu[name].append(spent / len(meshes))
            digests[name] = [digest(f) for f in out]
    suspect.features = trees["branch"]
    for name in trees:
        print(f"{name}: CPU ms per suspect, per round", [round(1e3 * c, 1) for c in cpu[name]],
              "median", round(1e3 * float(np.median(cpu[name])), 1))
    same = digests["base"] == digests["branch"]
    print("every suspect's features bitwise the same:", same)
    for (kind, _), d in zip(meshes, digests["branch"], strict=True):
        print(f"  {kind}: {d}")
    print("load", os.getloadavg())
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
