"""Issue 10: the default fingerprint's length, measured: 64 vs 128 vs 256 bits on the same seeds.

Every length goes through ``scan.py``'s registry path and all of its attacks (Wang et al. 2010's,
noise, 90 % simplification, collusion of 2-4 copies; ``scan.py`` itself runs 256 bits on the
collusion rows only): the same registration per (model, bits, seed) with the same reproducible
secret and noise seed, the same cache layout (so ``scan.py`` and this script share registrations
and attacked copies), the same **named** rule. Only the product's reading is scanned (no
``TREND_GAIN`` = 0 column). Negatives: the unmarked source and every attack of it, scanned
against the same registry.

Costs per (model, bits, seed), in process on the same analysis: ``create_key`` and ``embed``
CPU time (``process_time``), the key's serialised size (``AssetKey.to_bytes``, what the registry
encrypts), the marked copy's SNR, its RMS / Hausdorff distance to the original (MeshLab's
sampled filter, % of the bbox diagonal) and its MSDM (``msdm.py``); from the registry path: CPU
time of each ``scan_file``. ``--recost`` recomputes only these costs into an earlier run's JSON.

Jobs are ordered seed-major and each result is written to ``--out``'s JSON as it arrives, so a
run cut short still leaves whole seeds.

    python bench/robustness/codeword_length.py --models bunny --bits 64,256 --seeds 1  # quick
    python bench/robustness/codeword_length.py --seeds 2 --workers 2 --out /tmp/length.md
    python bench/robustness/codeword_length.py --render /tmp/length.json   # table from JSON
    python bench/robustness/codeword_length.py --recost /tmp/length.json   # costs again
    python bench/robustness/codeword_length.py --leaks /tmp/64.json,/tmp/128.json  # leaks
    python bench/robustness/codeword_length.py --msdm-snr 58,60,62,64   # MSDM against SNR
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402
import msdm  # noqa: E402  bench/robustness/msdm.py
import scan as S  # noqa: E402  bench/robustness/scan.py

common.limit_threads()

import numpy as np  # noqa: E402

ATTACKS = S.ATTACKS_64


def costs(model: str, n_bits: int, seed: int, snr_db: float = 60.0) -> dict:
    """Key and embed cost of one owner's copy at ``n_bits``, and what the mark costs the mesh."""
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.mesh import Mesh

    mesh = S.load(model)
    analysis = api.analyze(mesh)
    secret = hashlib.sha256(f"meshmark bench/robustness/scan {model} {n_bits} {seed}".encode())
    t = time.process_time()
    key = api.create_key(analysis, n_bits=n_bits, secret=secret.digest())
    key_s = time.process_time() - t
    bits = owner_codeword(key.secret, S.OWNERS[0], n_bits)
    t = time.process_time()
    res = api.embed(analysis, key, bits, target_snr_db=snr_db)
    embed_s = time.process_time() - t
    marked = Mesh.from_arrays(res.vertices, mesh.faces)
    return {
        "key_cpu_s": key_s,
        "embed_cpu_s": embed_s,
        "key_bytes": len(key.to_bytes()),
        "snr_db": float(res.snr_db),
        "mark_distance": S.distance(mesh, marked),
        "msdm": msdm.msdm(mesh.vertices, res.vertices, mesh.faces),
    }


def scan_cpu(path: Path, settings, repo, guilty: list[str]) -> dict:
    t = time.process_time()
    out = S.scan(path, settings, repo, guilty)
    out["cpu_s"] = time.process_time() - t
    return out


