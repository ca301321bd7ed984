"""The product's score (colluder hypotheses, ``core.robust.collusion.DEFAULT_COLLUDERS``) against
the single-owner score alone (``colluders=1``), on the same keys and copies.

For each model x seed x payload: a key at the default SNR (60 dB) as the product makes it
(secret ``sha256(model, bits, seed)``), ``--owners`` owners (10) of whom 4 get copies;
suspects: owner 0's copy, owner 0's copy under 1 % and 2 % noise (seed 2009 + seed: what the
hypotheses cost a single leak), the vertex average of owners 0..k-1's copies for k = 2, 3, 4,
and the unmarked original. Each is scored against every owner (n_candidates = owners, as a
scan of one asset with that many owners; Bonferroni over the pose count too) with
``colluders`` = 1 and with detect's default. Cell: best guilty owner's -log10 p / best
innocent's, worst seed; **bold** = in every seed the guilty owner is at p <= 1e-6 and every
innocent above 1e-2. Detect time: CPU seconds (process_time) a suspect, median over suspects,
models and seeds.

    python bench/robustness/collusion.py --seeds 2 --bits 64 --out /tmp/collusion.md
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

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}
MODELS = ["bunny", "horse", "dragon", "blob", "rounded_box"]
SUSPECTS = ["single", "noise 1 %", "noise 2 %", "collusion 2", "collusion 3", "collusion 4",
            "unmarked"]  # fmt: skip
READINGS = {"single-owner": 1, "default": None}  # None: detect's default


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def job(model: str, n_bits: int, seed: int, n_owners: int = 10) -> dict:
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.robust.reading import detect
    from meshmark.testing import attacks

    OWNERS = [f"owner-{i}" for i in range(n_owners)]
    mesh = load(model)
    analysis = api.analyze(mesh)
    secret = hashlib.sha256(f"{model} {n_bits} {seed}".encode()).digest()
    key = api.create_key(analysis, n_bits, secret=secret)
    code = {o: owner_codeword(key.secret, o, n_bits) for o in OWNERS}
    copies = [api.embed(analysis, key, code[o]).vertices for o in OWNERS[:4]]
    out = {"model": model, "bits": n_bits, "seed": seed, "rows": {}}
    for name in SUSPECTS:
        guilty = OWNERS[:1]
        if name == "single":
            suspect = mesh.with_vertices(copies[0])
        elif name.startswith("noise"):
            level = float(name.split()[1]) / 100.0
            suspect = attacks.add_noise(mesh.with_vertices(copies[0]), level, seed=2009 + seed)
        elif name.startswith("collusion"):
            k = int(name.split()[1])
            suspect, guilty = mesh.with_vertices(np.mean(copies[:k], axis=0)), OWNERS[:k]
        else:
            suspect, guilty = mesh, []
        a2 = api.analyze(suspect)
        row = {}
        for reading, colluders in READINGS.items():
            t = time.process_time()
            kw = {} if colluders is None else {"colluders": colluders}
            scores = detect(a2, key, code, len(OWNERS), **kw)
            row[reading] = {
                "guilty": max((-scores[o].log10_false_alarm for o in guilty), default=0.0) + 0.0,
                "innocent": max(-scores[o].log10_false_alarm for o in OWNERS if o not in guilty)
                + 0.0,
                "seconds": time.process_time() - t,
            }
        out["rows"][name] = row
    return out


def render(results: list[dict], args, wall: float, load: str) -> str:
    lines = [
        "# The default score (colluder hypotheses) against the single-owner score (`collusion.py`)",
        "",
        f"- command: `{common.command_line()}` (with `MESHMARK_MODELS=/work/shared/models`)",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {load}; wall {wall:.0f} s",
        "- what: this script's docstring. Cell: best guilty owner's -log10 p / best innocent's "
        "(worst seed); **bold** = named in every seed (guilty <= 1e-6, innocents > 1e-2).",
        "",
    ]
    for bits in args.bits:
        lines += [f"## {bits} bits, 60 dB, {args.seeds} seed(s), {args.owners} owners", ""]
        models = [m for m in args.models if any(r["model"] == m for r in results)]
        lines.append("| suspect | reading | " + " | ".join(models) + " |")
        lines.append("|---|---|" + "---|" * len(models))
        for name in SUSPECTS:
            for reading in READINGS:
                cells = []
                for m in models:
                    rs = [r["rows"][name][reading] for r in results
                          if r["model"] == m and r["bits"] == bits]  # fmt: skip
                    g = min(r["guilty"] for r in rs)
                    i = max(r["innocent"] for r in rs)
                    named = name != "unmarked" and g >= 6.0 and i < 2.0
                    cell = f"{g:.1f} / {i:.1f}" if name != "unmarked" else f"- / {i:.1f}"
                    cells.append(f"**{cell}**" if named else cell)
                lines.append(f"| {name} | {reading} | " + " | ".join(cells) + " |")
        for reading in READINGS:
            t = [r["rows"][n][reading]["seconds"] for r in results if r["bits"] == bits
                 for n in SUSPECTS]  # fmt: skip
            lines.append(f"- detect CPU time, {reading}: median {np.median(t):.2f} s a suspect")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--bits", default="64")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--owners", type=int, default=10)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    args.models = args.models.split(",")
    args.bits = [int(b) for b in args.bits.split(",")]
    load = common.machine()
    t = time.perf_counter()
    jobs = [(m, b, s) for b in args.bits for m in args.models for s in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(job, *zip(*jobs, strict=True), [args.owners] * len(jobs)))
    text = render(results, args, time.perf_counter() - t, load)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
