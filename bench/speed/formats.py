"""Read and write time of meshmark's format plugins against pymeshlab's load and save of the same
file, on a ~556k-vertex mesh made as bench/speed/run.py makes its sizes (bunny.ply reduced by
quadric edge collapse, then Loop-subdivided three times, threshold 0).

The mesh is written once per encoding: binary PLY (``write_ply_mesh``), ASCII PLY and OBJ (saved
by pymeshlab, so both tools read a file neither wrote specially for itself) and GLB (float32
positions, uint32 indices, assembled by ``meshmark.testing.gltf``). Then, for ``--repeats``
rounds, each encoding is timed in turn, alternating the two tools within the round:

- meshmark read = ``read_mesh(path)``; meshmark write = ``document.write(out, positions)`` with
  every vertex moved (a marked copy's case: all x, y, z rewritten);
- pymeshlab load = ``MeshSet().load_new_mesh(path)``; save = ``save_current_mesh(out)`` in the
  same encoding (``binary=False`` for the ASCII PLY). pymeshlab cannot save glTF: the GLB write is
  compared with its binary-PLY save of the same mesh, and the table says so.

Medians of the rounds are reported, with the ratios meshmark / pymeshlab of the same run; the
target is a ratio <= 2 for every reader and writer.

    python bench/speed/formats.py              # 3 rounds, writes FORMATS.md and formats.json
    MESHMARK_MODELS=/work/shared/models python bench/speed/formats.py   # models elsewhere
    python bench/speed/formats.py --repeats 1 --out -   # a quick look, prints only
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402
import numpy as np  # noqa: E402
import pymeshlab  # noqa: E402

import meshmark.plugins.formats as formats  # noqa: E402
from meshmark.plugins.formats import format_for, read_mesh, write_ply_mesh  # noqa: E402
from meshmark.testing.gltf import FLOAT, UINT, GltfBuilder  # noqa: E402

ENCODINGS = ("ply-binary", "ply-ascii", "obj", "glb")
TARGET_RATIO = 2.0
N_VERTICES = 556_000  # the file: bunny-35k Loop-subdivided twice


def make_mesh() -> tuple[np.ndarray, np.ndarray, str]:
    """bench/speed's 500k-class mesh recipe (run.make_mesh) at the issue's 556k vertices."""
    import run

    return run.make_mesh(N_VERTICES)


def write_inputs(folder: Path, V: np.ndarray, F: np.ndarray) -> dict[str, Path]:
    paths = {}
    paths["ply-binary"] = folder / "in_binary.ply"
    write_ply_mesh(paths["ply-binary"], V, F)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    paths["ply-ascii"] = folder / "in_ascii.ply"
    ms.save_current_mesh(str(paths["ply-ascii"]), binary=False, save_vertex_color=False,
                         save_face_color=False)  # fmt: skip
    paths["obj"] = folder / "in.obj"
    ms.save_current_mesh(str(paths["obj"]))
    b = GltfBuilder()
    pos = b.accessor(V.astype(np.float32), "VEC3", FLOAT, bounds=True)
    idx = b.accessor(F.astype(np.uint32).ravel(), "SCALAR", UINT)
    b.node(mesh=b.mesh([{"attributes": {"POSITION": pos}, "indices": idx}]))
    paths["glb"] = b.glb(folder / "in.glb")
    return paths


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def one_round(encoding: str, path: Path, out: Path) -> dict[str, float]:
    row: dict[str, float] = {}
    holder: dict = {}
    row["meshmark_read"] = timed(lambda: holder.__setitem__("doc", read_mesh(path)))
    doc = holder["doc"]
    moved = doc.positions * (1.0 + 1e-4) + 1e-5
    row["meshmark_write"] = timed(lambda: doc.write(out / f"mm{path.suffix}", moved))
    ms = pymeshlab.MeshSet()
    row["meshlab_load"] = timed(lambda: ms.load_new_mesh(str(path)))
    if encoding == "glb":  # pymeshlab has no glTF writer: its binary PLY save instead
        target, options = out / "ml.ply", {"binary": True}
    elif encoding == "ply-ascii":
        target, options = out / "ml.ply", {"binary": False}
    elif encoding == "ply-binary":
        target, options = out / "ml.ply", {"binary": True}
    else:
        target, options = out / "ml.obj", {}
    row["meshlab_save"] = timed(lambda: ms.save_current_mesh(str(target), **options))
    return row


def lookup_cost(calls: int = 2000) -> dict[str, float]:
    """Seconds per ``format_for`` call (what each file of a crawl pays to find its reader),
    and for one look-up of the installed entry points (what each call paid before the
    registry was kept)."""
    format_for("warm.ply")
    start = time.perf_counter()
    for _ in range(calls):
        format_for("model.ply")
    per_call = (time.perf_counter() - start) / calls
    start = time.perf_counter()
    formats._scan_formats()
    return {"format_for_s": per_call, "entry_point_scan_s": time.perf_counter() - start}


def render(result: dict) -> str:
    lines = [
        "# bench/speed: format readers and writers against pymeshlab",
        "",
        f"Mesh: bunny.ply, {result['recipe']}: {result['n_vertices']:,} vertices, "
        f"{result['n_faces']:,} triangles. Median of {result['repeats']} rounds; in each round "
        "every encoding is timed with meshmark then pymeshlab, so the ratios compare times "
        "taken under the same machine load. Target: every ratio <= "
        f"{TARGET_RATIO:g}.",
        "",
        "| encoding | file MB | meshmark read s | pymeshlab load s | read ratio "
        "| meshmark write s | pymeshlab save s | write ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for encoding in ENCODINGS:
        r = result["rows"][encoding]
        note = " (vs its binary PLY save: no glTF writer)" if encoding == "glb" else ""
        lines.append(
            f"| {encoding} | {r['megabytes']:.1f} | {r['meshmark_read']:.2f} | "
            f"{r['meshlab_load']:.2f} | **{r['read_ratio']:.2f}** | {r['meshmark_write']:.2f} | "
            f"{r['meshlab_save']:.2f}{note} | **{r['write_ratio']:.2f}** |"
        )
    worst = max(max(r["read_ratio"], r["write_ratio"]) for r in result["rows"].values())
    lines += [
        "",
        f"Worst ratio {worst:.2f}: target {'met' if worst <= TARGET_RATIO else 'missed'}.",
        "",
        "meshmark's write is a marked copy's: every vertex moved, the rest of the file copied "
        "(OBJ and ASCII PLY: only the x, y, z texts are replaced; binary PLY and GLB: only the "
        "position bytes).",
        "",
        f"Finding a file's reader (`format_for`, what each file of a crawl pays): "
        f"{result['lookup']['format_for_s'] * 1e6:.0f} us per call; one look-up of the "
        f"installed entry points, which every call made before the registry was kept: "
        f"{result['lookup']['entry_point_scan_s'] * 1e3:.1f} ms.",
        "",
        f"Machine: {result['machine']}. Load average at the start: {result['load_start']}, "
        f"at the end: {result['load_end']}.",
        "",
        "Command:",
        "",
        "```bash",
        "MESHMARK_MODELS=/work/shared/models python bench/speed/formats.py",
        "```",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(HERE / "FORMATS.md"), help="'-' prints only")
    args = parser.parse_args()
    load_start = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    V, F, recipe = make_mesh()
    print(f"[formats] mesh: {len(V):,} vertices, {len(F):,} faces ({recipe})", flush=True)
    with tempfile.TemporaryDirectory(prefix="meshmark-formats-") as tmp:
        folder = Path(tmp)
        paths = write_inputs(folder, V, F)
        out = folder / "out"
        out.mkdir()
        rounds: dict[str, list[dict[str, float]]] = {e: [] for e in ENCODINGS}
        for k in range(args.repeats):
            for encoding in ENCODINGS:
                row = one_round(encoding, paths[encoding], out)
                rounds[encoding].append(row)
                print(f"[formats] round {k + 1} {encoding}: "
                      + ", ".join(f"{n} {v:.2f}" for n, v in row.items()), flush=True)  # fmt: skip
        rows = {}
        for encoding in ENCODINGS:
            runs = rounds[encoding]
            med = {n: statistics.median(r[n] for r in runs) for n in runs[0]}
            med["read_ratio"] = med["meshmark_read"] / med["meshlab_load"]
            med["write_ratio"] = med["meshmark_write"] / med["meshlab_save"]
            med["megabytes"] = paths[encoding].stat().st_size / 1e6
            med["rounds"] = rounds[encoding]
            rows[encoding] = med
    result = {
        "lookup": lookup_cost(),
        "n_vertices": len(V),
        "n_faces": len(F),
        "recipe": recipe,
        "repeats": args.repeats,
        "rows": rows,
        "machine": common.machine(),
        "load_start": load_start,
        "load_end": " ".join(Path("/proc/loadavg").read_text().split()[:3]),
    }
    text = render(result)
    print(text)
    if args.out != "-":
        Path(args.out).write_text(text)
        (HERE / "formats.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
