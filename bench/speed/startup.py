"""Where a whole-process ``meshmark embed`` / ``scan`` spends its CPU outside the mesh work: the
collector's passes, the interpreter's exit, against the command's total.

Each run is a fresh process that does what the console script does (``sys.argv`` set, then
``meshmark.pipeline.cli.main()``), in a fresh registry home: ``embed FILE --owner x`` of a new
asset, then ``scan`` of its copy. ``gc.callbacks`` time every collection (CPU seconds); an
``atexit`` hook reads the process's CPU before the interpreter's exit; the parent reads the
child's whole CPU from its rusage, so exit = whole - before exit. ``--base DIR`` also runs an
older checkout laid out as an importable ``meshmark`` package (DIR/meshmark/{core,db,...}),
alternated with this worktree round by round, so both see the same machine load.

    python bench/speed/startup.py FILE --rounds 3 [--base DIR] [--out bench/speed/STARTUP.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

WORKER = r"""
import atexit, gc, json, sys, time
spent = [0.0, 0]
start = [0.0]
def timer(phase, info):
    if phase == "start":
        start[0] = time.process_time()
    else:
        spent[0] += time.process_time() - start[0]
        spent[1] += 1
gc.callbacks.append(timer)
def report():
    sys.stderr.write("\nSTARTUP " + json.dumps({"collector": spent[0], "collections": spent[1],
                     "before_exit": time.process_time()}) + "\n")
atexit.register(report)
sys.argv = ["meshmark", *sys.argv[1:]]
from meshmark.pipeline.cli import main
main()
"""


def run(args: list[str], env: dict[str, str]) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run([sys.executable, "-c", WORKER, *args], env=env, capture_output=True,
                       text=True)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{args[0]} exited {p.returncode}: {p.stderr[-1500:]}")
    line = next(x for x in p.stderr.splitlines() if x.startswith("STARTUP "))
    row = json.loads(line[len("STARTUP "):])
    row["whole"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    row["exit"] = row["whole"] - row["before_exit"]
    row["stdout"] = p.stdout
    return row


def one_round(path: Path, root: Path, base: str | None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if base:
        env["PYTHONPATH"] = base
    home, out = root / "home", root / "out"
    for d in (home, out):
        shutil.rmtree(d, ignore_errors=True)
    out.mkdir()
    env["MESHMARK_HOME"] = str(home)
    for args in (["init"], ["owners", "add", "x"]):
        run(args, env)
    embed = run(["embed", str(path), "--owner", "x", "--out", str(out)], env)
    marked = next(out.rglob(f"*{path.suffix}"))
    scan = run(["scan", str(marked), "--json"], env)
    assert json.loads(scan.pop("stdout"))["verdict"] == "match"
    embed.pop("stdout")
    return {"embed": embed, "scan": scan, "load": Path("/proc/loadavg").read_text().split()[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("file", type=Path)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--base", default=None, help="an older checkout as an importable package")
    ap.add_argument("--out", default=None, help="JSON to write (default: print only)")
    args = ap.parse_args(argv)
    sides = [("base", args.base), ("this", None)] if args.base else [("this", None)]
    rows: dict[str, list[dict]] = {name: [] for name, _ in sides}
    with tempfile.TemporaryDirectory(prefix="meshmark-startup-") as tmp:
        for k in range(args.rounds):
            for name, base in sides:
                row = one_round(args.file.resolve(), Path(tmp), base)
                rows[name].append(row)
                cells = [f"{c} {row[c]['whole']:.2f} CPU s (collector {row[c]['collector']:.2f} "
                         f"in {row[c]['collections']}, exit {row[c]['exit']:.2f})"
                         for c in ("embed", "scan")]  # fmt: skip
                print(f"[startup] round {k + 1} {name}: {', '.join(cells)}, load {row['load']}",
                      flush=True)  # fmt: skip
    print(f"\nmedians over {args.rounds} rounds ({args.file.name}), CPU seconds:")
    print("| side | command | whole process | collector during the run | collections "
          "| interpreter exit |")
    print("|---|---|---|---|---|---|")
    for name, _ in sides:
        for c in ("embed", "scan"):
            med = {f: statistics.median(r[c][f] for r in rows[name])
                   for f in ("whole", "collector", "collections", "exit")}  # fmt: skip
            print(f"| {name} | {c} | {med['whole']:.2f} | {med['collector']:.2f} "
                  f"| {med['collections']:.0f} | {med['exit']:.2f} |")
    if args.out:
        Path(args.out).write_text(json.dumps({"file": str(args.file), "rounds": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
