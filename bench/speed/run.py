"""Embed / extract time and peak memory of meshmark against MeshLab's curvature pass.

Meshes of about 10k, 100k, 500k (and, with ``--sizes``, 1M) vertices are made from bunny.ply
(../shared/models): the model is reduced by MeshLab's quadric edge collapse to N / 4^k vertices,
then Loop-subdivided k times (threshold 0, every edge split), so the mesh is a real surface of the
wanted size. Each size
is measured in a fresh subprocess:

1. robust embed step = analyze + create_key + embed (256 bits, 60 dB), timed, with the
   ``ru_maxrss`` increase over the process's baseline (interpreter, imports and the input mesh
   already loaded);
2. extract step = analyze + extract of the marked mesh, timed;
3. MeshLab ``compute_curvature_principal_directions_per_vertex`` (default parameters) on the same
   mesh in the same process, timed (best of ``--meshlab-repeats``).

and, in a second fresh subprocess, the ``tracemalloc`` peak of the embed step (numpy reports its
buffers to tracemalloc; the tracing slows Python, so that run is not timed).

meshmark's hot loops are numba kernels compiled on first use and cached on disk. Every worker runs
with ``NUMBA_CACHE_DIR`` in the run's temporary folder: the first size is first timed once on that
empty cache (the compile cost a fresh machine pays once, reported apart; meshes above
``kernels.VERTEX_TABLE_LIMIT`` vertices take another compiled path, warmed by one untimed run of
the first such size), then every size is
measured with the kernels compiled, as every later run on a machine is.

    python bench/speed/run.py                       # 10k, 100k, 500k; writes RESULTS.md
    python bench/speed/run.py --sizes 10k,100k,500k,1M   # with the optional 1M mesh
    python bench/speed/run.py --sizes 10k,100k      # a subset, prints only unless --out
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402
import numpy as np  # noqa: E402

from meshmark.core.kernels import VERTEX_TABLE_LIMIT  # noqa: E402

SIZES = {"10k": 10_000, "100k": 100_000, "500k": 500_000, "1M": 1_000_000}
# 1M is optional: on a shared 2-core machine its two subprocesses take about 15 minutes
DEFAULT_SIZES = ("10k", "100k", "500k")
BASE_MODEL = "bunny"
N_BITS = 256
SNR_DB = 60.0
TARGET_SIZE = "500k"
TARGET_RATIO = 1.0
TARGET_BYTES_PER_VERTEX = 2048
IN_PROCESS_TITLE = (
    "## In process: meshmark embed / extract against MeshLab's curvature pass "
    "(`bench/speed/run.py`)"
)


def make_mesh(n_target: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(V, F, recipe) of about ``n_target`` vertices from the base model."""
    import pymeshlab

    V, F = common.load_arrays(BASE_MODEL)
    k = 0
    while len(V) * 4**k < n_target:
        k += 1
    base_vertices = n_target / 4**k
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    recipe = []
    if base_vertices < 0.97 * len(V):
        faces = int(round(len(F) * base_vertices / len(V)))
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=faces, preservetopology=True, qualitythr=0.3
        )
        ms.meshing_remove_unreferenced_vertices()
        recipe.append(f"quadric edge collapse to {faces} faces")
    if k:
        ms.meshing_surface_subdivision_loop(iterations=k, threshold=pymeshlab.PercentageValue(0.0))
        recipe.append(f"Loop subdivision x{k}")
    m = ms.current_mesh()
    return (
        np.asarray(m.vertex_matrix(), np.float64),
        np.asarray(m.face_matrix(), np.int64),
        ", ".join(recipe) or "as is",
    )


def _maxrss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB


