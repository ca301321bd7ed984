"""Side by side: two bench/paper runs of the robust profile that differ in the keys' modulation
(run.py --modulation qim / antipodal, same secrets, codewords and attack draws), cell by cell.

    python bench/paper/compare_modulations.py bench/paper/RESULTS_S11_QIM.json \\
        bench/paper/RESULTS_S11_ANTIPODAL.json [--old bench/paper/results.json]

Prints markdown: per table, each model x payload x attack with bit accuracy and -log10 P_fa
(owner / best of 20 wrong owners) of each run and whether the owner is named (P_fa <= 1e-6 and
every wrong owner above 1e-2, i.e. -log10 >= 6 and < 2); then the named counts per table and
payload. ``--old``: a third run (the committed results.json) whose owner figure is shown beside
the first run's, to show what moved since it was measured.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

NAMED_OWNER = 6.0  # -log10 P_fa of the owner: 1e-6
WRONG_BELOW = 2.0  # -log10 P_fa of the best wrong owner: above 1e-2


def load(path: str) -> dict:
    saved = json.loads(Path(path).read_text())
    return {tuple(k.split("/")): v for k, v in saved["results"].items()}


def row(results: dict, model: str, bits: int, aid: str) -> dict | None:
    job = results.get((model, str(bits), "robust"))
    if job is None or "error" in job:
        return None
    r = job["attacks"].get(aid)
    return r if r and "owner_nlog10_pfa" in r else None


def named(r: dict | None) -> bool:
    return bool(r) and r["owner_nlog10_pfa"] >= NAMED_OWNER and r["wrong_nlog10_pfa"] < WRONG_BELOW


def fmt(r: dict | None) -> str:
    if r is None:
        return "-"
    return (f"{100 * r['accuracy']:.1f} % {r['owner_nlog10_pfa']:.1f} / "
            f"{r['wrong_nlog10_pfa']:.1f} {'**yes**' if named(r) else 'no'}")  # fmt: skip


def main(argv=None) -> int:
    import run

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("a", help="first run's JSON (QIM)")
    ap.add_argument("b", help="second run's JSON (antipodal)")
    ap.add_argument("--names", default="QIM,antipodal")
    ap.add_argument("--old", default=None, help="an older run of the first modulation")
    args = ap.parse_args(argv)
    A, B = load(args.a), load(args.b)
    old = load(args.old) if args.old else None
    na, nb = args.names.split(",")
    models = sorted({k[0] for k in A}, key=["dragon", "horse", "bunny"].index)
    bitss = sorted({int(k[1]) for k in A})
    L: list[str] = []
    counts: dict = {}
    for table in ["-", *run.TABLES]:
        entries = [a for a in run.ATTACKS if a[0] == table]
        L.append(f"### {'No attack' if table == '-' else table + ': ' + run.TABLE_TITLE[table]}\n")
        head = f"| model | bits | attack | {na} | {nb} |"
        if old is not None:
            head += f" {na}, old run: owner -log10 P_fa |"
        L.append(head)
        L.append("|---|---|---|---|---|" + ("---|" if old is not None else ""))
        for m in models:
            for b in bitss:
                for _t, fam, lab, _s, _f in entries:
                    aid = run.attack_id(fam, lab)
                    ra, rb = row(A, m, b, aid), row(B, m, b, aid)
                    if ra is None and rb is None:
                        continue
                    c = counts.setdefault((table, b), [0, 0, 0, [], [0, 0]])
                    c[0] += named(ra)
                    c[1] += named(rb)
                    c[2] += 1
                    if ra is not None and rb is not None:
                        d = rb["owner_nlog10_pfa"] - ra["owner_nlog10_pfa"]
                        c[3].append(d)
                        c[4][0] += d > 0.5
                        c[4][1] += d < -0.5
                    mark = ""
                    if named(ra) != named(rb):
                        mark = " ←" if named(ra) else " →"
                    line = f"| {m} | {b} | {lab} | {fmt(ra)} | {fmt(rb)}{mark} |"
                    if old is not None:
                        ro = row(old, m, b, aid)
                        line += f" {'-' if ro is None else format(ro['owner_nlog10_pfa'], '.1f')} |"
                    L.append(line)
        L.append("")
    L.append(f"### Owner named (P_fa <= 1e-6, every wrong owner > 1e-2): {na} / {nb}\n")
    L.append(
        "Beside each count: the owner's -log10 P_fa, " + nb + " minus " + na + ", mean over "
        "the table's cells, and in how many cells it is higher / lower by more than 0.5.\n"
    )
    L.append("| table | " + " | ".join(f"{b} bits" for b in bitss) + " |")
    L.append("|---|" + "---|" * len(bitss))
    totals = {b: [0, 0, 0, [], [0, 0]] for b in bitss}
    for table in ["-", *run.TABLES]:
        cells = []
        for b in bitss:
            c = counts.get((table, b), [0, 0, 0, [], [0, 0]])
            t = totals[b]
            t[0], t[1], t[2] = t[0] + c[0], t[1] + c[1], t[2] + c[2]
            t[3] += c[3]
            t[4] = [t[4][0] + c[4][0], t[4][1] + c[4][1]]
            mean = f"{sum(c[3]) / len(c[3]):+.1f}" if c[3] else "-"
            cells.append(f"{c[0]} / {c[1]} of {c[2]} ({mean}; {c[4][0]} / {c[4][1]})")
        L.append(f"| {'no attack' if table == '-' else table} | " + " | ".join(cells) + " |")
    L.append("| **all** | " + " | ".join(
        f"**{t[0]} / {t[1]} of {t[2]}** ({sum(t[3]) / max(len(t[3]), 1):+.1f}; "
        f"{t[4][0]} / {t[4][1]})" for t in totals.values()) + " |")  # fmt: skip
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
