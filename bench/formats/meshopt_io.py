"""Read and write time of a meshopt-compressed GLB against the same mesh as a plain GLB.

The mesh is a generated blob (``meshmark.testing.shapes.blob``) with normals, written as a plain
float GLB and compressed by ``gltfpack -cc`` (npm, in ``.cache/npm``: see tests/npm_tools.py).
After one untimed read of each, every repetition times ``read_mesh`` and ``write`` (every
position moved) of both files,
alternating, and the table gives each side's times and the median ratio meshopt / plain, so a
busy machine slows both alike. It also checks that re-encoding every ATTRIBUTES stream
gltfpack wrote, decoded, gives back its exact bytes (the Python codec matches the npm one).

    python bench/formats/meshopt_io.py --subdivisions 8 --out bench/formats/RESULTS.md
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import meshopt
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

from npm_tools import run  # noqa: E402

from meshmark.plugins.formats import read_mesh  # noqa: E402
from meshmark.testing.gltf import FLOAT, UINT, GltfBuilder  # noqa: E402
from meshmark.testing.shapes import blob  # noqa: E402


def plain_glb(path: Path, subdivisions: int) -> int:
    mesh = blob(subdivisions=subdivisions)
    V, F = mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32)
    N = (V / np.linalg.norm(V, axis=1, keepdims=True)).astype(np.float32)
    b = GltfBuilder()
    prim = {"attributes": {"POSITION": b.accessor(V, "VEC3", FLOAT, bounds=True),
                           "NORMAL": b.accessor(N, "VEC3", FLOAT)},
            "indices": b.accessor(F.ravel(), "SCALAR", UINT)}  # fmt: skip
    b.node(mesh=b.mesh([prim]))
    b.glb(path)
    return len(V)


def exact_round_trips(path: Path) -> tuple[int, int]:
    """(ATTRIBUTES streams that re-encode to their own bytes, ATTRIBUTES streams)."""
    doc = read_mesh(path)
    same = total = 0
    for index, cv in doc.meshopt.views.items():
        if cv.mode != "ATTRIBUTES":
            continue
        ext = doc.gltf["bufferViews"][index]["extensions"][cv.name]
        start = ext.get("byteOffset", 0)
        stream = bytes(doc.meshopt.stored[ext["buffer"]][start : start + ext["byteLength"]])
        raw = meshopt.decode_gltf_buffer(stream, cv.count, cv.stride, "ATTRIBUTES")
        total += 1
        same += meshopt.encode_gltf_buffer(raw, "ATTRIBUTES", cv.version) == stream
    return same, total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=8, help="blob subdivisions (8: 655k)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        n = plain_glb(work / "plain.glb", args.subdivisions)
        run("gltfpack", "-i", work / "plain.glb", "-o", work / "meshopt.glb", "-cc")
        files = {"plain": work / "plain.glb", "meshopt": work / "meshopt.glb"}
        times: dict[str, dict[str, list[float]]] = {k: {"read": [], "write": []} for k in files}
        for path in files.values():  # untimed: first-call imports and caches
            read_mesh(path)
        load_before = os.getloadavg()
        for _ in range(args.repeat):
            for name, path in files.items():
                t = time.perf_counter()
                doc = read_mesh(path)
                times[name]["read"].append(time.perf_counter() - t)
                moved = doc.positions + 1e-4 * np.ptp(doc.positions)
                t = time.perf_counter()
                doc.write(work / f"out_{name}.glb", moved)
                times[name]["write"].append(time.perf_counter() - t)
        load_after = os.getloadavg()
        same, total = exact_round_trips(files["meshopt"])
        sizes = {k: p.stat().st_size / 1e6 for k, p in files.items()}
    lines = [
        "# meshopt glTF: read and write cost against a plain GLB",
        "",
        f"`python bench/formats/meshopt_io.py --subdivisions {args.subdivisions} "
        f"--repeat {args.repeat}`",
        "",
        f"{n} vertices; plain GLB {sizes['plain']:.1f} MB, gltfpack -cc {sizes['meshopt']:.1f} MB;"
        f" load average {load_before[0]:.1f} before, {load_after[0]:.1f} after (2 cores).",
        "",
        "| step | plain GLB (s) | meshopt GLB (s) | median ratio meshopt / plain |",
        "|---|---|---|---|",
    ]
    for step in ("read", "write"):
        ratio = np.median(np.array(times["meshopt"][step]) / np.array(times["plain"][step]))
        fmt = lambda xs: ", ".join(f"{x:.2f}" for x in xs)  # noqa: E731
        lines.append(f"| {step} | {fmt(times['plain'][step])} | {fmt(times['meshopt'][step])} "
                     f"| {ratio:.2f} |")
    lines += ["", f"ATTRIBUTES streams of gltfpack's file that the Python codec re-encodes to "
              f"the same bytes: {same} of {total}."]  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
