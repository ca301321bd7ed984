"""Diagnose one cell of scan.py: where the reading of an attacked copy is lost.

For model x seed x attack (scan.py's registration and attack, same cache layout), prints the
scan's verdict and, for the blind stage, every pose hypothesis: how it fills the key's table
against the original's record (the fill gate of core/robust/poses.py), then the soft bits read
in it (erased / right / wrong against the owner's codeword) and the owner's -log10 p; then the
registration stage's alignments the same way. WANG_MISSES.md has what it found.

    python bench/robustness/wang_diag.py --model dragon --seed 1 --attack "SDF re-extraction"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402
import scan as S  # noqa: E402


def describe(soft, truth) -> str:
    erased = soft.erased
    got = soft.z > 0
    right = int(np.sum((got == truth) & ~erased))
    wrong = int(np.sum((got != truth) & ~erased))
    spread = float(np.mean(np.abs(soft.z)))
    return f"erased {int(erased.sum())} right {right} wrong {wrong} mean|z| {spread:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bits", type=int, default=64)
    ap.add_argument("--attack", required=True)
    ap.add_argument("--cache", default="/tmp/wang-cache")
    ap.add_argument("--unmarked", action="store_true", help="the source's attack instead")
    args = ap.parse_args(argv)

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust import poses
    from meshmark.core.robust.analysis import c_order, own
    from meshmark.core.robust.cells import filled, reader_of
    from meshmark.core.robust.collusion import owner_scores
    from meshmark.core.robust.key import fill_record, read_key
    from meshmark.core.robust.reading import read_pose
    from meshmark.core.signature import shape_signature
    from meshmark.pipeline import registered
    from meshmark.pipeline.scan import _read_analysis_mesh, scan_file
    from meshmark.plugins.formats import write_ply_mesh

    root = Path(args.cache) / S.embed_hash() / f"{args.model}-{args.bits}-s{args.seed}"
    root.mkdir(parents=True, exist_ok=True)
    settings, repo, copies = S.register(root, args.model, args.bits, args.seed)
    side = "unmarked" if args.unmarked else "marked"
    mesh = S.read_copy(Path(copies["source" if args.unmarked else S.OWNERS[0]]))
    if args.attack == "none":
        path = Path(copies["source" if args.unmarked else S.OWNERS[0]])
    else:
        path = root / "suspects" / f"{side}-{S.slug(args.attack)}.ply"
        if not path.is_file():
            path.parent.mkdir(exist_ok=True)
            fn = S.attack_fn(args.attack, args.seed)
            if fn is None:
                from meshmark.testing.attacks import average
                k = int(args.attack.split()[1])
                sus = average([S.read_copy(Path(copies[o])) for o in S.OWNERS[:k]])
            else:
                sus = fn(mesh)
            write_ply_mesh(path, sus.vertices, sus.faces)
    guilty = [] if args.unmarked else S.OWNERS[:1]
    del guilty
    result = scan_file(path, settings=settings, repo=repo)
    print("scan verdict:", result.verdict)
    for c in result.candidates[:3]:
        print(f"  cand {c.owner_id} log10p {c.score.log10_false_alarm:.2f} agree "
              f"{c.score.bits_agree}/{c.score.bits_total} erasures {c.score.erasures} "
              f"registered={c.alignment is not None}")
    print("  registration tests", result.registration_tests, "tests", result.tests)

    sm = _read_analysis_mesh(path, settings)
    aid = repo.shortlist(shape_signature(sm), 5)[0]
    sealed = repo.sealed_keys([aid])
    key = read_key(AssetKey.from_bytes(repo.open_key(sealed[aid])))
    truth = owner_codeword(key.secret, S.OWNERS[0], key.n_bits).astype(bool)
    owners = repo.owners_of_assets([aid])[aid]
    cw = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    expected = np.array([cw[o] for o in owners], bool)
    analysis = own(api.analyze(sm, profile=key.profile))
    reader = reader_of(key)
    record = fill_record(key)
    print("suspect v", sm.n_vertices, "f", len(sm.faces), "record(area,frac)", record,
          "pose_count", poses.pose_count(analysis))
    faces = c_order(analysis.mesh.faces)
    tries = len(owners) * poses.pose_count(analysis)
    # every hypothesis, gate off: what each would read
    saved = poses.FILL_GATE
    poses.FILL_GATE = 0.0
    try:
        hyps = list(poses.pose_hypotheses(analysis, key, reader))
    finally:
        poses.FILL_GATE = saved
    kept = {h[0] for h in poses.pose_hypotheses(analysis, key, reader)}
    for name, pu, area, signs in hyps:
        cells = reader.cells if signs is None else reader.cells.flipped(signs)
        fa, ff = filled(pu, faces, cells, None)
        u, sf, sa = poses.samples(analysis, key, pu, faces, area)
        soft = read_pose(u, sf, key, reader, sa, signs)
        sc = owner_scores(soft, expected, owners, tries, 1)
        o0 = sc[owners.index(S.OWNERS[0])]
        wrong = min(s.log10_false_alarm
                    for o, s in zip(owners, sc, strict=True) if o != S.OWNERS[0])
        print(f"  pose {name:14s} kept={name in kept} fill area {fa / record[0]:.3f} frac "
              f"{ff / record[1]:.3f} levels {poses.refinement_levels(analysis, key, area)} | "
              f"{describe(soft, truth)} | owner {o0.log10_false_alarm:.2f} wrong {wrong:.2f}")
    # registration stage
    feats = registered.describe(sm)
    if feats is not None:
        refs = repo.sealed_references([aid])
        if aid in refs:
            found = list(registered.readings(aid, repo.open_reference(refs[aid]), sm, feats))
            print("  registration alignments:", len(found))
            for h in found:
                a2 = own(h.analysis)
                for _, pu, area, signs in poses.original_frame_hypothesis(a2, key):
                    u, sf, sa = poses.samples(a2, key, pu, c_order(a2.mesh.faces), area)
                    soft = read_pose(u, sf, key, reader, sa, signs)
                    sc = owner_scores(soft, expected, owners, result.tests or tries, 1)
                    o0 = sc[owners.index(S.OWNERS[0])]
                    print(f"   align {h.index}: {describe(soft, truth)} | owner "
                          f"{o0.log10_false_alarm:.2f}")
    repo.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
