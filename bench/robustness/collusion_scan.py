"""Averaged copies through ``meshmark scan --json`` (the CLI, a fresh process per file), and the
scan's CPU time with the default score against the single-owner score on the same files.

For each model x seed: the registry of ``scan.py`` (``scan.register``: the real ``embed_file``
for 10 owners at the default SNR, reproducible secrets), cached under ``--cache``; suspects:
owner-0's delivered copy, the vertex average of owners 0..k-1's copies (k = 2, 3, 4) and the
unmarked source, each written as PLY. Each is scanned by the CLI (exit code, ``named``,
``collusion``, each named owner's -log10 p and ``colluding_with``; the child's CPU time from
``RUSAGE_CHILDREN``) and twice in this process by ``scan_file`` (CPU time, ``process_time``):
as the product scores, and with the colluder hypotheses switched off
(``collusion.hypotheses_for`` patched to 1: the single-owner score alone, the scan before them).
A row is **right** iff the exit code is 0 and every named owner is a colluder (1 and nobody named
for the unmarked source).

    python bench/robustness/collusion_scan.py --seeds 2 --out /tmp/collusion_scan.md
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

MODELS = ["bunny", "horse", "dragon", "blob", "rounded_box"]
SUSPECTS = ["single", "average 2", "average 3", "average 4", "unmarked"]


def _cli(path: Path, home: Path) -> tuple[int, dict, float]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(home)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", "scan", str(path),
                           "--json"], env=env, capture_output=True, text=True)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return done.returncode, json.loads(done.stdout), cpu


def _scan_cpu(path: Path, settings, repo, single_only: bool) -> tuple[float, list[str]]:
    from meshmark.core.robust import collusion
    from meshmark.pipeline.scan import scan_file

    saved = collusion.hypotheses_for
    if single_only:
        collusion.hypotheses_for = lambda n_owners, colluders: 1  # type: ignore[assignment]
    try:
        t = time.process_time()
        result = scan_file(path, settings=settings, repo=repo)
        return time.process_time() - t, [c.owner_id for c in result.named]
    finally:
        collusion.hypotheses_for = saved


def job(model: str, seed: int, cache: str) -> dict:
    import scan as robustness_scan

    from meshmark.plugins.formats import write_ply_mesh

    root = Path(cache) / f"{model}-64-{seed}-{robustness_scan.embed_hash()}"
    settings, repo, copies = robustness_scan.register(root, model, 64, seed)
    owners = robustness_scan.OWNERS
    rows = {}
    for name in SUSPECTS:
        if name == "single":
            path, guilty = copies[owners[0]], owners[:1]
        elif name == "unmarked":
            path, guilty = copies["source"], []
        else:
            k = int(name.split()[1])
            read = [robustness_scan.read_copy(copies[o]) for o in owners[:k]]
            path = root / "suspects" / f"average-{k}.ply"
            path.parent.mkdir(exist_ok=True)
            write_ply_mesh(path, np.mean([m.vertices for m in read], axis=0), read[0].faces)
            guilty = owners[:k]
        code, document, cli_cpu = _cli(path, settings.home)
        default_cpu, _ = _scan_cpu(path, settings, repo, single_only=False)
        single_cpu, single_named = _scan_cpu(path, settings, repo, single_only=True)
        named = {c["owner_id"]: c for c in document["named"]}
        right = (code == 0 and bool(named) and set(named) <= set(guilty)) if guilty else (
            code == 1 and not named)  # fmt: skip
        rows[name] = {
            "exit": code,
            "named": {o: [round(-c["log10_false_alarm"], 1), c["colluding_with"]]
                      for o, c in named.items()},  # fmt: skip
            "collusion": document["collusion"],
            "innocent": max((-c["log10_false_alarm"] for c in document["candidates"]
                             if c["owner_id"] not in guilty), default=0.0) + 0.0,  # fmt: skip
            "right": right,
            "single_named": single_named,
            "cli_cpu": cli_cpu,
            "default_cpu": default_cpu,
            "single_cpu": single_cpu,
        }
    repo.close()
    return {"model": model, "seed": seed, "rows": rows}


def render(results: list[dict], args, wall: float, load: str) -> str:
    lines = [
        "# Averaged copies through `meshmark scan --json` (`collusion_scan.py`)",
        "",
        f"- command: `{common.command_line()}` (with `MESHMARK_MODELS=/work/shared/models`)",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {load}; wall {wall:.0f} s",
        "- what: this script's docstring. Cell: exit code, owners named (-log10 p), worst seed "
        "first; **right** = every seed right. Last column: owners the single-owner score "
        "alone names (scan_file, same files).",
        "",
        "| model | suspect | exit | named (-log10 p) [colluding_with] | collusion | best "
        "innocent -log10 p | right | single-owner score names | scan CPU s default / "
        "single-owner |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for name, row in r["rows"].items():
            named = "; ".join(f"{o} ({v[0]}) [{', '.join(v[1])}]" for o, v in row["named"].items())
            lines.append(
                f"| {r['model']} s{r['seed']} | {name} | {row['exit']} | {named or '-'} | "
                f"{row['collusion']} | {row['innocent']:.1f} | "
                f"{'**right**' if row['right'] else 'WRONG'} | "
                f"{', '.join(row['single_named']) or '-'} | "
                f"{row['default_cpu']:.3f} / {row['single_cpu']:.3f} |"
            )
    rows = [row for r in results for row in r["rows"].values()]
    c = np.array([row["cli_cpu"] for row in rows])
    lines += ["", f"- right: {sum(row['right'] for row in rows)} of {len(rows)}"]
    for name in SUSPECTS:
        d = [r["rows"][name]["default_cpu"] for r in results]
        s = [r["rows"][name]["single_cpu"] for r in results]
        lines.append(f"- scan_file CPU s, {name} (median): default {np.median(d):.3f}, "
                     f"single-owner score {np.median(s):.3f}")  # fmt: skip
    lines += [
        f"- CLI process CPU s a file (median, imports included): {np.median(c):.2f}",
        "",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--cache", default="/tmp/meshmark-bench-collusion-scan")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    load = common.machine()
    t = time.perf_counter()
    results = [job(m, s, args.cache) for m in args.models.split(",") for s in range(args.seeds)]
    text = render(results, args, time.perf_counter() - t, load)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    return 0 if all(row["right"] for r in results for row in r["rows"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
