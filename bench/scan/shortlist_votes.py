"""Is the cropped asset shortlisted? The real asset's descriptor votes and rank for every
owner's crop30+repose copy, in bench/scan/run.py's world (blob(5) among filler look-alikes),
at each registry size. Results: bench/scan/SHORTLIST_S14.md.

    python bench/scan/shortlist_votes.py --sizes 1,100,10000 [--index-descriptors 64]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as B  # noqa: E402  (bench/scan/run.py: the world, its fillers and the crop)

from meshmark.pipeline import registered  # noqa: E402
from meshmark.pipeline import scan as scan_mod
from meshmark.pipeline import shortlist as S
from meshmark.pipeline.config import load_settings  # noqa: E402
from meshmark.pipeline.connect import open_repository  # noqa: E402
from meshmark.plugins.formats import read_mesh, write_ply_mesh  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1,100,10000")
    ap.add_argument("--index-descriptors", type=int, default=S.INDEX_DESCRIPTORS,
                    help="descriptors indexed per asset (pipeline.shortlist.INDEX_DESCRIPTORS)")
    args = ap.parse_args(argv)
    S.INDEX_DESCRIPTORS = args.index_descriptors
    with tempfile.TemporaryDirectory(prefix="meshmark-shortlist-") as tmp:
        root = Path(tmp)
        settings = load_settings(home=root / "home", environ={})
        B._SETTINGS.append(settings)
        repo = open_repository(settings, create=True)
        for owner in B.OWNER_POOL:
            repo.add_owner(owner)
        _, asset_id, key = B.make_files(root, settings, repo)
        features = []
        for i, copy in enumerate(sorted((root / "out").rglob("*.ply"))):  # every owner's copy
            doc = read_mesh(copy)
            crop = root / f"crop{i}.ply"
            write_ply_mesh(crop, *B.crop_and_repose(np.asarray(doc.positions, np.float64),
                                                    doc.faces))  # fmt: skip
            features.append(registered.describe(scan_mod._read_analysis_mesh(crop, settings)))
        pool, references, _ = B.key_pool(key.n_bits, settings.target_snr_db)
        filler = B.Filler(pool, references)
        for size in sorted(int(s) for s in args.sizes.split(",")):
            B.grow(repo, filler, size)
            index = S.descriptor_index(repo)
            rows = []
            t0 = time.process_time()
            for f in features:
                votes = index.votes(f.descriptors)
                ranked = [a for a, v in sorted(votes.items(), key=lambda kv: (-kv[1], kv[0]))
                          if v >= S.MIN_VOTES]  # fmt: skip
                by_votes = sorted(votes, key=lambda a: -votes[a])
                rows.append((votes.get(asset_id, 0.0),
                             ranked.index(asset_id) + 1 if asset_id in ranked else None,
                             by_votes.index(asset_id) + 1 if asset_id in by_votes else None))
            cpu_ms = 1000 * (time.process_time() - t0) / len(features)
            hits = sum(1 for _, r, _ in rows if r is not None and r <= registered.REGISTRATION_K)
            print(f"index_descriptors {S.INDEX_DESCRIPTORS}, {size} assets, {index.size} "
                  f"descriptors: shortlisted {hits} of {len(rows)}; votes CPU {cpu_ms:.0f} ms a "
                  f"suspect; (votes, shortlist rank, rank by votes alone): "
                  + ", ".join(f"({v:.1f}, {r}, {q})" for v, r, q in rows), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
