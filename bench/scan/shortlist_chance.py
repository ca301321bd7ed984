"""Are the partial-match shortlist's votes of a file that matches nothing at chance level, and
those of a crop for its own asset above it? (issue 13)

    python bench/scan/shortlist_chance.py --work DIR [--kinds crop,unrelated]

``--work``: a ``bench/scan/crawl.py --work`` directory. For every suspect of ``--kinds``: the
votes the registry's descriptor index gives (``DescriptorIndex.votes`` of the suspect's
registration descriptors, as ``shortlist.shortlist`` ranks them), their total, the uniform level
(total / assets: every asset alike, a null from the data), the top three, and, for a crop, its
own asset's votes and rank. Then per kind the ratio to the uniform level (own asset's for a
crop, the top one's for an unrelated suspect).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--kinds", default="crop,unrelated")
    args = ap.parse_args()

    from meshmark.core.mesh import Mesh
    from meshmark.pipeline import crawl as pcrawl
    from meshmark.pipeline import registered, shortlist
    from meshmark.pipeline.config import load_settings
    from meshmark.plugins.formats import read_mesh

    manifest = json.loads((args.work / "manifest.json").read_text())
    settings = load_settings(home=manifest["home"], environ={})
    repo = pcrawl.open_crawl_repository(settings)
    index = shortlist.descriptor_index(repo)
    kinds = args.kinds.split(",")
    ratios: dict[str, list[float]] = {k: [] for k in kinds}
    ranks: list[int | None] = []
    for s in manifest["suspects"]:
        if s["kind"] not in kinds:
            continue
        doc = read_mesh(s["file"])
        described = registered.describe(Mesh.from_arrays(doc.positions, doc.faces))
        votes = index.votes(described.descriptors) if described is not None else {}
        values = np.array(sorted(votes.values(), reverse=True) or [0.0])
        uniform = values.sum() / max(1, len(index.ids))
        order = sorted(votes, key=lambda a: (-votes[a], a))
        own = votes.get(s["asset_id"], 0.0) if s["asset_id"] else None
        rank = order.index(s["asset_id"]) + 1 if s["asset_id"] in votes else None
        if s["asset_id"]:
            ranks.append(rank)
        ratio = (own if own is not None else values[0]) / uniform if uniform > 0 else 0.0
        ratios[s["kind"]].append(ratio)
        shown = own if own is None else round(own, 1)
        print(f"{Path(s['file']).stem:16s} total={values.sum():.1f} uniform={uniform:.2f} "
              f"top3={np.round(values[:3], 1).tolist()} own={shown} rank={rank} "
              f"ratio={ratio:.1f}", flush=True)
    repo.close()
    for kind, r in ratios.items():
        print(f"{kind}: votes / uniform ({'own asset' if kind != 'unrelated' else 'top asset'}) "
              f"{sorted(round(float(x), 1) for x in r)}")
    if ranks:
        k = registered.REGISTRATION_K
        top = sum(r is not None and r <= k for r in ranks)
        print(f"own asset ranked 1st: {sum(r == 1 for r in ranks)}, in the top {k}: {top} of "
              f"{len(ranks)} (shortlisted needs also {shortlist.MIN_VOTES} votes)")


if __name__ == "__main__":
    main()