def job(model: str, n_bits: int, seed: int, cache: str, snr_db: float = 60.0) -> dict:
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.attacks import average

    at = "" if snr_db == 60.0 else f"-{snr_db:g}dB"
    root = Path(cache) / S.embed_hash() / f"{model}-{n_bits}-s{seed}{at}"
    root.mkdir(parents=True, exist_ok=True)
    fresh = not (root / "copies.json").is_file()
    t0 = time.perf_counter()
    settings, repo, copies = S.register(root, model, n_bits, seed, snr_db)
    register_s = time.perf_counter() - t0 if fresh else None
    rows = []
    try:
        source = S.read_copy(Path(copies["source"]))
        marked = S.read_copy(Path(copies[S.OWNERS[0]]))
        for name in ATTACKS:
            if name.startswith("collusion"):
                sides = [("marked", None, S.OWNERS[: int(name.split()[1])])]
            else:
                sides = [("marked", marked, S.OWNERS[:1]), ("unmarked", source, [])]
            row: dict = {"attack": name}
            for side, mesh, guilty in sides:
                if name == "none":
                    path = Path(copies[S.OWNERS[0] if side == "marked" else "source"])
                else:
                    path = root / "suspects" / f"{side}-{S.slug(name)}.ply"
                    if not path.is_file():
                        fn = S.attack_fn(name, seed)
                        suspect = (
                            average([S.read_copy(Path(copies[o])) for o in guilty])
                            if fn is None else fn(mesh)
                        )
                        path.parent.mkdir(exist_ok=True)
                        write_ply_mesh(path, suspect.vertices, suspect.faces)
                row[side] = scan_cpu(path, settings, repo, guilty)
            rows.append(row)
    finally:
        repo.close()
    return {
        "model": model,
        "bits": n_bits,
        "seed": seed,
        "snr_db": snr_db,
        "vertices": marked.n_vertices,
        "register_s": register_s,
        "costs": costs(model, n_bits, seed, snr_db),
        "rows": rows,
    }


def _cell(rows: list[dict]) -> str:
    own = -max(x["marked"]["owner"] for x in rows) + 0.0
    wrong = -min(x["marked"]["wrong"] for x in rows) + 0.0
    txt = f"{own:.1f} / {wrong:.1f}"
    return f"**{txt}**" if all(x["marked"]["named"] for x in rows) else txt


