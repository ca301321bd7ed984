"""Marked copies of text files written by two revisions: the same bytes, and the writers' CPU.

For each input (the 551k bunny as MeshLab saves OBJ, when ../shared/models is there; blob(5) as
OBJ with 6, 16 and shortest-repr decimals and as ASCII PLY in float and double; positions moved
by a seeded perturbation, with exact decimal ties, -0.0 and large values mixed in), a fresh
process per revision reads the file, writes the copy with the perturbed positions and prints the
copy's SHA-256 and the write's CPU seconds (process_time). Every row must print ``same``.

    python bench/speed/writers_identical.py --before ebfa6df     # prints; nothing written
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402


def perturbed(V, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    P = V + rng.normal(0, 1e-3, V.shape) * float(np.ptp(V))
    k = len(P) // 50
    P[:k, 0] = rng.integers(-(10**6), 10**6, k) / 2.0 ** rng.integers(1, 24, k)  # decimal ties
    P[k : 2 * k, 1] = -0.0
    P[2 * k : 3 * k, 2] = rng.normal(0, 1, k) * 1e6
    return P


def write_inputs(folder: Path) -> list[Path]:
    import numpy as np

    from meshmark.testing.shapes import blob

    mesh = blob(5, seed=1)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    paths = []
    for name, pattern in (("d6", "%.6f"), ("d16", "%.16f"), ("repr", "%r")):
        path = folder / f"blob-{name}.obj"
        lines = [f"v {pattern % x} {pattern % y} {pattern % z}\n" for x, y, z in V.tolist()]
        lines += [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F.tolist()]
        path.write_text("# generated\n" + "".join(lines))
        paths.append(path)
    for kind, pattern in (("float", "%.9g"), ("double", "%r")):
        path = folder / f"blob-{kind}.ply"
        header = (f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty {kind} x\n"
                  f"property {kind} y\nproperty {kind} z\nelement face {len(F)}\n"
                  "property list uchar int vertex_indices\nend_header\n")  # fmt: skip
        body = "".join(f"{pattern % x} {pattern % y} {pattern % z}\n" for x, y, z in V.tolist())
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in F.tolist())
        path.write_text(header + body)
        paths.append(path)
    if common.MODELS_DIR.is_dir():
        import pymeshlab
        import run

        V, F, _ = run.make_mesh(556_000)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
        ms.save_current_mesh(str(folder / "bunny.obj"))
        paths.append(folder / "bunny.obj")
    return paths


def worker(folder: str) -> dict:
    from meshmark.plugins.formats import read_mesh

    out = {}
    for path in sorted(Path(folder).glob("*.*")):
        if path.suffix not in (".obj", ".ply") or path.name.startswith("copy-"):
            continue
        doc = read_mesh(path)
        P = perturbed(doc.positions, 7)
        target = Path(folder) / f"copy-{path.name}"
        doc.write(target, P)  # once untimed: compiled loops loaded
        start = time.process_time()
        doc.write(target, P)
        cpu = time.process_time() - start
        out[path.name] = {"sha256": hashlib.sha256(target.read_bytes()).hexdigest(), "cpu": cpu}
        target.unlink()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", help="the earlier revision (a commit)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker)))
        return 0
    if not args.before:
        ap.error("--before is required")
    print(f"# {common.command_line()}\n# {common.now()}; revision {common.git_revision()} against "
          f"{args.before}; {common.machine()}")  # fmt: skip
    script = str(Path(__file__).resolve())
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as data:
        write_inputs(Path(data))
        tree = common.revision_tree(args.before, Path(tmp))
        import os
        import subprocess

        runs = {}
        for side, pythonpath in (("before", str(tree)), ("after", None)):
            env = dict(os.environ)
            env.pop("PYTHONPATH", None)
            if pythonpath:
                env["PYTHONPATH"] = pythonpath
            done = subprocess.run([sys.executable, script, "--worker", data], env=env,
                                  check=True, capture_output=True, text=True)  # fmt: skip
            runs[side] = json.loads(done.stdout.strip().splitlines()[-1])
    print("\n| file | write CPU s before / after | bytes |\n|---|---|---|")
    for name, b in runs["before"].items():
        a = runs["after"][name]
        same = "same" if a["sha256"] == b["sha256"] else "**differ**"
        print(f"| {name} | {b['cpu']:.3f} / {a['cpu']:.3f} | {same} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
