"""Issue 10's noise cells: the owner's evidence after 1 % and 2 % uniform noise and crop + 1 %
noise, for several key variants on the same secrets, copies and noise draws.

For each model x payload x seed x variant: a key at the paper's Table 2 SNR for the shared models
(bench/paper/run.py's PAPER_SNR: 64 bits as 256) and ``--snr`` (60 dB) for generated shapes
(``--snr-all`` uses ``--snr`` everywhere); secret ``sha256("noise2", model, bits, seed)``, the
same for every variant; ``--owners`` owners (10); owner 0's copy. Suspects: the copy, under 1 %
and 2 % noise (seed 2009 + seed), cropped 30 % along the world x axis then 1 % noise, and the
unmarked original (``--more``: also the attacks of MORE, the averages of 2-4 owners' copies
scored by their best colluder against the best owner not averaged); each scored by the
product's detect (n_candidates = owners, Bonferroni over
the pose count). Per copy: SNR, MSDM (bench/robustness/msdm.py), the largest vertex move over
the bounding box diagonal (an upper bound of the one-sided Hausdorff distance: the copy keeps the
original's faces).

Variants (``--variants``): ``normal`` (a QIM key, the default normal layout), ``antipodal``
(key param ``modulation: antipodal``, schema 5, core/robust/informed.py; its copy is read by the key
less its ``noise_bias`` field: ``antipodal_nobias``), ``window``, ``matched``.

Cell: the owner's -log10 p mean / worst seed / most significant innocent (worst seed);
**bold**: in every seed the owner at p <= 1e-6 and every innocent above 1e-2.

    python bench/robustness/noise2.py --models blob horse --bits 64 --seeds 2
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "paper"))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}
ATTACKS = ["none", "noise 1 %", "noise 2 %", "crop 30 % + noise 1 %", "unmarked"]
# --more: the other attacks of the issue's table (average k: owners 0..k-1's copies averaged,
# the best colluder's evidence against the best owner not averaged)
MORE = ["simplify 90 %", "laplacian 10", "laplacian 30", "laplacian 50", "taubin 10",
        "quantise 8", "quantise 7", "average 2", "average 3", "average 4"]  # fmt: skip
VARIANTS = {
    "normal": {"modulation": "qim"},  # a QIM key: the default before session 10
    "antipodal": {"modulation": "antipodal"},
    "antipodal_nobias": None,  # antipodal's copy, read by its key less the noise bias
    "antipodal_matched": {"modulation": "antipodal", "displacement": "matched"},
    "antipodal_matched_nobias": None,
    "window": {"displacement": "window"},
    "matched": {"displacement": "matched"},
}


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def target_snr(model: str, n_bits: int, snr: float, snr_all: bool) -> float:
    from run import PAPER_SNR

    if snr_all or model in SHAPES or model not in PAPER_SNR.get(n_bits, {}):
        return snr
    return float(PAPER_SNR[n_bits][model])


def attacked(name: str, marked, original, seed: int):
    from meshmark.testing import attacks

    if name == "none":
        return marked
    if name == "unmarked":
        return original
    if name.startswith("noise"):
        return attacks.add_noise(marked, float(name.split()[1]) / 100.0, seed=2009 + seed)
    if name.startswith("crop"):
        return attacks.add_noise(attacks.crop(marked, 0.3), 0.01, seed=2009 + seed)
    if name.startswith("simplify"):
        return attacks.simplify(marked, 0.9)
    if name.startswith("laplacian"):
        return attacks.laplacian_smooth(marked, int(name.split()[1]))
    if name.startswith("taubin"):
        return attacks.taubin_smooth(marked, int(name.split()[1]))
    if name.startswith("quantise"):
        return attacks.quantise(marked, int(name.split()[1]))
    raise ValueError(name)


def job(model: str, n_bits: int, seed: int, variant: str, snr: float, n_owners: int,
        names: tuple[str, ...] = tuple(ATTACKS), nobias: bool = True) -> list:  # fmt: skip
    from msdm import msdm

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.metrics import bounding_box_diagonal, snr_db

    mesh = load(model)
    analysis = api.analyze(mesh)
    secret = hashlib.sha256(f"noise2 {model} {n_bits} {seed}".encode()).digest()
    t = time.process_time()
    key = api.create_key(analysis, n_bits, secret=secret, target_snr_db=snr,
                         params=dict(VARIANTS[variant]))  # fmt: skip
    key_s = time.process_time() - t
    owners = {f"owner-{i}": owner_codeword(key.secret, f"owner-{i}", n_bits)
              for i in range(n_owners)}  # fmt: skip
    result = api.embed(analysis, key, owners["owner-0"], target_snr_db=snr)
    marked = mesh.with_vertices(result.vertices)
    move = np.linalg.norm(marked.vertices - mesh.vertices, axis=1)
    out = {
        "model": model, "bits": n_bits, "seed": seed, "variant": variant, "target": snr,
        "step": float(key.params["qim_step"]), "snr": snr_db(mesh.vertices, marked.vertices),
        "msdm": float(msdm(mesh.vertices, marked.vertices, mesh.faces)),
        "max_move": float(move.max() / bounding_box_diagonal(mesh.vertices)),
        "key_s": key_s, "attacks": {},
    }  # fmt: skip
    keys = {variant: key}
    if nobias and "noise_bias" in key.params:  # the same copy read without the key's bias
        keys[variant + "_nobias"] = AssetKey(key.secret, key.profile, key.n_bits, {
            k: v for k, v in key.params.items() if k != "noise_bias"})  # fmt: skip
    rows = {v: {**out, "variant": v, "attacks": {}} for v in keys}
    copies = [marked.vertices]
    for name in names:
        if name.startswith("average"):
            k = int(name.split()[1])
            while len(copies) < k:
                copies.append(api.embed(analysis, key, owners[f"owner-{len(copies)}"],
                                        target_snr_db=snr).vertices)  # fmt: skip
            suspect = api.analyze(mesh.with_vertices(np.mean(copies[:k], axis=0)))
            for v, kk in keys.items():
                det = api.detect(suspect, kk, owners, len(owners))
                guilty = max(-det[f"owner-{i}"].log10_false_alarm for i in range(k))
                innocent = max(-det[f"owner-{i}"].log10_false_alarm for i in range(k, n_owners))
                rows[v]["attacks"][name] = {"owner": guilty, "innocent": innocent,
                                            "accuracy": float("nan")}  # fmt: skip
            continue
        suspect = api.analyze(attacked(name, marked, mesh, seed))
        for v, k in keys.items():
            det = api.detect(suspect, k, owners, len(owners))
            guilty = -det["owner-0"].log10_false_alarm if name != "unmarked" else None
            acc = det["owner-0"].bit_accuracy if name != "unmarked" else None
            innocent = max(-det[o].log10_false_alarm for o in owners
                           if o != "owner-0" or name == "unmarked")  # fmt: skip
            rows[v]["attacks"][name] = {"owner": guilty, "innocent": innocent, "accuracy": acc}
    return list(rows.values())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["blob", "horse"])
    parser.add_argument("--bits", nargs="+", type=int, default=[64])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=["normal", "antipodal"])
    parser.add_argument("--snr", type=float, default=60.0)
    parser.add_argument("--snr-all", action="store_true")
    parser.add_argument("--more", action="store_true", help="the other attacks (MORE) too")
    parser.add_argument("--no-nobias", action="store_true",
                        help="do not read antipodal copies without their bias too")
    parser.add_argument("--owners", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--from-json", type=Path, nargs="+", default=None,
                        help="report these runs' rows instead of running")  # fmt: skip
    args = parser.parse_args(argv)
    machine, start = common.machine(), time.perf_counter()
    if args.from_json:
        rows = [r for p in args.from_json for r in json.loads(p.read_text())]
        lines = report(rows, machine, 0.0)
        shown = ", ".join(f"`{p}`" for p in args.from_json)
        lines.insert(5, "- rows from (not run here): " + shown)
    else:
        names = tuple(ATTACKS + MORE) if args.more else tuple(ATTACKS)
        jobs = [(m, b, s, v, target_snr(m, b, args.snr, args.snr_all), args.owners, names,
                 not args.no_nobias)
                for m in args.models for b in args.bits for s in range(args.seeds)
                for v in args.variants]  # fmt: skip
        with ProcessPoolExecutor(args.workers) as pool:
            rows = [r for rs in pool.map(job, *zip(*jobs, strict=True)) for r in rs]
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
        lines = report(rows, machine, time.perf_counter() - start)
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    return 0


def report(rows: list[dict], machine: str, wall: float) -> list[str]:
    present = {r["variant"] for r in rows}
    variants = [v for v in VARIANTS if v in present]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["model"], r["bits"]), {}).setdefault(r["variant"], []).append(r)
    lines = [
        "# Issue 10's noise cells, key variants on the same secrets (`noise2.py`)",
        "",
        f"- command: `{common.command_line()}` (with `MESHMARK_MODELS=/work/shared/models`)",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {machine}; wall {wall:.0f} s",
        "- what: this script's docstring. Cell: owner -log10 p mean / worst seed / most "
        "significant innocent; **bold** = named in every seed (p <= 1e-6, innocents > 1e-2)",
        "",
    ]
    for (model, bits), by in groups.items():
        n = min(len(v) for v in by.values())
        target = next(iter(by.values()))[0]["target"]
        lines += [f"## {model}, {bits} bits, {n} seeds, target {target:.2f} dB", "",
                  "| | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
        for label, k, fmt in (("QIM step", "step", "{:.5f}"), ("SNR dB", "snr", "{:.2f}"),
                              ("MSDM", "msdm", "{:.4f}"), ("max move / diag", "max_move", "{:.5f}"),
                              ("key CPU s", "key_s", "{:.2f}")):  # fmt: skip
            lines.append(f"| {label} (median) | " + " | ".join(
                fmt.format(float(np.median([r[k] for r in by[v]]))) if v in by else "-"
                for v in variants) + " |")
        for name in [a for a in ATTACKS + MORE if all(a in r["attacks"] for r in rows)]:
            cells = []
            for v in variants:
                if v not in by:
                    cells.append("-")
                    continue
                a = [r["attacks"][name] for r in by[v]]
                inn = max(x["innocent"] for x in a)
                if name == "unmarked":
                    cells.append(f"innocent {inn:.1f}" + (" ok" if inn < 2 else " **FALSE**"))
                    continue
                own_ = [x["owner"] for x in a]
                named = all(x["owner"] >= 6 for x in a) and all(x["innocent"] < 2 for x in a)
                acc = np.mean([x["accuracy"] for x in a])
                text = f"{np.mean(own_):.1f} / {min(own_):.1f} / {inn:.1f}"
                text += f" ({100 * acc:.0f} %)" if np.isfinite(acc) else ""
                cells.append(f"**{text}**" if named else text)
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