def render(results: list[dict], header: list[str]) -> str:
    models = list(dict.fromkeys(r["model"] for r in results))
    lengths = sorted({r["bits"] for r in results})
    seeds = sorted({r["seed"] for r in results})
    lines = [*header, ""]
    # keep only (model, seed) pairs measured at every length: the same seeds in every column
    have = {(r["model"], r["seed"], r["bits"]) for r in results}
    pairs = {(m, s) for m in models for s in seeds if all((m, s, b) in have for b in lengths)}
    sel = [r for r in results if (r["model"], r["seed"]) in pairs]
    lines += [
        f"Seeds measured at every length: {', '.join(f'{m} s{s}' for m, s in sorted(pairs))}.",
        "",
        "Cell: owner's -log10 p (collusion: best colluder) / most significant innocent's, worst "
        "seed, at " + " -> ".join(str(b) for b in lengths) + " bits; **bold** = named in every "
        "seed at that length.",
        "",
        "| attack | " + " | ".join(models) + " |",
        "|---|" + "---|" * len(models),
    ]
    named = {b: 0 for b in lengths}
    cells = 0
    for name in ATTACKS:
        out = []
        for m in models:
            parts = []
            for b in lengths:
                rows = [x for r in sel if r["model"] == m and r["bits"] == b
                        for x in r["rows"] if x["attack"] == name]  # fmt: skip
                if not rows:
                    parts.append("-")
                    continue
                parts.append(_cell(rows))
                if name != "none":
                    named[b] += all(x["marked"]["named"] for x in rows)
            cells += name != "none" and bool(parts) and parts[0] != "-"
            out.append(" -> ".join(parts))
        lines.append(f"| {name} | " + " | ".join(out) + " |")
    lines += ["", "Attacked cells named in every seed: " + ", ".join(
        f"{b} bits {named[b]} of {cells}" for b in lengths) + "."]
    wins = {b: [] for b in lengths}
    for name in ATTACKS:
        for m in models:
            got = {}
            for b in lengths:
                rows = [x for r in sel if r["model"] == m and r["bits"] == b
                        for x in r["rows"] if x["attack"] == name]  # fmt: skip
                if rows:
                    got[b] = all(x["marked"]["named"] for x in rows)
            for b in lengths:
                if got.get(b) and not all(got.values()):
                    wins[b].append(f"{name} / {m}")
            lost = [b for b in lengths if b in got and not got[b] and any(got.values())]
            for b in lost:
                wins.setdefault(f"lost {b}", []).append(f"{name} / {m}")
    for b in lengths:
        lost = wins.get(f"lost {b}", [])
        lines.append(f"- {b} bits: not named where another length is: "
                     f"{'; '.join(lost) if lost else 'none'}.")
    for b in lengths:
        acc = [x["marked"]["accuracy"] for r in sel if r["bits"] == b
               for x in r["rows"] if x["attack"] == "none"]  # fmt: skip
        lines.append(f"- {b} bits, unattacked copies: bit accuracy {100 * min(acc):.1f} % "
                     f"(lowest of {len(acc)}).")
    lines += ["", "Negatives and costs (median over models x seeds; CPU seconds):", "",
              "| bits | false matches / scans of unmarked | innocent named on a marked copy | "
              "max innocent -log10 p (unmarked) | key bytes | create_key CPU s | embed CPU s | "
              "SNR dB | mark RMS / Hausdorff % diag | MSDM | scan CPU s (marked) | scan CPU s "
              "(unmarked) |", "|---|" + "---|" * 11]
    for b in lengths:
        rs = [r for r in sel if r["bits"] == b]
        neg = [x["unmarked"] for r in rs for x in r["rows"] if "unmarked" in x]
        pos = [x["marked"] for r in rs for x in r["rows"]]
        c = [r["costs"] for r in rs]
        med = lambda k, c=c: float(np.median([x[k] for x in c]))  # noqa: E731
        lines.append(
            f"| {b} | {sum(x['verdict'] == 'match' for x in neg)} / {len(neg)} | "
            f"{sum(x['false_match'] for x in pos)} / {len(pos)} | "
            f"{max((-x['wrong'] for x in neg), default=0.0) + 0.0:.1f} | "
            f"{med('key_bytes'):,.0f} ({min(x['key_bytes'] for x in c):,}-"
            f"{max(x['key_bytes'] for x in c):,}) | {med('key_cpu_s'):.2f} | "
            f"{med('embed_cpu_s'):.2f} | {med('snr_db'):.2f} | "
            f"{100 * np.median([x['mark_distance']['rms'] for x in c]):.4f} / "
            f"{100 * np.median([x['mark_distance']['max'] for x in c]):.3f} | "
            f"{_msdm(c)} | "
            f"{np.median([x['cpu_s'] for x in pos]):.2f} | "
            f"{np.median([x['cpu_s'] for x in neg]):.2f} |"
        )
    return "\n".join(lines) + "\n"


def _msdm(costs: list[dict]) -> str:
    got = [x["msdm"] for x in costs if "msdm" in x]
    return f"{np.median(got):.3f} ({min(got):.3f}-{max(got):.3f})" if got else "-"


def msdm_curve(models: list[str], lengths: list[int], snrs: list[float]) -> str:
    """MSDM of owner-0's copy at each (length, SNR): what SNR gives one length another's MSDM."""
    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword

    lines = ["| model | bits | " + " | ".join(f"{x:g} dB" for x in snrs) + " |",
             "|---|---|" + "---|" * len(snrs)]
    for model in models:
        mesh = S.load(model)
        analysis = api.analyze(mesh)
        for b in lengths:
            secret = hashlib.sha256(f"meshmark bench/robustness/scan {model} {b} 0".encode())
            key = api.create_key(analysis, n_bits=b, secret=secret.digest())
            bits = owner_codeword(key.secret, S.OWNERS[0], b)
            got = []
            for snr in snrs:
                res = api.embed(analysis, key, bits, target_snr_db=snr)
                got.append(f"{msdm.msdm(mesh.vertices, res.vertices, mesh.faces):.3f}")
            lines.append(f"| {model} | {b} | " + " | ".join(got) + " |")
    return "\n".join(lines) + "\n"


