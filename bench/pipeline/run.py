"""Pipeline benchmark: ``batch`` throughput with 1 and 2 worker processes, daemon latency.

    /work/venv/bin/python bench/pipeline/run.py [--models 100] [--owners 3] [--bits 64]
                                                [--subdivisions 4]

Throughput: ``run_batch`` over N generated models (organic blobs, 2,562 vertices at the
default ``--subdivisions 4``, one seed each so every file is a new asset with its own key) x 3
owners, on a fresh SQLite registry per run, in-process executor with 1 and then 2 worker
processes; models per minute and vertices (of delivered copies) per second of wall time.
Latency: a real ``meshmark watch`` (stability 0.5 s) and ~10 drops one after another, from the
rename into the INBOX to the ``delivered`` log line: median and p95. Prints a Markdown table
(paste into RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from meshmark.pipeline.batch import run_batch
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


def throughput(root: Path, models: Path, owners: list[str], workers: int, bits: int) -> dict:
    settings, repo = fresh_home(root, f"home-{workers}", owners, bits)
    try:
        summary = run_batch(
            models,
            root / f"out-{workers}",
            owner_ids=owners,
            settings=settings,
            repo=repo,
            workers=workers,
        )
    finally:
        repo.close()
    assert summary.failed == 0, summary.failures
    return summary.to_dict()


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
    parser.add_argument("--drops", type=int, default=10)
    parser.add_argument("--stability", type=float, default=0.5)
    args = parser.parse_args()
    owners = list(OWNERS[: args.owners])
    with tempfile.TemporaryDirectory(prefix="meshmark-bench-") as tmp:
        root = Path(tmp)
        models = root / "models"
        make_models(models, args.models, args.subdivisions)
        n_vertices = blob(args.subdivisions).n_vertices
        runs = {w: throughput(root, models, owners, w, args.bits) for w in (1, 2)}
        samples = latency(root, args.drops, args.bits, args.stability)
    print(
        f"batch: {args.models} models x {len(owners)} owners, {n_vertices} vertices, "
        f"{args.bits} bits, in-process executor, {os.cpu_count()} CPUs\n"
    )
    print("| workers | wall s | copies | models/min | vertices/s | speed-up |")
    print("|---|---|---|---|---|---|")
    base = runs[1]["seconds"]
    for w, run in runs.items():
        print(
            f"| {w} | {run['seconds']:.1f} | {run['delivered']} | "
            f"{run['models_per_minute']:.1f} | {run['vertices_per_second']:.0f} | "
            f"{base / run['seconds']:.2f}x |"
        )
    samples.sort()
    p95 = samples[min(len(samples) - 1, round(0.95 * (len(samples) - 1)))]
    print(
        f"\ndaemon latency, drop -> delivered ({len(samples)} drops, stability "
        f"{args.stability} s): median {statistics.median(samples):.2f} s, p95 {p95:.2f} s, "
        f"max {samples[-1]:.2f} s"
    )


if __name__ == "__main__":
    main()
