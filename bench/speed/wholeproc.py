"""Whole-process speed on files: the ``meshmark`` command in a subprocess against MeshLab's load +
curvature + save of the same file in a subprocess, alternated in one run, as ratios.

Inputs, each ~556k vertices, written once per encoding (binary PLY and OBJ saved by pymeshlab, so
MeshLab reads its own kind of file; GLB with float32 positions and uint32 indices assembled by
``meshmark.testing.gltf``):

- ``bunny``: bench/speed's recipe at 556k vertices (bunny.ply from ../shared/models reduced by
  quadric edge collapse, then Loop-subdivided three times; run.make_mesh), skipped with a note if
  the models folder is absent;
- ``blob``: ``meshmark.testing.shapes.blob(8)`` (655k vertices), so the bench runs anywhere.

For every file, ``--repeats`` rounds, each round in this order:

1. MeshLab: ``python -c`` of pymeshlab ``load_new_mesh``, the curvature filter bench/speed/run.py
   times (``compute_curvature_principal_directions_per_vertex``, default parameters),
   ``save_current_mesh`` in the same encoding (GLB: pymeshlab has no glTF writer, so binary PLY);
2. ``meshmark embed FILE --owner x --out DIR``, into a fresh registry home made before the timer
   starts (``meshmark init``, ``meshmark owners add x``; the output folder exists);
3. ``meshmark scan`` of the copy it wrote, in that home (one asset, one owner registered);
4. in-process: one fresh Python process that imports meshmark, then runs ``embed_file`` and
   ``scan_file`` on the same file in another fresh home, with each stage timed (read, weld and
   clean, analyse, key creation with calibration, embed, carry-back, write + record) and the
   imports timed apart.

Times are wall clock of the whole subprocess (interpreter start, imports, everything). The ratio
of a round divides meshmark's time by that round's MeshLab time; the table gives the median ratio
over rounds. numba's kernels are compiled (and cached) by an untimed warm-up first: every timed
run is what a user sees from the second run on a machine. ``/proc/loadavg`` is recorded at each
row's start and end: the machine may be shared.

    python bench/speed/wholeproc.py                       # both meshes, 3 encodings, 1 round
    python bench/speed/wholeproc.py --meshes blob --encodings ply --repeats 3
    python bench/speed/wholeproc.py --small               # a 40k-vertex quick look, prints only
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
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

ENCODINGS = ("ply", "obj", "glb")
MESHES = ("bunny", "blob")
N_VERTICES = 556_000  # the size (bunny-35k Loop-subdivided twice)
TARGET_EMBED, STRETCH_EMBED, TARGET_SCAN = 1.0, 0.5, 0.5
SUFFIX = {"ply": ".ply", "obj": ".obj", "glb": ".glb"}

MESHLAB_SCRIPT = """
import sys, pymeshlab
ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
ms.compute_curvature_principal_directions_per_vertex()
out = sys.argv[2]
ms.save_current_mesh(out, binary=True) if out.endswith(".ply") else ms.save_current_mesh(out)
"""


def make_arrays(name: str, small: bool):
    """(V, F, recipe) of one input mesh."""
    import numpy as np

    if name == "bunny":
        import run

        V, F, recipe = run.make_mesh(40_000 if small else N_VERTICES)
        return V, F, f"bunny.ply, {recipe}"
    from meshmark.testing.shapes import blob

    subdivisions = 6 if small else 8
    mesh = blob(subdivisions=subdivisions)
    return (np.asarray(mesh.vertices), np.asarray(mesh.faces),
            f"meshmark.testing.shapes.blob(subdivisions={subdivisions})")  # fmt: skip


def write_inputs(folder: Path, name: str, V, F, encodings) -> dict[str, Path]:
    import numpy as np
    import pymeshlab

    from meshmark.testing.gltf import FLOAT, UINT, GltfBuilder

    paths = {}
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    if "ply" in encodings:
        paths["ply"] = folder / f"{name}.ply"
        ms.save_current_mesh(str(paths["ply"]), binary=True)
    if "obj" in encodings:
        paths["obj"] = folder / f"{name}.obj"
        ms.save_current_mesh(str(paths["obj"]))
    if "glb" in encodings:
        b = GltfBuilder()
        pos = b.accessor(V.astype(np.float32), "VEC3", FLOAT, bounds=True)
        idx = b.accessor(F.astype(np.uint32).ravel(), "SCALAR", UINT)
        b.node(mesh=b.mesh([{"attributes": {"POSITION": pos}, "indices": idx}]))
        paths["glb"] = b.glb(folder / f"{name}.glb")
    return paths


def meshmark_command() -> list[str]:
    """The installed console script beside this Python, else ``python -m``."""
    script = Path(sys.executable).parent / "meshmark"
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "meshmark.pipeline.cli"]


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def fresh_home(root: Path, tag: str) -> dict[str, str]:
    """A new registry home with owner ``x``; the environment that points at it."""
    home = root / f"home-{tag}"
    shutil.rmtree(home, ignore_errors=True)
    env = {**os.environ, "MESHMARK_HOME": str(home)}
    for args in (["init"], ["owners", "add", "x"]):
        subprocess.run(meshmark_command() + args, env=env, check=True, capture_output=True)
    return env


def timed_run(cmd: list[str], env: dict | None, ok=(0,)) -> tuple[float, str]:
    """Wall seconds and stdout of ``cmd``; its CPU seconds (user + system, from the children's
    rusage) are left in ``LAST_CPU[0]``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    LAST_CPU[0] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if p.returncode not in ok:
        raise RuntimeError(f"{cmd[:3]} exited {p.returncode}: {p.stderr.strip()[-800:]}")
    return elapsed, p.stdout


