"""Recall and cost of the partial-match shortlist's inverted-file index against exact search.

    python bench/scan/index_recall.py [--assets 1000,10000] [--targets 4] [--seed 0]
        [--family pool32|lookalike] [--lookalikes 1000] [--json FILE] [--out FILE]

Targets: generated shapes (``blob(5, seed)`` and ``rounded_box(5, exponent)``, seeded), each
with its real registration reference (``registered.reference_blobs``). Distractors: ``--assets``
minus the targets, each the index share (``index_blob``, a seeded choice of 64 descriptors) of
the reference of another generated shape of the blob family, a distinct choice per distractor,
so the index holds as many descriptors as a registry of that size and they are real FPFH
descriptors of real surfaces. ``--family pool32``: the shapes are ``POOL`` blobs
``blob(4, seed)``, each shared by many distractors; ``--family lookalike``: ``--lookalikes``
distinct blobs ``blob(4, 50_000 + j)`` (references cached in ``.cache``; every distractor is
its own shape up to that many assets, then each shape gives several distinct choices).
Suspects per target: cropped 30 % and 50 % by a random
plane then re-posed by a random similarity, and put in a scene (ground slab, two boxes) then
re-posed (``meshmark.testing.leak_attacks``). Each suspect is described once
(``describe_suspect``) and its target's rank among the shortlisted (``REGISTRATION_K``) is
taken from exact votes and from the inverted file at several ``PROBES`` (trained at every size
here, to compare); whether the inverted file shortlists the same assets as exact search, the
target's votes in each, and the time of each vote. Diagnosis per suspect (exact search): its
descriptors that sit on one of the target's indexed keypoints (within ``TRUE_RADIUS`` of the
target's radius once the known similarity is undone: a repeated keypoint, the pair a vote
needs), and how many of those have that target descriptor among their ``NEIGHBOURS`` nearest
indexed descriptors; and the target's rank among all assets by exact votes.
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
TRUE_RADIUS = 0.08  # of the target's radius: a suspect keypoint this near one of its keypoints
CACHE = Path(__file__).resolve().parents[2] / ".cache"


def lookalike_descriptors(n: int) -> list[np.ndarray]:
    """Every reference descriptor of ``blob(4, 50_000 + j)``, j < n (cached: float16, the
    precision the index share keeps; the share's seeded choice depends on the count only)."""
    from meshmark.core.registration import Reference

    path = CACHE / f"index-recall-lookalikes-{n}.npz"
    if path.exists():
        z = np.load(path)
        return np.split(z["descriptors"].astype(np.float32), np.cumsum(z["counts"])[:-1])
    sets = [Reference.from_bytes(registered.reference_blobs(blob(4, seed=50_000 + j))[0])
            .descriptors for j in range(n)]  # fmt: skip
    CACHE.mkdir(exist_ok=True)
    np.savez(path, descriptors=np.concatenate(sets).astype(np.float16),
             counts=np.array([len(d) for d in sets]))  # fmt: skip
    return [d.astype(np.float16).astype(np.float32) for d in sets]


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
    """(kind, suspect, M): M the similarity that took the original's frame to the suspect's."""
    radius = L.radius_of(mesh)
    for fraction in (0.3, 0.5):
        d = rng.normal(size=3)
        part, _ = L.crop_plane(mesh, fraction, d / np.linalg.norm(d))
        M = L.similarity(rng, radius)
        yield f"crop{int(fraction * 100)}+repose", L.transformed(part, M), M
    scene = L.scene_around(mesh, rng)
    M = L.similarity(rng, radius)
    yield "scene+repose", L.transformed(scene, M), M


def true_pairs(reference, share_rows: np.ndarray, keypoints: np.ndarray,
               descriptors: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(suspect rows, share rows): each suspect descriptor within ``TRUE_RADIUS`` of one of the
    target's indexed keypoints, paired with the most alike of those keypoints' descriptors."""
    inv = np.linalg.inv(M)
    P = np.asarray(keypoints, np.float64) @ inv[:3, :3].T + inv[:3, 3]
    K = np.asarray(reference.keypoints, np.float64)[share_rows]
    D = np.asarray(reference.descriptors, np.float32)[share_rows]
    near = np.linalg.norm(P[:, None] - K[None], axis=2) < TRUE_RADIUS * reference.radius
    dd = np.where(near, ((descriptors[:, None] - D[None]) ** 2).sum(2), np.inf)
    rows = np.nonzero(near.any(axis=1))[0]
    return rows, dd[rows].argmin(axis=1)


def share_rows(n: int, seed: int = 0) -> np.ndarray:
    """Which of ``n`` reference descriptors ``index_blob(..., seed)`` keeps, in its order."""
    if n <= S.INDEX_DESCRIPTORS:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, S.INDEX_DESCRIPTORS, replace=False))


def rank(votes: dict[str, float], target: str) -> int | None:
    ranked = sorted(((a, v) for a, v in votes.items() if v >= S.MIN_VOTES),
                    key=lambda item: (-item[1], item[0]))[: registered.REGISTRATION_K]  # fmt: skip
    ids = [a for a, _ in ranked]
    return ids.index(target) + 1 if target in ids else None


def top(votes: dict[str, float]) -> list[str]:
    return [a for a, v in sorted(votes.items(), key=lambda item: (-item[1], item[0]))
            if v >= S.MIN_VOTES][: registered.REGISTRATION_K]  # fmt: skip


def diagnose(index: S.DescriptorIndex, name: str, q: np.ndarray, pairs) -> tuple[int, int]:
    """(suspect descriptors on one of the target's indexed keypoints, how many of them have that
    keypoint's descriptor among their ``NEIGHBOURS`` nearest in the whole index), exact search
    (the index untrained: rows in insertion order, the target's share contiguous)."""
    if pairs is None or len(pairs[0]) == 0:
        return 0, 0
    matrix, owner, _ = index._arrays()
    start = int(np.nonzero(owner == index.ids.index(name))[0][0])
    qq = np.ascontiguousarray(np.clip(q[pairs[0]], 0, 1) * np.float32(S.QUANT), np.float32)
    ranges = np.array([0, len(matrix)], np.int64)
    _, best = S._nearest_rows(qq, matrix, ranges, np.zeros((len(qq), 1), np.int64),
                              S.NEIGHBOURS)  # fmt: skip
    hit = (best == (start + pairs[1])[:, None]).any(axis=1)
    return len(hit), int(hit.sum())


def quantisation(index: S.DescriptorIndex, float_rows: np.ndarray, q: np.ndarray
                 ) -> tuple[float, float]:
    """(share of queries whose nearest row is the same, mean share of their ``NEIGHBOURS``
    nearest rows in common): the index's uint8 search against float32 (the float16 rows the
    references store) brute force, exact; rows in the same (insertion) order."""
    if len(q) == 0:
        return 1.0, 1.0
    matrix, _, _ = index._arrays()
    qq = np.ascontiguousarray(np.clip(q, 0, 1) * np.float32(S.QUANT), np.float32)
    ranges = np.array([0, len(matrix)], np.int64)
    _, got = S._nearest_rows(qq, matrix, ranges, np.zeros((len(qq), 1), np.int64), S.NEIGHBOURS)
    d = (q**2).sum(1)[:, None] - 2 * q @ float_rows.T + (float_rows**2).sum(1)[None]
    want = np.argsort(d, axis=1)[:, : S.NEIGHBOURS]
    common = [len(np.intersect1d(a, b)) for a, b in zip(got, want, strict=True)]
    overlap = np.mean(common) / S.NEIGHBOURS
    return float(np.mean(got[:, 0] == want[:, 0])), float(overlap)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", default="1000,10000", help="registry sizes, comma-separated")
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", choices=("pool32", "lookalike"), default="pool32")
    ap.add_argument("--lookalikes", type=int, default=1000, help="distinct shapes (lookalike)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None, help="write the markdown summary here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    from meshmark.core.registration import Reference

    if args.family == "lookalike":
        pool_desc = lookalike_descriptors(args.lookalikes)
    else:
        pool_desc = [Reference.from_bytes(registered.reference_blobs(blob(4, seed=50_000 + j))[0])
                     .descriptors for j in range(POOL)]  # fmt: skip
    tlist = targets(args.targets, args.seed)
    target_sets, references = {}, {}
    for name, mesh in tlist:
        reference_bytes, share = registered.reference_blobs(mesh)
        target_sets[name] = S.parse_index_blob(share)
        references[name] = Reference.from_bytes(reference_bytes)
    described = []
    for name, mesh in tlist:
        for kind, suspect, M in suspects(mesh, rng):
            features = registered.describe(suspect)
            if features is None:
                described.append((name, kind, np.zeros((0, 33), np.float32), None))
                continue
            ref = references[name]
            pairs = true_pairs(ref, share_rows(len(ref.descriptors)), features.keypoints,
                               features.descriptors, M)  # fmt: skip
            described.append((name, kind, features.descriptors, pairs))
    setup_s = time.perf_counter() - t0
    family = ("32 generated blobs, each shared by many distractors" if args.family == "pool32"
              else f"{len(pool_desc):,} distinct generated blobs (look-alikes)")
    out: dict = {"setup_s": setup_s, "sizes": {}, "family": family}
    for n_assets in sorted(int(a) for a in args.assets.split(",")):
        index = S.DescriptorIndex()
        for name, d in target_sets.items():
            index.add(name, d)
        for i in range(n_assets - len(tlist)):
            index.add(f"filler-{i:05d}",
                      S.parse_index_blob(S.index_blob(pool_desc[i % len(pool_desc)], seed=i)))
        float_rows = np.concatenate([target_sets[n] for n in target_sets] + [
            S.parse_index_blob(S.index_blob(pool_desc[i % len(pool_desc)], seed=i))
            for i in range(n_assets - len(tlist))]) if n_assets <= 1000 else None
        saved_exact_below = S.EXACT_BELOW
        S.EXACT_BELOW = 0  # train whatever the size, to compare with exact search
        t1 = time.perf_counter()
        index.train(seed=args.seed)
        train_s = time.perf_counter() - t1
        S.EXACT_BELOW = saved_exact_below
        centroids = index.centroids
        rows = []
        for name, kind, q, pairs in described:
            row = {"target": name, "suspect": kind, "queries": len(q)}
            index.centroids, index._joined = None, None  # exact: every row compared
            t = time.perf_counter()
            exact = index.votes(q)
            row["exact_s"] = time.perf_counter() - t
            row["exact_top"], row["exact_target_votes"] = top(exact), exact.get(name, 0.0)
            row["exact_rank"] = rank(exact, name)
            by_votes = sorted(exact, key=lambda a: (-exact[a], a))
            row["exact_vote_rank"] = by_votes.index(name) + 1 if name in exact else None
            row["true_pairs"], row["true_in_neighbours"] = diagnose(index, name, q, pairs)
            if n_assets <= 1000:
                row["quant_top1_same"], row["quant_overlap"] = quantisation(index, float_rows, q)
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
        f"Command: `{out['command']}`; distractors: {out['family']}; load average at the end "
        f"{out['load_end']}. "
        "Setup (references of the pool and the targets, describing the suspects): "
        f"{out['setup_s']:.0f} s.", "",
        "| assets | descriptors | lists | suspects | kind | target shortlisted: exact | "
        + " | ".join(f"IVF {p}" for p in PROBE_SETTINGS)
        + " | same shortlist as exact (IVF 8) | target's votes exact / IVF 8 (mean) "
        "| target's rank by exact votes (each suspect) | true pairs: found among 16 nearest "
        "/ all (sum) | median s exact / IVF 8 |",
        "|---:|---:|---:|---:|---|---:|" + "---:|" * len(PROBE_SETTINGS)
        + "---:|---:|---:|---:|---:|",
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
                + ", ".join("-" if r["exact_vote_rank"] is None else str(r["exact_vote_rank"])
                            for r in rows)
                + f" | {sum(r['true_in_neighbours'] for r in rows)} / "
                f"{sum(r['true_pairs'] for r in rows)} | "
                f"{np.median([r['exact_s'] for r in rows]):.2f} / "
                f"{np.median([r['ivf8_s'] for r in rows]):.3f} |"
            )
    quant = [(int(size), r) for size, per in out["sizes"].items() for r in per["rows"]
             if "quant_top1_same" in r]  # fmt: skip
    def share(size: int, key: str) -> str:
        return f"{np.mean([r[key] for s, r in quant if s == size]):.1%}"

    if quant:
        lines += ["", "uint8 search against float32 brute force (exact, every suspect): "
                  + "; ".join(f"{size:,} assets: same nearest row for "
                              f"{share(size, 'quant_top1_same')} of the queries, "
                              f"{share(size, 'quant_overlap')} of the {S.NEIGHBOURS} nearest "
                              "in common" for size in sorted({s for s, _ in quant}))
                  + "."]
    lines += [
        "",
        "Shortlisted: among the top ``REGISTRATION_K`` with at least ``MIN_VOTES`` votes. "
        "Rank by exact votes: the target's place among every asset that got a vote (- : none). "
        f"True pairs: suspect descriptors within {TRUE_RADIUS} target radii of one of the "
        "target's indexed keypoints once the known similarity is undone; found: that keypoint's "
        f"descriptor is among the suspect descriptor's {S.NEIGHBOURS} nearest in the index "
        "(exact). The distractors are the targets' own family (blobs).",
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
