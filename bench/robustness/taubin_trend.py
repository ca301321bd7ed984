"""Before / after of the Taubin-trend reading hypothesis (``reading.TAUBIN_TREND``), through the
product's own scan, on scan.py's registries and attacked copies (same cache, same secrets).

Every suspect (scan.py's Wang et al. 2010 attacks of owner-0's copy and of the unmarked source;
the averages of 2-4 copies; the delivered copy and the source) is scanned twice in the same
process, alternately: with the hypothesis ("after") and with ``reading.TAUBIN_TREND`` = False
("before": the reading and the correction exactly as before it). CPU time (``process_time``) of
each scan is kept, so the cost is an A/B under the same load. ``--prepare``: only make the
registries and attacked copies (no scan), to build the cache.

    MESHMARK_MODELS=/work/shared/models nice -n 10 python bench/robustness/taubin_trend.py \
        --models dragon,rounded_box --seeds 2 --cache /tmp/taubin-cache --out /tmp/taubin.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402
import scan as S  # noqa: E402


def scan_ab(path: Path, settings, repo, guilty: list[str], variant: str) -> dict:
    """scan.py's ``scan`` of ``path`` with (``after``) or without (``before``) the hypothesis,
    with the scan's CPU time."""
    from meshmark.core.robust import reading

    saved = reading.TAUBIN_TREND
    reading.TAUBIN_TREND = variant == "after"
    try:
        t = time.process_time()
        out = S.scan(path, settings, repo, guilty)
        out["cpu"] = time.process_time() - t
    finally:
        reading.TAUBIN_TREND = saved
    return out


def job(model: str, n_bits: int, seed: int, cache: str, prepare: bool) -> dict:
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.attacks import average

    root = Path(cache) / S.embed_hash() / f"{model}-{n_bits}-s{seed}"
    root.mkdir(parents=True, exist_ok=True)
    settings, repo, copies = S.register(root, model, n_bits, seed)
    rows = []
    try:
        source = S.read_copy(Path(copies["source"]))
        marked = S.read_copy(Path(copies[S.OWNERS[0]]))
        for name in S.ATTACKS_64:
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
                        suspect = (average([S.read_copy(Path(copies[o])) for o in guilty])
                                   if fn is None else fn(mesh))  # fmt: skip
                        path.parent.mkdir(exist_ok=True)
                        write_ply_mesh(path, suspect.vertices, suspect.faces)
                if prepare:
                    continue
                for variant in ("before", "after"):
                    row[f"{side}_{variant}"] = scan_ab(path, settings, repo, guilty, variant)
                print(f"{model} s{seed} {side:8s} {name:22s} "
                      + "  ".join(f"{v} {row[f'{side}_{v}']['owner']:7.2f} / "
                                  f"{row[f'{side}_{v}']['wrong']:6.2f} "
                                  f"({row[f'{side}_{v}']['cpu']:5.2f} s)"
                                  for v in ("before", "after")), flush=True)  # fmt: skip
            rows.append(row)
    finally:
        repo.close()
    return {"model": model, "bits": n_bits, "seed": seed, "rows": rows}


def render(results: list[dict], wall: float) -> str:
    lines = [
        f"- command: `{common.command_line()}`",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {common.machine()}; wall {wall:.0f} s",
        "",
        "| model | seed | attack | before: owner / wrong | after: owner / wrong | named before "
        "-> after | CPU s before / after |",
        "|---|---|---|---|---|---|---|",
    ]
    cpu = {(side, v): 0.0 for side in ("marked", "unmarked") for v in ("before", "after")}
    false = {"before": 0, "after": 0}
    worst = {"before": 0.0, "after": 0.0}
    for r in results:
        for row in r["rows"]:
            for side in ("marked", "unmarked"):
                if f"{side}_before" not in row:
                    continue
                b, a = row[f"{side}_before"], row[f"{side}_after"]
                for v, x in (("before", b), ("after", a)):
                    cpu[(side, v)] += x["cpu"]
                    if side == "unmarked":
                        false[v] += int(x["verdict"] == "match")
                        worst[v] = max(worst[v], -x["wrong"] + 0.0)
                if side != "marked":
                    continue
                lines.append(
                    f"| {r['model']} | {r['seed']} | {row['attack']} | "
                    f"{-b['owner'] + 0.0:.2f} / {-b['wrong'] + 0.0:.2f} | "
                    f"{-a['owner'] + 0.0:.2f} / {-a['wrong'] + 0.0:.2f} | "
                    f"{'yes' if b['named'] else 'no'} -> {'yes' if a['named'] else 'no'} | "
                    f"{b['cpu']:.2f} / {a['cpu']:.2f} |"
                )
    lines += [
        "",
        f"- marked suspects' scan CPU: before {cpu[('marked', 'before')]:.1f} s, after "
        f"{cpu[('marked', 'after')]:.1f} s; unmarked: before {cpu[('unmarked', 'before')]:.1f}"
        f" s, after {cpu[('unmarked', 'after')]:.1f} s",
        f"- false matches on unmarked suspects: before {false['before']}, after "
        f"{false['after']}; largest owner -log10 p on them: before {worst['before']:.2f}, after "
        f"{worst['after']:.2f}",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="dragon,rounded_box")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default="/tmp/meshmark-bench-robustness")
    ap.add_argument("--prepare", action="store_true", help="make the cache only")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    jobs = [(m, 64, s, args.cache, args.prepare)
            for m in args.models.split(",") for s in range(args.seeds)]  # fmt: skip
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(job, *zip(*jobs, strict=True)))
    if args.prepare:
        return 0
    text = render(results, time.perf_counter() - t0)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
