"""How often an ICP refinement of a crawl's suspect lands near an alignment already refined to
the end on the same reference (issue 13; bench/scan/CRAWL_S11.md): every ``icp.refine`` of
each suspect's scan is recorded with the distance (voxels, the probe's largest) from its map
after each stage to the nearest earlier finished refinement's final map on the same reference
(register, the in-place last resort and the smoothed copy alike), and whether it was accepted.
Prints the counts per distance threshold.

    python bench/scan/refused_counts.py --work DIR [--kinds unrelated] [--limit 10]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from meshmark.core.registration import align, icp
from meshmark.pipeline import crawl
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.scan import scan_file


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--kinds", default="unrelated")
    parser.add_argument("--limit", type=int, default=10)
    args = parser.parse_args()
    manifest = json.loads((args.work / "manifest.json").read_text())
    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    stage_maps: list = []
    state: dict = {}
    rows: list[dict] = []
    real_iterate, real_refine, real_gated = icp._iterate, icp.refine, align._gated

    def iterate(*a, **k):
        m = real_iterate(*a, **k)
        stage_maps.append(m)
        return m

    def refine(ref_points, *a, **k):
        stage_maps.clear()
        fit = real_refine(ref_points, *a, **k)
        X = np.asarray(ref_points, np.float64)
        probe = X[:: max(1, len(X) // 100)]
        h = a[5]
        coarse = a[8] if len(a) > 8 else k.get("coarse")
        maps = ([coarse.map] if coarse is not None else []) + list(stage_maps)
        earlier = state.setdefault(id(ref_points), [])
        unit = float(np.cbrt(abs(np.linalg.det(fit.map.linear))))
        d = []
        for m in maps:
            if m is None:
                d.append(np.inf)
                continue
            image = m.apply(probe)
            d.append(min((np.max(np.linalg.norm(image - r, axis=1)) / (h * unit)
                          for r in earlier), default=np.inf))  # fmt: skip
        row = {"finished": bool(np.isfinite(fit.rmse)), "d": d, "acc": None}
        rows.append(row)
        state["last"] = row
        if np.isfinite(fit.rmse):
            earlier.append(fit.map.apply(probe))
        return fit

    def gated(reference, suspect, fit):
        out = real_gated(reference, suspect, fit)
        state["last"]["acc"] = out is not None
        return out

    icp._iterate, icp.refine, align._gated = iterate, refine, gated
    for kind in args.kinds.split(","):
        for s in [s for s in manifest["suspects"] if s["kind"] == kind][: args.limit]:
            state.clear()
            before = len(rows)
            result = scan_file(s["file"], settings=settings, repo=repo)
            print(kind, Path(s["file"]).name, result.verdict, len(rows) - before, flush=True)
    repo.close()
    finished = [r for r in rows if r["finished"]]
    print("refinements", len(rows), "finished", len(finished),
          "accepted", sum(bool(r["acc"]) for r in rows))  # fmt: skip
    for limit in (1, 2, 4, 8):
        for stage in range(3):
            near = sum(1 for r in finished if len(r["d"]) > stage and r["d"][stage] < limit)
            accepted = sum(1 for r in finished if r["acc"] and len(r["d"]) > stage
                           and r["d"][stage] < limit)  # fmt: skip
            print(f"within {limit} voxels after stage {stage + 1}: finished {near}, "
                  f"accepted {accepted}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
