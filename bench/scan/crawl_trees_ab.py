"""Whole-process A/B of the crawl: bench/scan/crawl.py's ``meshmark scan --json --workers W
f1 ... f200`` (its registry and suspects under ``--work``, built by it), run alternately from
two snapshots (``git archive``) of the sources: ``--base`` and ``--branch`` (default HEAD), each
under ``--trees`` with a copy of this worktree's venv pointed at it (its editable finder's
paths and its scripts' first lines rewritten), so that editing the worktree during the runs
changes neither. Each snapshot first scans ``--warm`` suspects (not counted) to fill its fresh
numba cache. Prints each run's CPU seconds (the process, its fork server and workers, as
crawl.py samples them), wall seconds and load, and whether every run's JSON is byte-identical
to the first one's (the same verdicts and scores).

    python bench/scan/crawl_trees_ab.py --base 639d459 --work /tmp/crawlblind2 \
        --trees /tmp/crawlblind2_trees [--rounds 2] [--every 4]
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import crawl  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def snapshot(rev: str, trees: Path) -> Path:
    """``rev``'s sources under ``trees`` with a venv that imports meshmark from them."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True,
                         capture_output=True, text=True).stdout.strip()  # fmt: skip
    tree = trees / sha
    if not (tree / ".venv").is_dir():
        tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha], check=True,
                                 capture_output=True).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        venv = ROOT / ".venv"
        subprocess.run(["cp", "-a", str(venv), str(tree / ".venv")], check=True)
        for path in list((tree / ".venv").rglob("__editable__*finder.py")) + [
            p for p in (tree / ".venv" / "bin").iterdir() if p.is_file() and not p.is_symlink()
        ]:
            try:
                text = path.read_text()
            except UnicodeDecodeError:
                continue
            path.write_text(text.replace(str(venv), str(tree / ".venv"))
                            .replace(f"'{ROOT}/", f"'{tree}/"))  # fmt: skip
    return tree


def run(manifest: dict, workers: int, tree: Path, files: list[str] | None = None) -> dict:
    exe = tree / ".venv" / "bin" / "meshmark"
    saved = crawl.meshmark_command
    crawl.meshmark_command = lambda: [str(exe)]
    try:
        if files is None:
            return crawl.whole_process(manifest, workers)
        return crawl.whole_process({**manifest, "suspects": [{"file": f} for f in files]},
                                   workers)  # fmt: skip
    finally:
        crawl.meshmark_command = saved


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--assets", type=int, default=60)
    parser.add_argument("--branch", default="HEAD")
    parser.add_argument("--trees", type=Path, required=True)
    parser.add_argument("--warm", type=int, default=20)
    parser.add_argument("--every", type=int, default=1,
                        help="time every N-th suspect only (the mix kept; a shorter run)")
    args = parser.parse_args()
    manifest = crawl.build(args.work, args.assets, 4, 1.0)
    manifest = {**manifest, "suspects": manifest["suspects"][:: args.every]}
    print("suspects timed", len(manifest["suspects"]), dict(collections.Counter(
        s["kind"] for s in manifest["suspects"])))  # fmt: skip
    trees = {"base": snapshot(args.base, args.trees), "branch": snapshot(args.branch, args.trees)}
    print("trees", {k: str(v) for k, v in trees.items()}, flush=True)
    warm = [s["file"] for s in manifest["suspects"][:: max(1, len(manifest["suspects"])
                                                            // max(1, args.warm))]]
    for name, tree in trees.items():
        r = run(manifest, 1, tree, warm[: args.warm])
        print(f"warm-up {name}: exit {r['returncode']}, CPU {r['cpu_s']:.1f} s", flush=True)
    first = None
    cpu: dict[str, list[float]] = {"base": [], "branch": []}
    for rnd in range(args.rounds):
        order = ["base", "branch"] if rnd % 2 == 0 else ["branch", "base"]
        for name in order:
            r = run(manifest, args.workers, trees[name])
            digest = hashlib.sha256(r["stdout"].encode()).hexdigest()[:16]
            first = first or digest
            cpu[name].append(r["cpu_s"])
            n = len(manifest["suspects"])
            print(f"round {rnd + 1} {name}: CPU {r['cpu_s']:.1f} s ({1e3 * r['cpu_s'] / n:.0f} ms "
                  f"per file), wall {r['wall_s']:.1f} s, exit {r['returncode']}, JSON {digest} "
                  f"(= first: {digest == first}), load {r['load_before']} -> {r['load_after']}",
                  flush=True)  # fmt: skip
    for name, values in cpu.items():
        print(name, "CPU s per run", [round(v, 1) for v in values])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
