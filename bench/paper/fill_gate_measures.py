"""Both of the fill gate's measures per pose hypothesis (core/robust/poses.py): on the suspect's
own vertices and, for a coarse suspect, on the split faces it is read on, each as area / fraction
of the key's record, and whether the gate keeps the pose (it does if either measure reaches
``FILL_GATE`` by area or fraction). bench/paper's keys (run.py's secret), as fill_gate_1024.py.
FILL_GATE.md has the runs.

    MESHMARK_MODELS=/work/shared/models python bench/paper/fill_gate_measures.py \
        --models dragon horse --bits 1024 --attacks "simplification 70 %" "simplification 90 %"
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
    ap.add_argument("--attacks", nargs="+", default=["simplification 90 %"])
    ap.add_argument("--modulation", default="qim")
    args = ap.parse_args(argv)
    for model in args.models:
        mesh = common.load_mesh(model)
        analysis = api.analyze(mesh, "robust")
        snr = run.PAPER_SNR[args.bits][model]
        key = read_key(api.create_key(analysis, args.bits, secret=run._secret(model, args.bits,
                                                                               "robust"),
                                      params={"modulation": args.modulation},
                                      target_snr_db=snr))  # fmt: skip
        bits = owner_codeword(key.secret, run.CODEWORD_OWNER, args.bits)
        marked = mesh.with_vertices(api.embed(analysis, key, bits, target_snr_db=snr).vertices)
        record, reader = fill_record(key), reader_of(key)
        print(f"{model} {args.bits} {args.modulation}: gate {poses.FILL_GATE}", flush=True)
        steps = {run.attack_id(a[1], a[2]): a[3] for a in run.ATTACKS}
        for aid in args.attacks:
            suspect = own(api.analyze(run.apply_attack(marked, steps[aid])))
            faces = c_order(suspect.mesh.faces)
            kept = [h[0] for h in poses.pose_hypotheses(suspect, key, reader)]
            for name, u, area, signs in poses.pose_hypotheses(suspect, key, None):
                levels = poses.refinement_levels(suspect, key, area)
                cells = reader.cells if signs is None else reader.cells.flipped(signs)
                a, f = filled(u, faces, cells)
                line = f"vertices {a / record[0]:.3f} / {f / record[1]:.3f}"
                if levels > 0:
                    split = suspect.refined(levels)
                    uu = (suspect.refined_own(levels)[0] if u is suspect.own_coordinates
                          else split.apply(u))  # fmt: skip
                    a, f = filled(uu, split.faces, cells)
                    line += f", split ({levels}) {a / record[0]:.3f} / {f / record[1]:.3f}"
                print(f"  {aid} {name:16s} {line} {'kept' if name in kept else 'REFUSED'}",
                      flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
