"""Is an unrelated suspect's RANSAC support at chance level? Real best support against the same
RANSAC run on correspondences whose targets are shuffled (issue 13, a null from the data).

    python bench/scan/ransac_null.py --work DIR [--suspects crop-001,unrelated-012,...]
                                     [--shuffles 3]

``--work``: a ``bench/scan/crawl.py --work`` directory (its registry and suspects). For each
suspect, each asset the partial-match shortlist names (and the suspect's own asset, when it has
one, first), and each correspondence set ``align._candidates`` runs RANSAC on (view x size
level x fine/wide descriptors): the support of the best hypothesis RANSAC returns on the real
correspondences, and the largest best support over ``--shuffles`` runs of the same RANSAC (same
seed, scale window, inlier radius, widening by the reference's symmetries) on the same
correspondences with their reference targets permuted (the geometric link destroyed, the
descriptor matches' multiset kept). A set whose real support is not above that maximum is one
the null could not tell from chance. Prints one line per (suspect, asset) and a tally: the
other assets' sets and the suspect's own asset's sets at chance, and the CPU seconds of the real
RANSAC runs and of the shuffled ones (what a null computed this way would add to a scan).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--suspects", default="crop-001,crop-013,unrelated-012,unrelated-040")
    ap.add_argument("--shuffles", type=int, default=3)
    args = ap.parse_args()

    from meshmark.core import registration
    from meshmark.core.mesh import Mesh
    from meshmark.core.registration import align, features, ransac, symmetric
    from meshmark.core.registration.features import VOXEL
    from meshmark.core.registration.reference import LADDER
    from meshmark.pipeline import crawl as pcrawl
    from meshmark.pipeline import registered, shortlist
    from meshmark.pipeline.config import load_settings
    from meshmark.plugins.formats import read_mesh

    manifest = json.loads((args.work / "manifest.json").read_text())
    truth = {Path(s["file"]).stem: s["asset_id"] for s in manifest["suspects"]}
    settings = load_settings(home=manifest["home"], environ={})
    repo = pcrawl.open_crawl_repository(settings)
    tally = {"sets": 0, "chance": 0, "pairs": 0, "all_chance": 0, "real_s": 0.0, "null_s": 0.0,
             "own_sets": 0, "own_chance": 0}
    for name in args.suspects.split(","):
        doc = read_mesh(args.work / "suspects" / f"{name}.ply")
        described = registered.describe(Mesh.from_arrays(doc.positions, doc.faces))
        if described is None:
            continue
        ids = [a for a, _ in shortlist.shortlist(repo, described.descriptors,
                                                 registered.REGISTRATION_K)]  # fmt: skip
        if truth.get(name) and truth[name] not in ids:
            ids = [truth[name], *ids]
        sealed = repo.sealed_references(ids)
        for asset_id in ids:
            ref = registration.Reference.from_bytes(repo.open_reference(sealed[asset_id]))
            h = VOXEL * ref.radius
            levels = np.asarray(ref.keypoint_level)
            rotations = symmetric.rigid_rotations(ref.symmetries)
            real, null = [], []
            for index, view in enumerate(described.views):
                for level in range(len(LADDER)):
                    rows = np.flatnonzero(levels == level)
                    for i_s, i_r in features.correspondences(view.descriptors, view.wide,
                                                             *ref.descriptors_of(rows)):
                        target = ref.keypoints[rows[i_r]].astype(np.float64)
                        window = (ref.level_size(level) / view.size, align.SCALE_TOLERANCE,
                                  align.INLIER_RADIUS * h, align.MIN_SIDE * h)  # fmt: skip

                        def best(t: np.ndarray, i_s=i_s, window=window, index=index, view=view,
                                 rotations=rotations) -> int:
                            s, q = symmetric.widen(i_s, t, rotations)
                            found = ransac.ransac(view.keypoints[s], q, s, *window, seed=index)
                            return found[0].support if found else 0

                        t0 = time.process_time()
                        real.append(best(target))
                        t1 = time.process_time()
                        null.append(max(
                            best(target[np.random.default_rng(1000 + r).permutation(len(i_r))])
                            for r in range(args.shuffles)))  # fmt: skip
                        t2 = time.process_time()
                        tally["real_s"] += t1 - t0
                        tally["null_s"] += t2 - t1
            own = asset_id == truth.get(name)
            print(f"{name:16s} {asset_id[:10]} {'OWN' if own else '   '} real={real} "
                  f"null(max of {args.shuffles})={null}", flush=True)
            if own:
                with_h = [(r, n) for r, n in zip(real, null, strict=True) if r > 0]
                tally["own_sets"] += len(with_h)
                tally["own_chance"] += sum(r <= n for r, n in with_h)
            if not own:
                with_h = [(r, n) for r, n in zip(real, null, strict=True) if r > 0]
                chance = sum(r <= n for r, n in with_h)
                tally["pairs"] += 1
                tally["sets"] += len(with_h)
                tally["chance"] += chance
                tally["all_chance"] += bool(with_h) and chance == len(with_h)
    repo.close()
    print(f"other assets' pairs {tally['pairs']}: sets with a hypothesis {tally['sets']}, real "
          f"best support <= the null's {tally['chance']}; pairs with every set so "
          f"{tally['all_chance']}; own asset's sets {tally['own_sets']}, at chance "
          f"{tally['own_chance']}; "
          f"CPU s real RANSAC {tally['real_s']:.2f}, shuffled {tally['null_s']:.2f}")


if __name__ == "__main__":
    main()
