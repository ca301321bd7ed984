"""Time of ``scan_file`` (in process, registry ready) on three 10k-vertex suspects that pay the
registration stage: an unrelated scene, an unmarked registered asset, a 30 % crop re-posed.

    python bench/leaks/scan_cost.py                      # this tree, one line per suspect
    python bench/leaks/scan_cost.py --profile            # and the top of a cProfile of each
    python bench/leaks/scan_cost.py --compare REV --rounds 2 --out bench/leaks/SCAN_COST.md

The registry (a fresh home) holds blob(5, seed=7) (owners alice, bob), rounded_box(4) and
box(24) (one owner each). Suspects: ``unrelated scene`` (blob(5, seed=11) on a ground slab with
two boxes and extruded_polygon beside it, :func:`meshmark.testing.leak_attacks.scene_around`,
never registered), ``unmarked asset`` (blob(5, seed=7) as ingested, no key in it), ``crop30
re-posed`` (bob's copy, 30 % cut by a plane, rotated, scaled 2.5x, moved). Each scan: the least
of 2 calls, wall and CPU (process time), after one warm-up scan (numba caches). With
--compare, REV's code (``git archive``) and this tree run alternately in fresh processes.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench"))  # bench/common.py
from common import revision_tree, worker_run  # noqa: E402

SUSPECTS = ("unrelated scene", "unmarked asset", "crop30 re-posed")


def _suspects(root: Path, settings, repo) -> dict[str, Path]:
    import numpy as np

    from meshmark.core.mesh import Mesh
    from meshmark.pipeline.embed import embed_file
    from meshmark.plugins.formats import read_mesh, write_ply_mesh
    from meshmark.testing import shapes
    from meshmark.testing.leak_attacks import crop_plane, scene_around, similarity

    (root / "in").mkdir()
    (root / "out").mkdir()
    models = {"a": shapes.blob(5, seed=7), "b": shapes.rounded_box(4), "c": shapes.box(24)}
    for owner in ("alice", "bob", "carol", "dave"):
        repo.add_owner(owner)
    owners = {"a": ["alice", "bob"], "b": ["carol"], "c": ["dave"]}
    issued = {}
    for name, mesh in models.items():
        path = root / "in" / f"{name}.ply"
        write_ply_mesh(path, mesh.vertices, mesh.faces)
        out = root / "out" / (name if len(owners[name]) > 1 else f"{name}.ply")
        issued[name] = embed_file(path, owners[name], out, settings=settings, repo=repo)
    rng = np.random.default_rng(4)
    scene = scene_around(shapes.blob(5, seed=11), rng, shapes.extruded_polygon())
    bob = next(r for r in issued["a"] if r.owner_id == "bob")
    doc = read_mesh(bob.output)
    copy = Mesh.from_arrays(doc.positions, doc.faces)
    direction = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    part, _ = crop_plane(copy, 0.3, direction)
    R = float(np.max(np.linalg.norm(copy.vertices - copy.vertices.mean(axis=0), axis=1)))
    M = similarity(np.random.default_rng(3), R, scales=(2.5, 2.5))
    moved = part.vertices @ M[:3, :3].T + M[:3, 3]
    out = {}
    for name, mesh in (("unrelated scene", scene), ("unmarked asset", models["a"]),
                       ("crop30 re-posed", Mesh.from_arrays(moved, part.faces))):
        out[name] = root / f"{name.replace(' ', '-')}.ply"
        write_ply_mesh(out[name], mesh.vertices, mesh.faces)
    return out


def measure(profile: bool = False) -> dict:
    """Every suspect's scan times (s), verdict and registration tests, in this process."""
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository
    from meshmark.pipeline.scan import scan_file
    from meshmark.plugins.formats import read_mesh

    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-scancost-") as tmp:
        root = Path(tmp)
        settings = load_settings(home=root / "home", environ={})
        repo = open_repository(settings, create=True)
        files = _suspects(root, settings, repo)
        scan_file(files["unmarked asset"], settings=settings, repo=repo)  # warm-up
        for name in SUSPECTS:
            out[f"{name} vertices"] = len(read_mesh(files[name]).positions)
            walls, cpus = [], []
            for _ in range(2):
                w, c = time.perf_counter(), time.process_time()
                result = scan_file(files[name], settings=settings, repo=repo)
                cpus.append(time.process_time() - c)
                walls.append(time.perf_counter() - w)
            out[f"{name} wall"], out[f"{name} cpu"] = min(walls), min(cpus)
            best = result.best
            out[f"{name} verdict"] = result.verdict + (
                f" ({best.owner_id}, log10 p {best.score.log10_false_alarm:.1f})"
                if result.verdict == "match" and best else "")
            out[f"{name} tests"] = result.registration_tests
            if profile:
                prof = cProfile.Profile()
                prof.enable()
                scan_file(files[name], settings=settings, repo=repo)
                prof.disable()
                text = io.StringIO()
                pstats.Stats(prof, stream=text).sort_stats("cumulative").print_stats(25)
                print(f"== {name}\n{text.getvalue()}", file=sys.stderr)
        repo.close()
    return out


