"""What the registration reference adds to an asset's first copy, against MeshLab's curvature pass.

    python bench/leaks/reference_cost.py [--subdivisions 5,6,7,8] [--repeats 2]

On generated blobs (``meshmark.testing.shapes.blob(s)``: 10k, 41k, 164k, 655k vertices for
s = 5..8): ``pipeline.registered.reference_blobs`` (build_reference, its bytes, the shortlist's
descriptor set: what ingest adds per new asset) and MeshLab's
``compute_curvature_principal_directions_per_vertex`` (default parameters) on the same mesh in
the same process, alternated, best of ``--repeats`` each; and the reference's size.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pymeshlab

from meshmark.pipeline.registered import reference_blobs
from meshmark.testing.shapes import blob

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from common import command_line, git_revision, machine, now  # noqa: E402


def meshlab_curvature(V: np.ndarray, F: np.ndarray) -> float:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    t = time.perf_counter()
    ms.compute_curvature_principal_directions_per_vertex()
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--subdivisions", default="5,6,7,8")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    load = machine()
    rows = []
    reference_blobs(blob(4))  # compile the numba kernels first (a fresh machine pays it once)
    for s in [int(x) for x in args.subdivisions.split(",")]:
        mesh = blob(s)
        ref_t, lab_t, size = [], [], 0
        for _ in range(args.repeats):
            t = time.perf_counter()
            reference, index = reference_blobs(mesh)
            ref_t.append(time.perf_counter() - t)
            size = len(reference) + len(index)
            lab_t.append(meshlab_curvature(mesh.vertices, mesh.faces))
        rows.append((mesh.n_vertices, min(ref_t), min(lab_t), size))
        print(f"  {mesh.n_vertices:,} vertices: reference {min(ref_t):.2f} s, "
              f"MeshLab {min(lab_t):.2f} s, {size:,} bytes", flush=True)
    lines = [
        "# Registration reference cost at ingest",
        "",
        f"Command: `{command_line()}`  ",
        f"Tree: {git_revision()}, {now()}  ",
        f"Machine: {load}; at the end {Path('/proc/loadavg').read_text().strip()}",
        "",
        "| vertices | reference s | MeshLab curvature s | reference / MeshLab | sealed bytes |",
        "|---:|---:|---:|---:|---:|",
    ]
    lines += [f"| {n:,} | {r:.2f} | {m:.2f} | {r / m:.2f} | {b:,} |" for n, r, m, b in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
