"""Why bench/paper's 1024-bit keys read nothing (every bit erased) after 70 % and 90 %
simplification on the current code (issue 10's session-11 runs): for each model, the
bench/paper key (run.py's secret, QIM or antipodal), the copy simplified, and per pose
hypothesis the fill gate's two measures against the key's record, with the gate (what
api.detect reads) and without it (reader=None: no gate).

    MESHMARK_MODELS=/work/shared/models python bench/paper/fill_gate_1024.py --models dragon horse
    ... --models dragon horse --attacks "simplification 70 %" "simplification 90 %" --read
    ... --models horse --attacks "crop + noise 30 % / 1 %" "crop + noise 20 % / 1 %"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402

common.limit_threads()


def main(argv=None) -> int:
    import run

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust import poses
    from meshmark.core.robust.analysis import c_order, own
    from meshmark.core.robust.cells import filled, reader_of
    from meshmark.core.robust.key import fill_record, read_key

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", nargs="+", default=["dragon"])
    ap.add_argument("--bits", type=int, default=1024)
    ap.add_argument(
        "--attacks",
        nargs="+",
        default=[f"simplification {x} %" for x in (50, 70, 90)],
        help="run.py's attack ids",
    )
    ap.add_argument("--modulation", default="qim")
    ap.add_argument(
        "--read",
        action="store_true",
        help="also api.detect's owner / best wrong owner with the gate and with it at 0 (no gate)",
    )
    args = ap.parse_args(argv)
    for model in args.models:
        mesh = common.load_mesh(model)
        analysis = api.analyze(mesh, "robust")
        snr = run.PAPER_SNR[args.bits][model]
        key = api.create_key(analysis, args.bits, secret=run._secret(model, args.bits, "robust"),
                             params={"modulation": args.modulation}, target_snr_db=snr)  # fmt: skip
        key = read_key(key)
        bits = owner_codeword(key.secret, run.CODEWORD_OWNER, args.bits)
        marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
        record = fill_record(key)
        reader = reader_of(key)
        print(f"{model} {args.bits} {args.modulation}: record area {record[0]:.4g} "
              f"fraction {record[1]:.4g}, gate {poses.FILL_GATE}", flush=True)  # fmt: skip
        steps = {run.attack_id(a[1], a[2]): a[3] for a in run.ATTACKS}
        for aid in args.attacks:
            suspect = own(api.analyze(run.apply_attack(marked, steps[aid])))
            if args.read:
                codewords = {w: owner_codeword(key.secret, w, args.bits)
                             for w in [run.CODEWORD_OWNER, *run.WRONG_OWNERS]}  # fmt: skip
                gate = poses.FILL_GATE
                for value in (gate, 0.0):
                    poses.FILL_GATE = value  # read at each call by pose_hypotheses
                    try:
                        det = api.detect(suspect, key, codewords, run.N_CANDIDATES)
                    finally:
                        poses.FILL_GATE = gate
                    wrong = max(-det[w].log10_false_alarm for w in run.WRONG_OWNERS)
                    mine = det[run.CODEWORD_OWNER]
                    print(f"  {aid} gate {value}: owner {-mine.log10_false_alarm:.1f} / wrong "
                          f"{wrong:.1f}, accuracy {mine.bit_accuracy:.3f}", flush=True)  # fmt: skip
            faces = c_order(suspect.mesh.faces)
            gated = [h[0] for h in poses.pose_hypotheses(suspect, key, reader)]
            for name, u, area, signs in poses.pose_hypotheses(suspect, key, None):
                levels = poses.refinement_levels(suspect, key, area)
                cells = reader.cells if signs is None else reader.cells.flipped(signs)
                if levels > 0:
                    split = suspect.refined(levels)
                    uu = (suspect.refined_own(levels)[0] if u is suspect.own_coordinates
                          else split.apply(u))  # fmt: skip
                    a, f = filled(uu, split.faces, cells)
                else:
                    a, f = filled(u, faces, cells)
                print(f"  {aid} {name:18s} levels {levels} area/record "
                      f"{a / record[0]:.3f} fraction/record {f / record[1]:.3f} "
                      f"{'read' if name in gated else 'REFUSED'}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
