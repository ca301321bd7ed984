"""Recall and cost of the partial-match shortlist's inverted-file index against exact search.

    python bench/scan/index_recall.py [--assets 1000,10000] [--targets 4] [--seed 0] [--json FILE]

Targets: generated shapes (``blob(5, seed)`` and ``rounded_box(5, exponent)``, seeded), each
with its real registration reference (``registered.reference_blobs``). Distractors: ``--assets``
minus the targets, each the index share (``index_blob``, a seeded choice of 64 descriptors) of
the reference of one of ``POOL`` other generated shapes (``blob(4, seed)``), a distinct choice
per distractor, so the index holds as many descriptors as a registry of that size and they are
real FPFH descriptors of real surfaces. Suspects per target: cropped 30 % and 50 % by a random
plane then re-posed by a random similarity, and put in a scene (ground slab, two boxes) then
re-posed (``meshmark.testing.leak_attacks``). Each suspect is described once
(``describe_suspect``) and its target's rank among the shortlisted (``REGISTRATION_K``) is
taken from exact votes and from the inverted file at several ``PROBES`` (trained at every size
here, to compare); whether the inverted file shortlists the same assets as exact search, the
target's votes in each, and the time of each vote.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from meshmark.pipeline import registered
from meshmark.pipeline import shortlist as S
from meshmark.testing import leak_attacks as L
from meshmark.testing.shapes import blob, rounded_box

POOL = 32
PROBE_SETTINGS = (2, 4, 8, 16)


def targets(n: int, seed: int) -> list[tuple[str, object]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if i % 4 == 3:
            out.append((f"rounded_box({rng.uniform(3, 10):.1f})",
                        rounded_box(5, float(rng.uniform(3, 10)))))  # fmt: skip
        else:
            s = int(rng.integers(100, 10_000))
            out.append((f"blob(5, {s})", blob(5, seed=s)))
    return out


def suspects(mesh, rng: np.random.Generator):
    radius = L.radius_of(mesh)
    for fraction in (0.3, 0.5):
        d = rng.normal(size=3)
        part, _ = L.crop_plane(mesh, fraction, d / np.linalg.norm(d))
        yield f"crop{int(fraction * 100)}+repose", L.transformed(part, L.similarity(rng, radius))
    scene = L.scene_around(mesh, rng)
    yield "scene+repose", L.transformed(scene, L.similarity(rng, radius))


def rank(votes: dict[str, float], target: str) -> int | None:
    ranked = sorted(((a, v) for a, v in votes.items() if v >= S.MIN_VOTES),
                    key=lambda item: (-item[1], item[0]))[: registered.REGISTRATION_K]  # fmt: skip
    ids = [a for a, _ in ranked]
    return ids.index(target) + 1 if target in ids else None


def top(votes: dict[str, float]) -> list[str]:
    return [a for a, v in sorted(votes.items(), key=lambda item: (-item[1], item[0]))
            if v >= S.MIN_VOTES][: registered.REGISTRATION_K]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", default="1000,10000", help="registry sizes, comma-separated")
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None, help="write the markdown summary here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    from meshmark.core.registration import Reference

    pool_desc = [Reference.from_bytes(registered.reference_blobs(blob(4, seed=50_000 + j))[0])
                 .descriptors for j in range(POOL)]  # fmt: skip
    tlist = targets(args.targets, args.seed)
    target_sets = {name: S.parse_index_blob(registered.reference_blobs(mesh)[1])
                   for name, mesh in tlist}  # fmt: skip
    described = []
    for name, mesh in tlist:
        for kind, suspect in suspects(mesh, rng):
            features = registered.describe(suspect)
            q = np.zeros((0, 33), np.float32) if features is None else features.descriptors
            described.append((name, kind, q))
    setup_s = time.perf_counter() - t0
    out: dict = {"setup_s": setup_s, "sizes": {}}
    for n_assets in sorted(int(a) for a in args.assets.split(",")):
        index = S.DescriptorIndex()
        for name, d in target_sets.items():
            index.add(name, d)
        for i in range(n_assets - len(tlist)):
            index.add(f"filler-{i:05d}",
                      S.parse_index_blob(S.index_blob(pool_desc[i % POOL], seed=i)))  # fmt: skip
        saved_exact_below = S.EXACT_BELOW
        S.EXACT_BELOW = 0  # train whatever the size, to compare with exact search
        t1 = time.perf_counter()
        index.train(seed=args.seed)
        train_s = time.perf_counter() - t1
        S.EXACT_BELOW = saved_exact_below
        centroids = index.centroids
        rows = []
        for name, kind, q in described:
            row = {"target": name, "suspect": kind, "queries": len(q)}
            index.centroids, index._joined = None, None  # exact: every row compared
            t = time.perf_counter()
            exact = index.votes(q)
            row["exact_s"] = time.perf_counter() - t
            row["exact_top"], row["exact_target_votes"] = top(exact), exact.get(name, 0.0)
            row["exact_rank"] = rank(exact, name)
            index.centroids, index._joined = centroids, None
            index.votes(q[:1])  # the sorted layout, outside the timing
            for probes in PROBE_SETTINGS:
                S.PROBES = probes
                t = time.perf_counter()
                v = index.votes(q)
                row[f"ivf{probes}_s"] = time.perf_counter() - t
                row[f"ivf{probes}_rank"] = rank(v, name)
                row[f"ivf{probes}_same_top"] = top(v) == row["exact_top"]
                row[f"ivf{probes}_target_votes"] = v.get(name, 0.0)
            S.PROBES = 8
            rows.append(row)
            print(n_assets, json.dumps(row), flush=True)
        out["sizes"][n_assets] = {
            "descriptors": index.size, "lists": len(centroids), "train_s": train_s,
            "persisted_bytes": len(index.to_bytes()), "rows": rows,
        }
    load = os.getloadavg()
    out["command"] = " ".join([Path(sys.executable).name, *sys.argv])
    out["load_end"] = f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}"
    print(json.dumps({k: v for k, v in out.items() if k != "sizes"}))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    if args.out:
        args.out.write_text(render(out))
    return 0


def render(out: dict) -> str:
    """The summary: per size and kind of suspect, how often each search shortlists the target,
    whether the inverted file shortlists what exact search does, votes and times."""
    lines = [
        "# bench/scan/index_recall.py: the inverted file against exact search", "",
        f"Command: `{out['command']}`; load average at the end {out['load_end']}. "
        "Setup (references of the pool and the targets, describing the suspects): "
        f"{out['setup_s']:.0f} s.", "",
        "| assets | descriptors | lists | suspects | kind | target shortlisted: exact | "
        + " | ".join(f"IVF {p}" for p in PROBE_SETTINGS)
        + " | same shortlist as exact (IVF 8) | target's votes exact / IVF 8 (mean) "
        "| median s exact / IVF 8 |",
        "|---:|---:|---:|---:|---|---:|" + "---:|" * len(PROBE_SETTINGS) + "---:|---:|---:|",
    ]
    for size, per in out["sizes"].items():
        kinds = sorted({r["suspect"] for r in per["rows"]})
        for kind in kinds:
            rows = [r for r in per["rows"] if r["suspect"] == kind]
            n = len(rows)
            found = [sum(r[f"ivf{p}_rank"] is not None for r in rows) for p in PROBE_SETTINGS]
            lines.append(
                f"| {int(size):,} | {per['descriptors']:,} | {per['lists']:,} | {n} | {kind} | "
                f"{sum(r['exact_rank'] is not None for r in rows)}/{n} | "
                + " | ".join(f"{f}/{n}" for f in found)
                + f" | {sum(r['ivf8_same_top'] for r in rows)}/{n} | "
                f"{np.mean([r['exact_target_votes'] for r in rows]):.2f} / "
                f"{np.mean([r['ivf8_target_votes'] for r in rows]):.2f} | "
                f"{np.median([r['exact_s'] for r in rows]):.2f} / "
                f"{np.median([r['ivf8_s'] for r in rows]):.3f} |"
            )
    lines += [
        "",
        "Shortlisted: among the top ``REGISTRATION_K`` with at least ``MIN_VOTES`` votes. The "
        "distractors here are distinct 64-descriptor choices of 32 generated blobs, the same "
        "family as the targets: a crowded space where a target's few indexed descriptors are "
        "rarely its suspect's nearest, whatever the search (exact included).",
        "",
        f"Train (k-means, {S.KMEANS_ROUNDS} rounds on at most {S.TRAIN_SAMPLE:,} descriptors, "
        "then every descriptor assigned), s: "
        + ", ".join(f"{int(k):,} assets {v['train_s']:.1f}" for k, v in out["sizes"].items())
        + "; stored (unsealed) bytes: "
        + ", ".join(f"{int(k):,} assets {v['persisted_bytes']:,}" for k, v in out["sizes"].items())
        + ".", "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