def compare(rev: str, rounds: int) -> str:
    import numpy as np

    from bench.common import command_line, git_revision, now

    start = os.getloadavg()
    runs: dict[str, list[dict]] = {rev: [], "this tree": []}
    loads = []
    with tempfile.TemporaryDirectory() as tmp:
        base = revision_tree(rev, Path(tmp))
        for _ in range(rounds):
            for name, path in ((rev, str(base)), ("this tree", None)):
                loads.append(os.getloadavg()[0])
                runs[name].append(worker_run(__file__, path))
    end = os.getloadavg()
    lines = [
        "# Scan cost of suspects that pay the registration stage (bench/leaks/scan_cost.py)",
        "",
        f"`{command_line()}`",
        "",
        f"{now()}, revision {git_revision()} against {rev}; load average at the start "
        f"{start[0]:.1f} / {start[1]:.1f} / {start[2]:.1f}, at the end {end[0]:.1f} / "
        f"{end[1]:.1f} / {end[2]:.1f}; 1-min load at each process's start "
        f"{min(loads):.1f}-{max(loads):.1f} (2 cores, shared). In-process `scan_file`, registry "
        "ready (3 assets); each figure the least of 2 scans per process, then the median over "
        f"{rounds} processes per tree, the trees alternated.",
        "",
        f"| suspect | vertices | {rev} wall s | {rev} CPU s | this tree wall s | "
        "this tree CPU s | CPU ratio | verdict before | verdict after | tests before / after |",
        "|---|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for s in SUSPECTS:
        med = {n: {k: float(np.median([r[f"{s} {k}"] for r in rs])) for k in ("wall", "cpu")}
               for n, rs in runs.items()}  # fmt: skip
        a, b = med[rev], med["this tree"]
        lines.append(
            f"| {s} | {runs[rev][-1][f'{s} vertices']} | {a['wall']:.2f} | {a['cpu']:.2f} | "
            f"{b['wall']:.2f} | {b['cpu']:.2f} | {a['cpu'] / b['cpu']:.2f}x | "
            f"{runs[rev][-1][f'{s} verdict']} | {runs['this tree'][-1][f'{s} verdict']} | "
            f"{runs[rev][-1][f'{s} tests']} / {runs['this tree'][-1][f'{s} tests']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--profile", action="store_true", help="cProfile each scan (stderr)")
    parser.add_argument("--compare", metavar="REV", help="a git revision to time beside")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure()))
        return
    if args.compare:
        sys.path.insert(0, str(REPO))
        report = compare(args.compare, args.rounds)
        print(report)
        if args.out:
            args.out.write_text(report)
        return
    print(json.dumps(measure(args.profile), indent=1))


if __name__ == "__main__":
    main()
