"""In-process A/B of the registration stage (issue 13): ``pipeline.registered.readings`` of a
crawl's suspects against the assets the scan shortlists for them, with ICP's and RANSAC's
numpy code as it was (``base``: numpy ``sum(axis=1)``, ``cross``, ``hstack``, ``unique(axis=0)``,
the test file's copies) and as it is (``branch``), alternated per suspect, CPU seconds of this
process; every reading's overlap, residual and analysed part compared bit for bit.

    python bench/scan/reg_ab.py --work DIR [--kinds unrelated,crop] [--limit 60] [--rounds 2]

``DIR`` is a ``bench/scan/crawl.py --work`` directory. Each variant describes the suspect anew
(untimed), so neither reuses the other's per-suspect caches (roughness, grids).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent / "tests"))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--kinds", default="unrelated,crop")
    parser.add_argument("--limit", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    import test_registration_speedups as old

    from meshmark.core.mesh import Mesh
    from meshmark.core.registration import icp, ransac
    from meshmark.pipeline import crawl, registered, shortlist
    from meshmark.pipeline.config import load_settings
    from meshmark.plugins.formats import read_mesh

    new = {"_iterate": icp._iterate, "_pairs": icp._pairs}
    new_unique = ransac._unique_triples

    def unique_numpy(a, b, c, m):
        return np.unique(np.column_stack([a, b, c]), axis=0)

    def use(variant: str) -> None:
        if variant == "base":
            icp._iterate, icp._pairs = old._iterate_numpy, old._pairs_numpy
            ransac._unique_triples = unique_numpy
        else:
            icp._iterate, icp._pairs = new["_iterate"], new["_pairs"]
            ransac._unique_triples = new_unique

    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    kinds = args.kinds.split(",")
    suspects = [s for s in manifest["suspects"] if s["kind"] in kinds]
    per_kind = {k: [s for s in suspects if s["kind"] == k][: args.limit] for k in kinds}
    cpu = {"base": [], "branch": []}
    by_kind = {(k, v): 0.0 for k in kinds for v in cpu}
    mismatches = 0
    readings = 0
    for r in range(args.rounds):
        for kind, chosen in per_kind.items():
            for i, s in enumerate(chosen):
                document = read_mesh(s["file"])
                mesh = Mesh.from_arrays(document.positions, document.faces)
                first = registered.describe(mesh)
                if first is None:
                    continue
                assets = [a for a, _ in shortlist.shortlist(repo, first.descriptors,
                                                            registered.REGISTRATION_K)]  # fmt: skip
                refs = repo.sealed_references(assets)
                blobs = [repo.open_reference(refs[a]) for a in assets if a in refs]
                order = ("base", "branch") if (i + r) % 2 == 0 else ("branch", "base")
                got = {}
                for variant in order:
                    features = first if variant == order[0] else registered.describe(mesh)
                    use(variant)
                    t0 = time.process_time()
                    out = [list(registered.readings("a", b, mesh, features)) for b in blobs]
                    spent = time.process_time() - t0
                    cpu[variant].append(spent)
                    by_kind[(kind, variant)] += spent
                    got[variant] = out
                use("branch")
                for xs, ys in zip(got["base"], got["branch"], strict=True):
                    readings += len(xs)
                    same = len(xs) == len(ys) and all(
                        (x.index, x.overlap, x.rmse) == (y.index, y.overlap, y.rmse)
                        and np.array_equal(x.analysis.mesh.vertices, y.analysis.mesh.vertices)
                        for x, y in zip(xs, ys, strict=False))  # fmt: skip
                    mismatches += not same
            print(f"round {r + 1} {kind}: base {by_kind[(kind, 'base')]:.2f} s, branch "
                  f"{by_kind[(kind, 'branch')]:.2f} s", flush=True)  # fmt: skip
    repo.close()
    n = len(cpu["base"])
    b, c = sum(cpu["base"]), sum(cpu["branch"])
    print(f"{n} suspect scans per variant, {readings} readings compared, "
          f"{mismatches} asset registrations differing")
    ratio = statistics.median(y / x for x, y in zip(cpu["base"], cpu["branch"], strict=True))
    print(f"registration stage CPU ms per suspect: base {b / n * 1000:.1f}, branch "
          f"{c / n * 1000:.1f} ({c / b:.3f}x); median per-suspect ratio {ratio:.3f}")
    for kind in kinds:
        m = len(per_kind[kind]) * args.rounds
        print(f"  {kind}: base {by_kind[(kind, 'base')] / m * 1000:.1f} ms, branch "
              f"{by_kind[(kind, 'branch')] / m * 1000:.1f} ms")


if __name__ == "__main__":
    sys.exit(main())