def render_leaks(paths: list[Path]) -> str:
    """``bench/leaks/run.py --json`` files, one per length (``--bits``), side by side."""
    runs = {}
    for path in paths:
        rows = [r for r in json.loads(path.read_text()) if r["case"] != "_embed"]
        runs[path.stem] = rows
    names = list(runs)
    cases = list(dict.fromkeys(r["case"] for rs in runs.values() for r in rs))
    lines = ["| case | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for case in cases:
        cells = []
        for n in names:
            rs = [r for r in runs[n] if r["case"] == case]
            bad = [f"{r['model']} s{r['seed']}" for r in rs if not r["ok"]]
            miss = f" ({', '.join(bad)})" if bad else ""
            cells.append(f"{len(rs) - len(bad)}/{len(rs)}{miss}")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    for n in names:
        pos = [r for r in runs[n] if r["owner"] is not None]
        neg = [r for r in runs[n] if r["owner"] is None]
        ae = [r for r in pos if not r["case"].startswith("f ")]
        f = [r for r in pos if r["case"].startswith("f ")]
        lines.append(f"\n- {n}: (a)-(e) {sum(r['ok'] for r in ae)} of {len(ae)}, (f) "
                     f"{sum(r['ok'] for r in f)} of {len(f)}, negatives without a match "
                     f"{sum(r['ok'] for r in neg)} of {len(neg)}; scan wall s median "
                     f"{np.median([r['seconds'] for r in runs[n]]):.2f}, max "
                     f"{max(r['seconds'] for r in runs[n]):.2f}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="bunny,horse,dragon,blob,rounded_box")
    ap.add_argument("--bits", default="64,128,256")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--snr", type=float, default=60.0, help="target SNR of every copy (dB)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default="/tmp/meshmark-bench-robustness")
    ap.add_argument("--out", type=Path, default=Path("/tmp/codeword_length.md"))
    ap.add_argument("--render", type=Path, help="only render this JSON of an earlier run")
    ap.add_argument("--recost", type=Path, help="recompute the costs into this JSON, render it")
    ap.add_argument("--leaks", help="comma-separated bench/leaks/run.py --json files to compare")
    ap.add_argument("--msdm-snr", help="comma-separated SNRs: MSDM of seed 0's key at each")
    args = ap.parse_args(argv)
    header = [
        f"- command: `{common.command_line()}`",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {common.machine()}",
    ]
    if args.msdm_snr:
        print(msdm_curve(args.models.split(","), [int(b) for b in args.bits.split(",")],
                         [float(x) for x in args.msdm_snr.split(",")]))
        return 0
    if args.leaks:
        print(render_leaks([Path(x) for x in args.leaks.split(",")]))
        return 0
    if args.recost:
        results = json.loads(args.recost.read_text())
        for r in results:
            r["costs"] = costs(r["model"], r["bits"], r["seed"], r.get("snr_db", 60.0))
        args.recost.write_text(json.dumps(results, indent=1))
        args.render = args.recost
    if args.render:
        results = json.loads(args.render.read_text())
        print(render(results, header))
        return 0
    jobs = [(m, b, s, args.cache, args.snr) for s in range(args.seeds)
            for m in args.models.split(",") for b in map(int, args.bits.split(","))]  # fmt: skip
    t0 = time.perf_counter()
    results: list[dict] = []
    out_json = args.out.with_suffix(".json")
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(job, *j) for j in jobs]
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            out_json.write_text(json.dumps(results, indent=1))
            print(f"done {r['model']} {r['bits']} s{r['seed']} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    header.append(f"- wall {time.perf_counter() - t0:.0f} s; load at the end "
                  f"{Path('/proc/loadavg').read_text().split()[:3]}")
    text = render(results, header)
    print(text)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
