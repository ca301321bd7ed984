"""Whole-process ``meshmark scan`` time of 10k-vertex suspects, this tree beside a baseline tree.

    python bench/leaks/whole_process.py --baseline /path/to/pkgdir [--runs 5]

``--baseline``: a folder holding a ``meshmark`` package of the baseline tree (folders ``core``,
``db``, ``plugins``, ``pipeline`` symlinked under ``meshmark/``, as ``tools/typecheck`` lays
them out), put first on ``PYTHONPATH`` for the baseline's processes; this tree's processes use
the installed (editable) meshmark. Each side gets its own registry (a fresh home: ``init``, one
owner, one embedded asset ``blob(5)`` of 10,242 vertices); the suspects are the same files:
``foreign`` (``blob(5, seed=11)``, never registered), ``marked`` (the delivered copy) and
``crop30+repose`` (the copy 30 % cut away, rotated, scaled 2.5x, moved ten radii). Runs alternate
the two sides; the table gives the median wall time of ``python -m meshmark.pipeline.cli scan
FILE --json`` (interpreter start and imports included) and the verdicts.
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
from pathlib import Path

import numpy as np

from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing.shapes import blob

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "scan"))

from common import command_line, git_revision, machine, now  # noqa: E402
from run import crop_and_repose  # noqa: E402  bench/scan/run.py


def cli(env: dict, *args: str) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", *args], env=env,
                         capture_output=True, text=True, timeout=600)
    return time.perf_counter() - t0, run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, required=True)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    load = machine()
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    with tempfile.TemporaryDirectory(prefix="meshmark-wholeproc-") as tmp:
        root = Path(tmp)
        model = root / "blob.ply"
        mesh = blob(5)
        write_ply_mesh(model, mesh.vertices, mesh.faces)
        foreign = root / "foreign.ply"
        other = blob(5, seed=11)
        write_ply_mesh(foreign, other.vertices, other.faces)
        sides = {}
        for side in ("baseline", "this tree"):
            env = {**base_env, "MESHMARK_HOME": str(root / side.replace(" ", "-"))}
            if side == "baseline":
                env["PYTHONPATH"] = str(args.baseline)
            for step in (("init",), ("owners", "add", "alice"),
                         ("embed", str(model), "--owner", "alice", "--out",
                          str(root / f"{side}-marked.ply"))):
                _, run = cli(env, *step)
                if run.returncode != 0:
                    sys.exit(f"{side}: {' '.join(step)} failed: {run.stderr.strip()}")
            marked = root / f"{side}-marked.ply"
            doc = read_mesh(marked)
            cropped = root / f"{side}-crop30.ply"
            write_ply_mesh(cropped, *crop_and_repose(np.asarray(doc.positions), doc.faces))
            sides[side] = (env, {"foreign": foreign, "marked": marked, "crop30+repose": cropped})
        times: dict = {(s, f): [] for s in sides for f in sides[s][1]}
        verdicts: dict = {}
        for _ in range(args.runs):
            for name in ("foreign", "marked", "crop30+repose"):
                for side, (env, files) in sides.items():
                    seconds, run = cli(env, "scan", str(files[name]), "--json")
                    times[(side, name)].append(seconds)
                    try:
                        out = json.loads(run.stdout)
                        best = out.get("best") or {}
                        verdicts[(side, name)] = (
                            f"{out['verdict']}"
                            + (f" ({best['owner_id']}, log10 p {best['log10_false_alarm']:.1f})"
                               if out["verdict"] == "match" else "")
                        )
                    except (ValueError, KeyError):
                        verdicts[(side, name)] = f"error: {run.stderr.strip()[:80]}"
    lines = [
        "# Whole-process `meshmark scan` of 10k-vertex suspects",
        "",
        f"Command: `{command_line()}`  ",
        f"Tree: {git_revision()}, {now()}  ",
        f"Machine: {load}; at the end {Path('/proc/loadavg').read_text().strip()}",
        "",
        "| suspect | baseline median s | baseline verdict | this tree median s | "
        "this tree verdict | ratio |",
        "|---|---:|---|---:|---|---:|",
    ]
    for name in ("foreign", "marked", "crop30+repose"):
        b = statistics.median(times[("baseline", name)])
        t = statistics.median(times[("this tree", name)])
        lines.append(f"| {name} | {b:.2f} | {verdicts[('baseline', name)]} | {t:.2f} | "
                     f"{verdicts[('this tree', name)]} | {t / b:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
