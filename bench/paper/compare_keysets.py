"""Named-owner counts of QIM against antipodal keys summed over several key sets (run.py's
default secrets and its ``--salt`` runs): each argument a pair ``QIM.json,ANTIPODAL.json``.

    python bench/paper/compare_keysets.py \\
        bench/paper/RESULTS_S11_QIM.json,bench/paper/RESULTS_S11_ANTIPODAL.json \\
        bench/paper/RESULTS_S11_QIM_k2.json,bench/paper/RESULTS_S11_ANTIPODAL_k2.json \\
        bench/paper/RESULTS_S11_QIM_k3.json,bench/paper/RESULTS_S11_ANTIPODAL_k3.json

Prints markdown: per table and payload, named cells QIM / antipodal of all sets' cells and the
cells named by one modulation only (-> antipodal only, <- QIM only); then every such cell.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main(argv=None) -> int:
    import compare_modulations as cm
    import run

    pairs = [a.split(",") for a in (sys.argv[1:] if argv is None else argv)]
    sets = [(cm.load(a), cm.load(b)) for a, b in pairs]
    models = ["dragon", "horse", "bunny"]
    bitss = sorted({int(k[1]) for A, _ in sets for k in A})
    counts: dict = {}
    flips: list[str] = []
    for i, (A, B) in enumerate(sets):
        for table in ["-", *run.TABLES]:
            for _t, fam, lab, _s, _f in (a for a in run.ATTACKS if a[0] == table):
                aid = run.attack_id(fam, lab)
                for m in models:
                    for b in bitss:
                        ra, rb = cm.row(A, m, b, aid), cm.row(B, m, b, aid)
                        if ra is None and rb is None:
                            continue
                        c = counts.setdefault((table, b), [0, 0, 0, 0, 0])
                        na, nb = cm.named(ra), cm.named(rb)
                        c[0] += na
                        c[1] += nb
                        c[2] += 1
                        c[3] += nb and not na
                        c[4] += na and not nb
                        if na != nb:
                            flips.append(
                                f"| {i + 1} | {m} | {b} | {aid} | {cm.fmt(ra)} | {cm.fmt(rb)} |"
                            )
    L = [
        "| table | " + " | ".join(f"{b} bits" for b in bitss) + " |",
        "|---|" + "---|" * len(bitss),
    ]
    totals = {b: [0, 0, 0, 0, 0] for b in bitss}
    for table in ["-", *run.TABLES]:
        cells = []
        for b in bitss:
            c = counts.get((table, b), [0, 0, 0, 0, 0])
            totals[b] = [t + x for t, x in zip(totals[b], c, strict=True)]
            cells.append(f"{c[0]} / {c[1]} of {c[2]} (-> {c[3]}, <- {c[4]})")
        L.append(f"| {'no attack' if table == '-' else table} | " + " | ".join(cells) + " |")
    L.append(
        "| **all** | "
        + " | ".join(
            f"**{t[0]} / {t[1]} of {t[2]}** (-> {t[3]}, <- {t[4]})" for t in totals.values()
        )
        + " |"
    )
    L += ["", "| key set | model | bits | attack | QIM | antipodal |", "|---|---|---|---|---|---|"]
    L += flips
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
