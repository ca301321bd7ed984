"""Pipeline benchmark: whole-process ``meshmark batch`` (1 and 2 workers, 3 owners vs 1), latency.

    python bench/pipeline/run.py [--models 100] [--owners 3] [--bits 64] [--subdivisions 4]
                                 [--rounds 2] [--drops 10] [--workers 1,2]

Throughput: ``meshmark batch MODELS --out OUT --owner ... --workers W --json`` run as a user runs
it, in a subprocess (interpreter start, imports, the process pool, the registry), timed from
launch to exit, over N generated models (organic blobs, 2,562 vertices at the default
``--subdivisions 4``, one seed each so every file is a new asset with its own key) on a fresh
SQLite registry per run. Four sides: {3 owners, 1 owner} x {1, 2 workers} (``--workers``), run
``--rounds`` times in alternating order (the machine's load drifts; ratios are taken within a
round), the
load average printed beside each run, with the CPU seconds of the process and its pool (less
sensitive than wall time to a machine shared with other work). Ratios: 2 workers' speed over
1 (target >= 1.8x) and the wall time of 3 owners over 1 owner (target <= 1.3x).
Latency: a real ``meshmark watch`` (stability 0.5 s) and ~10 drops one after another, from the
rename into the INBOX to the ``delivered`` log line: median and p95. Prints Markdown tables
(paste into RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import blob

OWNERS = ("alice", "bob", "carol", "dave", "erin")


def make_models(folder: Path, n: int, subdivisions: int = 4) -> None:
    """``n`` distinct organic models (generated blobs, one seed each: distinct assets)."""
    for i in range(n):
        mesh = blob(subdivisions, seed=100 + i)
        write_ply_mesh(folder / f"set{i % 10}" / f"m{i:03d}.ply", mesh.vertices, mesh.faces)


def fresh_home(root: Path, name: str, owners: list[str], bits: int):
    home = root / name
    settings = load_settings(home=home, environ={}, n_bits=bits)
    repo = open_repository(settings, create=True)
    for owner in owners:
        repo.add_owner(owner)
    return settings, repo


def load_average() -> str:
    """The 1-minute load average (the machine may be shared: print it beside every figure)."""
    return Path("/proc/loadavg").read_text().split()[0]


def cli_env(home: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(home)
    return env


def batch_process(
    root: Path, models: Path, owners: list[str], workers: int, bits: int, tag: str
) -> dict:
    """One whole-process ``meshmark batch`` on a fresh registry: its summary and wall time."""
    settings, repo = fresh_home(root, f"home-{tag}", owners, bits)
    repo.close()
    command = [sys.executable, "-m", "meshmark.pipeline.cli", "batch", str(models),
               "--out", str(root / f"out-{tag}"), "--workers", str(workers),
               "--bits", str(bits), "--json"]
    for owner in owners:
        command += ["--owner", owner]
    load = load_average()
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    done = subprocess.run(command, env=cli_env(settings.home), capture_output=True, text=True)
    wall = time.perf_counter() - started
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the pool processes roll up too
    cpu = (cpu_after.ru_utime - cpu_before.ru_utime) + (cpu_after.ru_stime - cpu_before.ru_stime)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary["failed"] == 0 and summary["delivered"] == len(owners) * summary["files"]
    return {**summary, "wall": wall, "cpu": cpu, "load": load, "owners": len(owners),
            "workers": workers}


def latency(root: Path, drops: int, bits: int, stability: float) -> list[float]:
    settings, repo = fresh_home(root, "home-daemon", ["alice"], bits)
    repo.close()
    inbox, outbox = root / "inbox", root / "outbox"
    (inbox / "alice").mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(settings.home)
    daemon = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "meshmark.pipeline.cli",
            "watch",
            str(inbox),
            "--out",
            str(outbox),
            "--stability",
            str(stability),
            "--bits",
            str(bits),
        ],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert daemon.stdout is not None
    json.loads(daemon.stdout.readline())  # "started"
    mesh = blob(4)
    samples = []
    try:
        for i in range(drops):
            staging = root / f"drop{i}.ply"
            write_ply_mesh(staging, mesh.vertices * (2.0 + 0.01 * i), mesh.faces)
            dropped = time.time()
            os.replace(staging, inbox / "alice" / f"d{i}.ply")
            while True:
                event = json.loads(daemon.stdout.readline())
                if event["event"] in ("delivered", "quarantined"):
                    break
            assert event["event"] == "delivered", event
            samples.append(datetime.fromisoformat(event["ts"]).timestamp() - dropped)
    finally:
        daemon.terminate()
        daemon.wait(timeout=20)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=100)
    parser.add_argument("--owners", type=int, default=3)
    parser.add_argument("--bits", type=int, default=64)
    parser.add_argument("--subdivisions", type=int, default=4, help="blob size: 4 = 2,562 vertices")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--drops", type=int, default=10, help="daemon latency drops (0: skip)")
    parser.add_argument("--stability", type=float, default=0.5)
    parser.add_argument("--workers", default="1,2", help="worker counts to run, e.g. 1")
    args = parser.parse_args()
    owners = list(OWNERS[: args.owners])
    counts = [int(w) for w in args.workers.split(",")]
    sides = [(n, w) for n in (len(owners), 1) for w in counts]
    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="meshmark-bench-") as tmp:
        root = Path(tmp)
        models = root / "models"
        make_models(models, args.models, args.subdivisions)
        n_vertices = blob(args.subdivisions).n_vertices
        for round_ in range(args.rounds):
            order = sides if round_ % 2 == 0 else sides[::-1]
            for n_owners, workers in order:
                tag = f"r{round_}-o{n_owners}-w{workers}"
                run = batch_process(root, models, owners[:n_owners], workers, args.bits, tag)
                runs.append({**run, "round": round_})
                print(f"  {tag}: {run['wall']:.1f} s (load {run['load']})", file=sys.stderr)
        samples = latency(root, args.drops, args.bits, args.stability) if args.drops else []
    print(
        f"whole-process `meshmark batch`: {args.models} models, {n_vertices} vertices, "
        f"{args.bits} bits, in-process executor, {os.cpu_count()} CPUs, "
        f"load average at the end {load_average()}\n"
    )
    print("| round | owners | workers | load avg at start | wall s | CPU s | copies | models/min |")
    print("|---|---|---|---|---|---|---|---|")
    for run in runs:
        print(
            f"| {run['round'] + 1} | {run['owners']} | {run['workers']} | {run['load']} | "
            f"{run['wall']:.1f} | {run['cpu']:.1f} | {run['delivered']} | "
            f"{60 * args.models / run['wall']:.1f} |"
        )
    print("\n| round | 2 workers vs 1, 3 owners | 2 workers vs 1, 1 owner "
          "| 3 owners / 1 owner, 1 worker (wall; CPU) "
          "| 3 owners / 1 owner, 2 workers (wall; CPU) |")
    print("|---|---|---|---|---|")
    for round_ in range(args.rounds):
        wall = {(r["owners"], r["workers"]): r["wall"] for r in runs if r["round"] == round_}
        cpu = {(r["owners"], r["workers"]): r["cpu"] for r in runs if r["round"] == round_}
        many = len(owners)
        def ratio(table: dict, a: tuple[int, int], b: tuple[int, int]) -> str:
            return f"{table[a] / table[b]:.2f}x" if a in table and b in table else "-"

        print(
            f"| {round_ + 1} | {ratio(wall, (many, 1), (many, 2))} "
            f"| {ratio(wall, (1, 1), (1, 2))} "
            f"| {ratio(wall, (many, 1), (1, 1))}; {ratio(cpu, (many, 1), (1, 1))} "
            f"| {ratio(wall, (many, 2), (1, 2))}; {ratio(cpu, (many, 2), (1, 2))} |"
        )
    if samples:
        samples.sort()
        p95 = samples[min(len(samples) - 1, round(0.95 * (len(samples) - 1)))]
        print(
            f"\ndaemon latency, drop -> delivered ({len(samples)} drops, stability "
            f"{args.stability} s): median {statistics.median(samples):.2f} s, p95 {p95:.2f} s, "
            f"max {samples[-1]:.2f} s"
        )


if __name__ == "__main__":
    main()