LAST_CPU = [0.0]  # CPU seconds of the last timed_run


def one_round(path: Path, encoding: str, root: Path, tag: str) -> dict:
    row: dict = {"load_start": loadavg()}
    ml_out = root / f"ml-{tag}{'.ply' if encoding == 'glb' else SUFFIX[encoding]}"
    row["meshlab"], _ = timed_run([sys.executable, "-c", MESHLAB_SCRIPT, str(path), str(ml_out)],
                                  None)  # fmt: skip
    row["meshlab_cpu"] = LAST_CPU[0]
    ml_out.unlink(missing_ok=True)
    env = fresh_home(root, tag)
    out = root / f"out-{tag}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    row["embed"], _ = timed_run(
        meshmark_command() + ["embed", str(path), "--owner", "x", "--out", str(out)], env
    )
    row["embed_cpu"] = LAST_CPU[0]
    marked = next(p for p in out.rglob(f"*{path.suffix}"))
    row["scan"], stdout = timed_run(meshmark_command() + ["scan", str(marked), "--json"], env)
    row["scan_cpu"] = LAST_CPU[0]
    row["scan_verdict"] = json.loads(stdout)["verdict"]
    shutil.rmtree(out)
    inproc_home = root / f"inproc-{tag}"
    shutil.rmtree(inproc_home, ignore_errors=True)
    _, stdout = timed_run([sys.executable, str(Path(__file__).resolve()), "--worker",
                           str(path), str(inproc_home)], None)  # fmt: skip
    row["inproc"] = json.loads(stdout.strip().splitlines()[-1])
    shutil.rmtree(inproc_home, ignore_errors=True)
    row["load_end"] = loadavg()
    return row


def worker(path: str, home: str) -> dict:
    """In-process stages of embed and scan (their seconds, by stage)."""
    t0 = time.perf_counter()
    from meshmark.core import api
    from meshmark.pipeline import embed as embed_module
    from meshmark.pipeline import scan as scan_module
    from meshmark.pipeline.admin import init_registry
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository

    times: dict[str, float] = {"imports": time.perf_counter() - t0}
    phase = ["embed"]

    def timing(name, fn):
        def wrapped(*a, **k):
            start = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                key = f"{phase[0]}:{name}"
                times[key] = times.get(key, 0.0) + time.perf_counter() - start

        return wrapped

    for module, attr, name in (
        (embed_module, "sha256_file", "hash"),
        (embed_module, "read_mesh", "read"),
        (embed_module, "weld_and_clean", "weld+clean"),
        (scan_module, "sha256_file", "hash"),
        (scan_module, "read_mesh", "read"),
        (scan_module, "weld_and_clean", "weld+clean"),
        (scan_module, "_shortlist", "signature+shortlist"),
        (api, "analyze", "analyse"),
        (api, "create_key", "key+calibration"),
        (api, "embed", "embed"),
        (api, "detect", "detect"),
        (embed_module, "apply_displacement", "carry-back"),
    ):
        setattr(module, attr, timing(name, getattr(module, attr)))
    settings = load_settings(home=Path(home))
    init_registry(settings)
    repo = open_repository(settings)
    repo.add_owner("x")
    out = Path(home) / "out"
    out.mkdir()
    start = time.perf_counter()
    result = embed_module.embed_file(path, ["x"], out, settings=settings, repo=repo)[0]
    times["embed"] = time.perf_counter() - start
    phase[0] = "scan"
    start = time.perf_counter()
    scan_module.scan_file(result.output, settings=settings, repo=repo)
    times["scan"] = time.perf_counter() - start
    for which in ("embed", "scan"):
        staged = sum(v for k, v in times.items() if k.startswith(f"{which}:"))
        times[f"{which}:other (write, registry, ...)"] = times[which] - staged
    repo.close()
    return times