def worker_timing(path: str, meshlab_repeats: int) -> dict:
    """Fresh process: embed step (time + maxrss delta), extract step, MeshLab curvature."""
    import pymeshlab

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.mesh import Mesh
    from meshmark.core.metrics import bit_accuracy

    d = np.load(path)
    V, F = d["V"], d["F"]
    mesh = Mesh.from_arrays(V, F)
    out: dict = {"vertices": mesh.n_vertices, "faces": mesh.n_faces}
    secret = b"\x5a" * 32
    bits = owner_codeword(secret, "owner-0", N_BITS)
    base = _maxrss_bytes()
    t = time.perf_counter()
    an = api.analyze(mesh)
    t_an = time.perf_counter() - t
    key = api.create_key(an, N_BITS, secret=secret, target_snr_db=SNR_DB)
    t_key = time.perf_counter() - t - t_an
    res = api.embed(an, key, bits, target_snr_db=SNR_DB)
    out["t_embed"] = time.perf_counter() - t
    out["t_embed_parts"] = {
        "analyze": t_an,
        "create_key": t_key,
        "embed": out["t_embed"] - t_an - t_key,
    }
    out["maxrss_base"] = base
    out["maxrss_after_embed"] = _maxrss_bytes()
    out["snr_db"] = res.snr_db
    marked = mesh.with_vertices(res.vertices)
    del an, res
    t = time.perf_counter()
    soft = api.extract(api.analyze(marked), key)
    out["t_extract"] = time.perf_counter() - t
    out["bit_accuracy"] = bit_accuracy(bits, soft.bits, soft.erased)
    times = []
    for _ in range(meshlab_repeats):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
        t = time.perf_counter()
        ms.compute_curvature_principal_directions_per_vertex()
        times.append(time.perf_counter() - t)
        del ms
    out["t_meshlab"] = min(times)
    out["t_meshlab_all"] = times
    return out


def worker_tracemalloc(path: str) -> dict:
    """Fresh process: tracemalloc peak of analyze + create_key + embed."""
    import tracemalloc

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.mesh import Mesh

    d = np.load(path)
    mesh = Mesh.from_arrays(d["V"], d["F"])
    secret = b"\x5a" * 32
    bits = owner_codeword(secret, "owner-0", N_BITS)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    an = api.analyze(mesh)
    key = api.create_key(an, N_BITS, secret=secret, target_snr_db=SNR_DB)
    api.embed(an, key, bits, target_snr_db=SNR_DB)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"tracemalloc_peak": peak - base}


