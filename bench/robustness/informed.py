"""Blind against informed reading (``meshmark.core.robust.informed``): same keys, same copies.

For each model x payload: one key at the paper's Table 2 SNR (generated shapes: 60 dB) made as
the product makes keys now (with the original's cell offsets), three owners' copies; each attack
on owner 0's copy (noise with several seeds), and the average of 2 and 3 owners' copies
(collusion). Each copy is read twice: blind (the key without its offsets field: how keys made
before informed reading read, and how meshmark read until now) and informed. Reported: bit
accuracy (erased bits wrong) and -log10 false-alarm probability of the true owner (collusion:
the best colluder) against the best of 20 wrong owners (scheme.detect, 21 candidates + colluders).

    python bench/robustness/informed.py --out bench/robustness/RESULTS.md
    python bench/robustness/informed.py --models bunny --bits 64 --seeds 1   # quick look
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "paper"))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}
DEFAULT_SNR = 60.0
OWNERS = [f"owner-{i}" for i in range(3)]
WRONG = [f"wrong-{i:02d}" for i in range(20)]
ATTACKS = [
    "none",
    "noise 0.5 %",
    "noise 1 %",
    "noise 2 %",
    "simplify 90 %",
    "laplacian 10",
    "laplacian 30",
    "quantise 8 bits",
    "collusion 2",
    "collusion 3",
]
def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def target_snr(model: str, n_bits: int) -> float:
    from run import PAPER_SNR  # bench/paper/run.py

    return PAPER_SNR.get(n_bits, PAPER_SNR[256]).get(model, DEFAULT_SNR)


def blind(key):
    from meshmark.core.keys import AssetKey
    from meshmark.core.robust.informed import OFFSETS_FIELD

    params = {k: v for k, v in key.params.items() if k != OFFSETS_FIELD}
    params["schema"] = 2  # the key as schema 2 wrote it: read blind
    return AssetKey(key.secret, key.profile, key.n_bits, params)


def job(model: str, n_bits: int, seeds: int) -> dict:
    from meshmark.core import api as scheme
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.metrics import bit_accuracy, snr_db
    from meshmark.testing import attacks

    mesh = load(model)
    snr = target_snr(model, n_bits)
    analysis = scheme.analyze(mesh)
    secret = hashlib.sha256(f"meshmark bench/robustness {model} {n_bits}".encode()).digest()
    key = scheme.create_key(analysis, n_bits, secret=secret, target_snr_db=snr)
    keys = {"blind": blind(key), "informed": key}
    code = {o: owner_codeword(key.secret, o, n_bits) for o in OWNERS + WRONG}
    copies = [scheme.embed(analysis, key, code[o], target_snr_db=snr).vertices for o in OWNERS]
    out = {
        "model": model,
        "bits": n_bits,
        "vertices": mesh.n_vertices,
        "target_snr": snr,
        "snr": snr_db(mesh.vertices, copies[0]),
        "rows": [],
    }
    marked = mesh.with_vertices(copies[0])
    for attack in ATTACKS:
        runs = range(seeds) if attack.startswith("noise") else range(1)
        for seed in runs:
            t = time.perf_counter()
            if attack == "none":
                suspect, guilty = marked, OWNERS[:1]
            elif attack.startswith("noise"):
                level = float(attack.split()[1]) / 100.0
                suspect, guilty = attacks.add_noise(marked, level, seed=2009 + seed), OWNERS[:1]
            elif attack.startswith("simplify"):
                suspect, guilty = attacks.simplify(marked, 0.9), OWNERS[:1]
            elif attack.startswith("laplacian"):
                suspect = attacks.laplacian_smooth(marked, int(attack.split()[1]))
                guilty = OWNERS[:1]
            elif attack.startswith("quantise"):
                suspect, guilty = attacks.quantise(marked, 8), OWNERS[:1]
            elif attack.startswith("collusion"):
                k = int(attack.split()[1])
                suspect, guilty = mesh.with_vertices(np.mean(copies[:k], axis=0)), OWNERS[:k]
            else:
                raise ValueError(attack)
            a2 = scheme.analyze(suspect)
            candidates = {o: code[o] for o in guilty + WRONG}
            row = {"attack": attack, "seed": seed}
            for name, k in keys.items():
                soft = scheme.extract(a2, k)
                acc = max(bit_accuracy(code[o], soft.bits, soft.erased) for o in guilty)
                scores = scheme.detect(a2, k, candidates, len(candidates))
                row[name] = {
                    "accuracy": acc,
                    "owner": max(-scores[o].log10_false_alarm for o in guilty) + 0.0,
                    "wrong": max(-scores[w].log10_false_alarm for w in WRONG) + 0.0,
                }
            row["seconds"] = time.perf_counter() - t
            out["rows"].append(row)
    return out


def render(results: list[dict], args, wall: float) -> str:
    lines = [
        "# bench/robustness: blind against informed reading",
        "",
        f"- command: `{common.command_line()}`",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {common.machine()}; wall {wall:.0f} s",
        "- what: `bench/robustness/informed.py`'s docstring. Cells: bit accuracy % (mean over "
        "noise seeds) and -log10 p of the true owner (collusion: best colluder) / of the best of "
        "20 wrong owners (worst seed: least owner, largest wrong). **named** = owner >= 6 and "
        "wrong < 2 in every seed.",
        "",
    ]
    for n_bits in sorted({r["bits"] for r in results}):
        lines += [f"## {n_bits} bits", ""]
        sel = [r for r in results if r["bits"] == n_bits]
        header = "| attack | " + " | ".join(
            f"{r['model']} ({r['target_snr']:.1f} dB) blind | informed" for r in sel
        )
        lines += [header + " |", "|---|" + "---|---|" * len(sel)]
        for attack in ATTACKS:
            cells = []
            for r in sel:
                rows = [x for x in r["rows"] if x["attack"] == attack]
                for name in ("blind", "informed"):
                    acc = 100 * np.mean([x[name]["accuracy"] for x in rows])
                    own = min(x[name]["owner"] for x in rows)
                    wrong = max(x[name]["wrong"] for x in rows)
                    named = own >= 6 and wrong < 2
                    txt = f"{acc:.1f}, {own:.1f} / {wrong:.1f}"
                    cells.append(f"**{txt}**" if named else txt)
            lines.append(f"| {attack} | " + " | ".join(cells) + " |")
        lines.append("")
    named = {"blind": 0, "informed": 0}
    total = 0
    for r in results:
        for attack in ATTACKS:
            if attack == "none":
                continue
            rows = [x for x in r["rows"] if x["attack"] == attack]
            total += 1
            for name in named:
                own = min(x[name]["owner"] for x in rows)
                if own >= 6 and max(x[name]["wrong"] for x in rows) < 2:
                    named[name] += 1
    lines += [
        f"Attacked cells where the owner is named (every seed): blind {named['blind']} of {total}, "
        f"informed {named['informed']} of {total}.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="bunny,horse,dragon,blob,rounded_box")
    ap.add_argument("--bits", default="64,256")
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per noise level")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    jobs = [(m, int(b), args.seeds) for m in args.models.split(",") for b in args.bits.split(",")]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(job, *zip(*jobs, strict=True)))
    text = render(results, args, time.perf_counter() - t0)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(__import__("json").dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