def ratio(rounds: list[dict], name: str, cpu: bool = False) -> float:
    if cpu:
        return statistics.median(r[f"{name}_cpu"] / r["meshlab_cpu"] for r in rounds)
    return statistics.median(r[name] / r["meshlab"] for r in rounds)


def cpu_cells(rounds: list[dict]) -> str:
    """CPU seconds (median) and the CPU ratios, or blanks for rounds recorded without them."""
    if not all("embed_cpu" in r for r in rounds):
        return "- | - | -"
    med = [statistics.median(r[f"{k}_cpu"] for r in rounds) for k in ("meshlab", "embed", "scan")]
    return (f"{med[0]:.1f} / {med[1]:.1f} / {med[2]:.1f} | **{ratio(rounds, 'embed', True):.2f}** "
            f"| **{ratio(rounds, 'scan', True):.2f}**")


def render(result: dict) -> str:
    L = [
        "## Whole process on files: the CLI against MeshLab's load + curvature + save",
        "",
        f"- command: `{result['command']}` (from the repository root)",
        f"- date: {result['date']}; revision {result['revision']}; machine: {result['machine']}",
        f"- {result['repeats']} round(s) per file; per round MeshLab, then `meshmark embed`, "
        "`meshmark scan` of its copy, then the in-process worker; ratios are meshmark / MeshLab "
        "of the same round (median over rounds). Load average (1, 5, 15 min) at each row's "
        "start and end: **the machine is shared** (2 cores, other jobs running), so compare "
        "the ratios, not the seconds.",
        "",
        "| file | vertices | MB | MeshLab s | embed s | **embed / MeshLab** | scan s "
        "| **scan / MeshLab** | CPU s: MeshLab / embed / scan | **CPU embed / MeshLab** "
        "| **CPU scan / MeshLab** | in-process embed s | in-process scan s | imports s "
        "| load average |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in result["files"]:
        rounds = f["rounds"]
        if "error" in f:
            L.append(f"| {f['name']} | {f.get('vertices', '')} | | {f['error']} |||||||||")
            continue
        med = {k: statistics.median(r[k] for r in rounds) for k in ("meshlab", "embed", "scan")}
        inproc = {k: statistics.median(r["inproc"][k] for r in rounds)
                  for k in ("embed", "scan", "imports")}  # fmt: skip
        L.append(
            f"| {f['name']} | {f['vertices']:,} | {f['megabytes']:.1f} | {med['meshlab']:.1f} "
            f"| {med['embed']:.1f} | **{ratio(rounds, 'embed'):.2f}** | {med['scan']:.1f} "
            f"| **{ratio(rounds, 'scan'):.2f}** | {cpu_cells(rounds)} "
            f"| {inproc['embed']:.1f} | {inproc['scan']:.1f} "
            f"| {inproc['imports']:.1f} | {rounds[0]['load_start']} -> {rounds[-1]['load_end']} |"
        )
    L += ["", "In-process stages (seconds, median over rounds; the worker's imports apart):", ""]
    stages = []
    for f in result["files"]:
        for r in f.get("rounds", []):
            stages += [k for k in r["inproc"] if ":" in k and k not in stages]
    L.append("| file | " + " | ".join(stages) + " |")
    L.append("|---|" + "---|" * len(stages))
    for f in result["files"]:
        if "error" in f:
            continue
        cells = []
        for k in stages:
            values = [r["inproc"][k] for r in f["rounds"] if k in r["inproc"]]
            cells.append(f"{statistics.median(values):.2f}" if values else "-")
        L.append(f"| {f['name']} | " + " | ".join(cells) + " |")
    ok = [f for f in result["files"] if "error" not in f]
    if ok:
        worst_embed = max(ratio(f["rounds"], "embed") for f in ok)
        worst_scan = max(ratio(f["rounds"], "scan") for f in ok)
        L += [
            "",
            f"Targets (issue 13): embed <= {TARGET_EMBED:g}x MeshLab (stretch {STRETCH_EMBED:g}x): "
            f"worst {worst_embed:.2f} -> **{'met' if worst_embed <= TARGET_EMBED else 'missed'}**"
            f"{' (stretch met)' if worst_embed <= STRETCH_EMBED else ''}; scan <= "
            f"{TARGET_SCAN:g}x: worst {worst_scan:.2f} -> "
            f"**{'met' if worst_scan <= TARGET_SCAN else 'missed'}**. By CPU time (user + system "
            "of each subprocess, less sensitive to the machine's load): embed worst "
            f"{max(ratio(f['rounds'], 'embed', True) for f in ok):.2f}, scan worst "
            f"{max(ratio(f['rounds'], 'scan', True) for f in ok):.2f}.",
        ]
    L += ["", *result["notes"], ""]
    return "\n".join(L)


def warm_up(root: Path) -> None:
    """Compile (and cache) numba's kernels for both mesh-size paths, untimed."""
    import numpy as np
    import pymeshlab

    from meshmark.testing.shapes import blob

    for subdivisions in (5, 6):  # 10k and 40k vertices: either side of VERTEX_TABLE_LIMIT
        mesh = blob(subdivisions=subdivisions)
        path = root / f"warm{subdivisions}.ply"
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh.vertices),
                                   face_matrix=np.asarray(mesh.faces, np.int32)))  # fmt: skip
        ms.save_current_mesh(str(path), binary=True)
        one_round(path, "ply", root, "warm")
        if subdivisions == 5:  # the text writer's loops too
            ms.save_current_mesh(str(root / "warm5.obj"))
            one_round(root / "warm5.obj", "obj", root, "warm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--meshes", default=",".join(MESHES), help="comma-separated of bunny,blob")
    ap.add_argument("--encodings", default=",".join(ENCODINGS), help="comma-separated: ply,obj,glb")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--small", action="store_true", help="40k-vertex meshes (a quick look)")
    ap.add_argument("--out", default=None, help="markdown to write (default: print only; "
                    "bench/speed/RESULTS.md keeps the section this script writes)")  # fmt: skip
    ap.add_argument("--worker", nargs=2, metavar=("FILE", "HOME"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return 0
    meshes = [m for m in args.meshes.split(",") if m]
    encodings = [e for e in args.encodings.split(",") if e]
    for m in meshes:
        if m not in MESHES:
            sys.exit(f"unknown mesh {m!r} (known: {', '.join(MESHES)})")
    for e in encodings:
        if e not in ENCODINGS:
            sys.exit(f"unknown encoding {e!r} (known: {', '.join(ENCODINGS)})")
    result: dict = {
        "command": common.command_line(),
        "date": common.now(),
        "revision": common.git_revision(),
        "machine": common.machine(),
        "repeats": args.repeats,
        "files": [],
        "notes": [],
    }
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="meshmark-wholeproc-") as tmp:
        root = Path(tmp)
        warm_up(root)
        print(f"[wholeproc] kernels warm ({time.perf_counter() - t0:.0f} s)", flush=True)
        for name in meshes:
            if name == "bunny" and not common.MODELS_DIR.is_dir():
                result["notes"].append(
                    f"bunny skipped: the models folder {common.MODELS_DIR} is absent "
                    "(MESHMARK_MODELS); the generated blob stands in."
                )
                continue
            V, F, recipe = make_arrays(name, args.small)
            result["notes"].append(f"{name}: {recipe}; {len(V):,} vertices, {len(F):,} faces.")
            paths = write_inputs(root, name, V, F, encodings)
            for encoding in encodings:
                path = paths[encoding]
                entry: dict = {"name": path.name, "vertices": len(V),
                               "megabytes": path.stat().st_size / 1e6, "rounds": []}  # fmt: skip
                try:
                    for k in range(args.repeats):
                        row = one_round(path, encoding, root, f"{name}-{encoding}-{k}")
                        entry["rounds"].append(row)
                        print(f"[wholeproc] {path.name} round {k + 1}: MeshLab "
                              f"{row['meshlab']:.1f} s, embed {row['embed']:.1f} s, scan "
                              f"{row['scan']:.1f} s ({row['scan_verdict']}), in-process "
                              f"{row['inproc']['embed']:.1f} / {row['inproc']['scan']:.1f} s, "
                              f"load {row['load_start']} -> {row['load_end']}",
                              flush=True)  # fmt: skip
                except (RuntimeError, subprocess.SubprocessError) as err:
                    entry["error"] = f"failed: {str(err).splitlines()[0][:200]}"
                    print(f"[wholeproc] {path.name}: {entry['error']}", flush=True)
                result["files"].append(entry)
                path.unlink()
                if args.out:  # partial results survive an interrupted run
                    Path(args.out).with_suffix(".json").write_text(json.dumps(result, indent=1))
    result["notes"].append(
        "GLB: pymeshlab loads glTF but has no glTF writer, so its GLB row saves binary PLY."
    )
    result["notes"].append(f"total wall time {(time.perf_counter() - t0) / 60:.1f} min.")
    text = render(result)
    print(text)
    if args.out:
        out = Path(args.out)  # this run first, the earlier runs' sections kept below it
        earlier = out.read_text() if out.exists() else ""
        out.write_text(text + ("\n---\n\n" + earlier if earlier else ""))
        Path(args.out).with_suffix(".json").write_text(json.dumps(result, indent=1))
        print(f"[wholeproc] wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
