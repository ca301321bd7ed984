"""New keys and marked copies against an earlier revision's: the same bytes, and their CPU time.

For each mesh and codeword length, in a fresh process per revision: the mesh welded and cleaned
as ``meshmark embed`` does (``weld_and_clean``: the vertices come out sorted by position), analysed,
a key created under a fixed secret at 60 dB (``create_key``: spacing, cell table, calibration)
and one owner's copy embedded with it; the SHA-256 of the key's bytes and the copy's vertices, and
the CPU seconds (process_time) of the key and of the copy; then the registration reference
``meshmark embed`` stores (``reference_blobs``: the reference and its shortlist descriptors),
its SHA-256 and CPU seconds. Meshes: bench/speed's 556k bunny
(run.make_mesh; skipped without ../shared/models), blob(6), rounded_box(5), box(20); 64 and 256
bits (the bunny's faces in C order, as meshmark's readers give them). Keys of the window
layout (every key before the displacement layouts) are asked for by name where the tree has
layouts, so they compare with an earlier tree's; other layouts' rows are printed as new. A speed
change that keeps every decision must print ``same`` on every compared row.

    python bench/speed/keys_identical.py --before 5ed02bf     # prints; nothing written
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

BITS = (64, 256)
SECRET = b"keys-identical".ljust(32, b".")


def worker() -> dict:
    import numpy as np

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.pipeline.registered import reference_blobs
    from meshmark.plugins.cleaning import weld_and_clean
    from meshmark.testing.shapes import blob, box, rounded_box

    meshes = {"blob(6)": blob(6, seed=2), "rounded_box(5)": rounded_box(5), "box(20)": box(20)}
    if common.MODELS_DIR.is_dir():
        import run

        V, F, _ = run.make_mesh(556_000)
        # faces in C order, as meshmark's readers give them (pymeshlab's are in Fortran order)
        meshes = {"bunny 556k": (V, np.ascontiguousarray(F)), **meshes}
    try:  # a tree with displacement layouts: the window layout (every earlier key) by name
        from meshmark.core.robust import layout

        layouts = {"": {layout.FIELD: layout.WINDOW}}
        layouts.update({f", {x} layout": {layout.FIELD: x} for x in (layout.NORMAL,)})
    except ImportError:  # an earlier tree: its keys are the window layout's
        layouts = {"": None}
    rows = {}
    for name, mesh in meshes.items():
        V, F = mesh if isinstance(mesh, tuple) else (mesh.vertices, mesh.faces)
        welded = weld_and_clean(np.asarray(V), np.asarray(F)).mesh
        for n_bits in BITS:
            for suffix, params in layouts.items():
                analysis = api.analyze(welded)
                start = time.process_time()
                key = api.create_key(analysis, n_bits, secret=SECRET, params=params,
                                     target_snr_db=60.0)  # fmt: skip
                key_cpu = time.process_time() - start
                start = time.process_time()
                copy = api.embed(analysis, key, owner_codeword(SECRET, "owner", n_bits), 60.0)
                copy_cpu = time.process_time() - start
                digest = hashlib.sha256(key.to_bytes() + copy.vertices.tobytes()).hexdigest()
                rows[f"{name}, {n_bits} bits{suffix}"] = {"digest": digest, "key": key_cpu,
                                                          "copy": copy_cpu}  # fmt: skip
        start = time.process_time()
        blobs = reference_blobs(welded)
        rows[f"{name}, reference"] = {"digest": hashlib.sha256(b"".join(blobs)).hexdigest(),
                                      "reference": time.process_time() - start}  # fmt: skip
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", help="the earlier revision (a commit)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker()))
        return 0
    if not args.before:
        ap.error("--before is required")
    print(f"# {common.command_line()}; {common.now()}; revision {common.git_revision()} against "
          f"{args.before}; {common.machine()}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="meshmark-keys-") as tmp:
        tree = common.revision_tree(args.before, Path(tmp))
        script = str(Path(__file__).resolve())
        common.worker_run(script, str(tree))  # compiles the earlier kernels: untimed
        before = common.worker_run(script, str(tree))
        after = common.worker_run(script, None)
    print("| mesh, bits | key CPU s before / after | copy CPU s before / after | bytes |")
    print("|---|---|---|---|")
    for name, a in after.items():
        if "reference" in a:
            continue
        b = before.get(name)
        if b is None:  # a layout the earlier tree does not have
            print(f"| {name} | - / {a['key']:.2f} | - / {a['copy']:.2f} | new |")
            continue
        print(f"| {name} | {b['key']:.2f} / {a['key']:.2f} | {b['copy']:.2f} / {a['copy']:.2f} "
              f"| {'same' if a['digest'] == b['digest'] else '**DIFFERENT**'} |")  # fmt: skip
    print("\n| mesh | registration reference CPU s before / after | bytes (reference and "
          "shortlist descriptors) |")
    print("|---|---|---|")
    for name, b in before.items():
        if "reference" in b:
            a = after[name]
            same = "same" if a["digest"] == b["digest"] else "**DIFFERENT**"
            print(f"| {name.removesuffix(', reference')} | {b['reference']:.2f} / "
                  f"{a['reference']:.2f} | {same} |")  # fmt: skip
    return 0 if all(after[k]["digest"] == v["digest"] for k, v in before.items()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