def run_worker(mode: str, path: str, repeats: int, timeout: float, env=None) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        mode,
        path,
        "--meshlab-repeats",
        str(repeats),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"worker {mode} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def render(rows: list[dict], args, header: dict, wall: float, jit: dict | None = None) -> str:
    L = [f"{IN_PROCESS_TITLE}\n"]
    L.append(f"- command: `{header['command']}` (from the repository root)")
    L.append(f"- date: {header['date']}; revision {header['revision']}")
    L.append(f"- machine: {header['machine']}")
    threads = {v: os.environ.get(v, "unset") for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    L.append(
        f"- threads: {', '.join(f'{k}={v}' for k, v in threads.items())} (library defaults "
        "otherwise; meshmark and MeshLab run in the same process with the same settings)"
    )
    L.append(f"- total wall time: {wall / 60:.1f} min")
    L.append(
        f"- meshes: {BASE_MODEL}.ply from `{common.MODELS_DIR}` (../shared/models), reduced "
        "by quadric edge collapse then Loop-subdivided (threshold 0) to each size; the "
        "recipe is in the table"
    )
    L.append(
        f"- embed step = `analyze` + `create_key` (robust, {N_BITS} bits, {SNR_DB:g} dB; "
        "includes the key's QIM-step calibration) + `embed`; extract step = `analyze` + "
        "`extract` on the marked mesh; MeshLab = "
        "`compute_curvature_principal_directions_per_vertex` with default parameters "
        f"(best of {args.meshlab_repeats}), same mesh, same process"
    )
    L.append(
        "- memory: each size in a fresh subprocess. **ru_maxrss delta** = the process's peak "
        "RSS after the embed step minus its RSS peak before it (interpreter, imports and the "
        "input mesh already loaded); **tracemalloc peak** = peak of traced allocations "
        "(numpy buffers included) during the embed step, measured in a second fresh "
        "subprocess (untimed). Per vertex = bytes / vertices."
    )
    L.append(
        "- JIT: numba kernels, compiled on first use and cached on disk; the table is measured "
        "with them compiled (a first timing of the smallest size on an empty cache compiled "
        "them; see below)"
    )
    L.append("")
    L.append(
        "| size | vertices | faces | recipe | MeshLab s | embed s (analyze / key / embed) | "
        "extract s | embed / MeshLab | extract / MeshLab | ru_maxrss delta B/vertex | "
        "tracemalloc peak B/vertex | SNR dB | bits read |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            L.append(
                f"| {r['size']} | {r.get('vertices', '')} | | {r.get('recipe', '')} | "
                f"{r['error']} | | | | | | | | |"
            )
            continue
        p = r["t_embed_parts"]
        rss = (r["maxrss_after_embed"] - r["maxrss_base"]) / r["vertices"]
        tm = r.get("tracemalloc_peak")
        tm_s = f"{tm / r['vertices']:.0f}" if tm is not None else "-"
        L.append(
            f"| {r['size']} | {r['vertices']:,} | {r['faces']:,} | {r['recipe']} | "
            f"{r['t_meshlab']:.2f} | {r['t_embed']:.2f} ({p['analyze']:.2f} / "
            f"{p['create_key']:.2f} / {p['embed']:.2f}) | {r['t_extract']:.2f} | "
            f"{r['t_embed'] / r['t_meshlab']:.2f} | {r['t_extract'] / r['t_meshlab']:.2f} | "
            f"{rss:.0f} | {tm_s} | {r['snr_db']:.2f} | {100 * r['bit_accuracy']:.1f} % |"
        )
    L.append("")
    L.append(
        f"## Target (issue 2): at {TARGET_SIZE} vertices embed / MeshLab <= {TARGET_RATIO:g} "
        f"and peak memory < {TARGET_BYTES_PER_VERTEX} B/vertex\n"
    )
    hit = [r for r in rows if r["size"] == TARGET_SIZE and "error" not in r]
    if not hit:
        L.append(f"not measured in this run (no {TARGET_SIZE} size).")
    else:
        r = hit[0]
        ratio = r["t_embed"] / r["t_meshlab"]
        rss = (r["maxrss_after_embed"] - r["maxrss_base"]) / r["vertices"]
        tm = r.get("tracemalloc_peak")
        peak = max(rss, tm / r["vertices"] if tm is not None else 0)
        L.append(
            f"- speed: embed / MeshLab = {ratio:.2f} -> "
            f"**{'met' if ratio <= TARGET_RATIO else 'not met'}** "
            f"(embed {r['t_embed']:.1f} s, MeshLab {r['t_meshlab']:.1f} s; the key's "
            f"calibration alone takes {r['t_embed_parts']['create_key']:.1f} s)"
        )
        L.append(
            f"- memory: {peak:.0f} B/vertex (the larger of the two measures) -> "
            f"**{'met' if peak < TARGET_BYTES_PER_VERTEX else 'not met'}**"
        )
    if jit is not None:
        warm = next((r for r in rows if r["size"] == jit["size"] and "error" not in r), None)
        if "error" in jit or warm is None:
            L.append(f"- first run on an empty numba cache: {jit.get('error', 'not measured')}")
        else:
            L.append(
                f"- first run on an empty numba cache (once per machine and meshmark version), "
                f"{jit['size']}: embed step {jit['t_embed']:.2f} s against {warm['t_embed']:.2f} s "
                f"compiled, extract step {jit['t_extract']:.2f} s against "
                f"{warm['t_extract']:.2f} s: compiling costs about "
                f"{jit['t_embed'] + jit['t_extract'] - warm['t_embed'] - warm['t_extract']:.1f} s"
            )
    L.append("")
    L.append(
        "Timings are single runs on a machine shared with other jobs (see the load "
        "average above); expect +-20 %.\n"
    )
    if not any(r["size"] == "1M" for r in rows):
        L.append(
            "The 1M-vertex mesh is optional (`--sizes 10k,100k,500k,1M`): on this shared 2-core "
            "machine its timed and tracemalloc subprocesses take about 15 minutes, so the default "
            "run leaves it out.\n"
        )
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--sizes",
        default=",".join(DEFAULT_SIZES),
        help="comma-separated of 10k,100k,500k,1M (default 10k,100k,500k; add 1M explicitly)",
    )
    ap.add_argument("--meshlab-repeats", type=int, default=2)
    ap.add_argument("--no-tracemalloc", action="store_true", help="skip the tracemalloc run")
    ap.add_argument(
        "--no-cold", action="store_true", help="skip the first timing on an empty numba cache"
    )
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per subprocess")
    ap.add_argument(
        "--out",
        default=None,
        help="results markdown (default bench/speed/RESULTS.md when all sizes run)",
    )
    ap.add_argument("--worker", nargs=2, metavar=("MODE", "NPZ"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        mode, path = args.worker
        r = (
            worker_timing(path, args.meshlab_repeats)
            if mode == "timing"
            else worker_tracemalloc(path)
        )
        print(json.dumps(r))
        return 0
    common.models_dir()
    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]
    for s in sizes:
        if s not in SIZES:
            sys.exit(f"unknown size {s!r} (known: {', '.join(SIZES)})")
    if args.out:
        out = Path(args.out)
    else:
        out = HERE / "RESULTS.md" if set(DEFAULT_SIZES) <= set(sizes) else None
    header = {
        "command": common.command_line(),
        "date": common.now(),
        "machine": common.machine(),
        "revision": common.git_revision(),
    }
    t0 = time.perf_counter()
    rows = []
    jit = None
    warmed_large = False
    with tempfile.TemporaryDirectory(prefix="meshmark-speed-") as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba-cache")}
        for s in sizes:
            t = time.perf_counter()
            V, F, recipe = make_mesh(SIZES[s])
            path = os.path.join(tmp, f"{s}.npz")
            np.savez(path, V=V, F=F)
            row = {"size": s, "recipe": recipe, "vertices": len(V)}
            print(
                f"[bench/speed] {s}: {len(V):,} vertices / {len(F):,} faces ({recipe}, "
                f"{time.perf_counter() - t:.1f} s)",
                flush=True,
            )
            if jit is None and not args.no_cold:  # the first size, on the still empty cache
                warmed_large = len(V) > VERTEX_TABLE_LIMIT  # that path compiled here too
                try:
                    jit = {"size": s, **run_worker("timing", path, 1, args.timeout, env)}
                    print(f"    empty numba cache: embed {jit['t_embed']:.2f} s", flush=True)
                except (RuntimeError, subprocess.TimeoutExpired) as e:
                    jit = {"size": s, "error": f"failed: {str(e).splitlines()[0][:200]}"}
            if len(V) > VERTEX_TABLE_LIMIT and not warmed_large:
                # meshes above the limit take the kernels' other compiled path: compile it in an
                # untimed run too, else the first such size times a compilation (measured: 3 s)
                warmed_large = True
                try:
                    run_worker("timing", path, 1, args.timeout, env)
                    print("    large-mesh kernels compiled (untimed run)", flush=True)
                except (RuntimeError, subprocess.TimeoutExpired):
                    pass  # the timed run below reports the failure
            try:
                row.update(run_worker("timing", path, args.meshlab_repeats, args.timeout, env))
                if not args.no_tracemalloc:
                    row.update(run_worker("tracemalloc", path, 1, args.timeout, env))
            except (RuntimeError, subprocess.TimeoutExpired) as e:
                row["error"] = f"failed: {str(e).splitlines()[0][:200]}"
            rows.append(row)
            if out:  # partial results survive an interrupted run
                out.with_name("results.json").write_text(json.dumps(rows, indent=1))
            if "error" in row:
                print(f"    {row['error']}", flush=True)
            else:
                rss = (row["maxrss_after_embed"] - row["maxrss_base"]) / row["vertices"]
                tm = row.get("tracemalloc_peak")
                print(
                    f"    MeshLab {row['t_meshlab']:.2f} s, embed {row['t_embed']:.2f} s "
                    f"(x{row['t_embed'] / row['t_meshlab']:.2f}), extract {row['t_extract']:.2f} s "
                    f"(x{row['t_extract'] / row['t_meshlab']:.2f}), rss delta {rss:.0f} B/v, "
                    f"tracemalloc {tm / row['vertices'] if tm else float('nan'):.0f} B/v",
                    flush=True,
                )
    wall = time.perf_counter() - t0
    text = render(rows, args, header, wall, jit)
    print(text)
    if out:
        # the whole-process section above this one (bench/speed/wholeproc.py's summary) stays
        kept = out.read_text().split(IN_PROCESS_TITLE)[0] if out.exists() else ""
        out.write_text(kept + text)
        print(f"[bench/speed] wrote {out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
