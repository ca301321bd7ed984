"""Whole-process ``meshmark embed`` of one file: an earlier revision against this tree, alternated
in one run, by CPU time (user and system seconds of the subprocess, from its rusage) and minor
page faults.

Each round runs both trees' ``python -m meshmark.pipeline.cli embed FILE --owner x --out DIR``
(a fresh registry home each, made before the timer starts), in alternating order (base first
in odd rounds); the earlier revision's code comes from ``git archive`` (common.revision_tree)
and runs on the same interpreter. Both trees' numba kernels are compiled (and cached) by an
untimed first round. Files: written as bench/speed/wholeproc.py writes them (binary PLY saved
by pymeshlab, GLB from meshmark.testing.gltf): the bunny at 556k vertices (run.make_mesh;
skipped without ../shared/models) and ``meshmark.testing.shapes.blob`` of two seeds.

    python bench/speed/embed_cost_ab.py --before 86318b6 --rounds 4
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
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import common  # noqa: E402


def inputs(folder: Path, meshes: list[str], encodings: list[str]) -> dict[str, Path]:
    import numpy as np
    import wholeproc

    from meshmark.testing.shapes import blob

    paths = {}
    for name in meshes:
        if name == "bunny":
            if not common.MODELS_DIR.is_dir():
                print("bunny skipped: no models folder", file=sys.stderr)
                continue
            V, F, _ = wholeproc.make_arrays("bunny", False)
        else:  # blob:SEED
            mesh = blob(7, seed=int(name.split(":")[1]))
            V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        got = wholeproc.write_inputs(folder, name.replace(":", "-"), V, F, encodings)
        paths.update({f"{name}.{e}": p for e, p in got.items()})
    return paths


def run_embed(path: Path, root: Path, pythonpath: str | None, tag: str) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    home = root / f"home-{tag}"
    out = root / f"out-{tag}"
    shutil.rmtree(home, ignore_errors=True)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    env["MESHMARK_HOME"] = str(home)
    cli = [sys.executable, "-m", "meshmark.pipeline.cli"]
    for args in (["init"], ["owners", "add", "x"]):
        subprocess.run(cli + args, env=env, check=True, capture_output=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cli + ["embed", str(path), "--owner", "x", "--out", str(out)], env=env,
                   check=True, capture_output=True)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    shutil.rmtree(out)  # (a fresh home's key is random: bench/speed/keys_identical.py compares)
    return {"user": after.ru_utime - before.ru_utime, "sys": after.ru_stime - before.ru_stime,
            "minflt": after.ru_minflt - before.ru_minflt}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", required=True)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--meshes", default="bunny,blob:1,blob:2")
    ap.add_argument("--encodings", default="ply,glb")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    head = (f"# {common.command_line()}; {common.now()}; revision {common.git_revision()} "
            f"against {args.before}; {common.machine()}")  # fmt: skip
    print(head, flush=True)
    rows: dict[str, dict[str, list[dict]]] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-embedcost-") as tmp:
        root = Path(tmp)
        (root / "tree").mkdir()
        tree = str(common.revision_tree(args.before, root / "tree"))
        files = inputs(root, args.meshes.split(","), args.encodings.split(","))
        for name, path in files.items():
            for side, pp in (("base", tree), ("new", None)):  # compile both: untimed
                run_embed(path, root, pp, side)
            rows[name] = {"base": [], "new": []}
            for r in range(args.rounds):
                order = (("base", tree), ("new", None)) if r % 2 == 0 else (("new", None),
                                                                            ("base", tree))
                for side, pp in order:
                    rows[name][side].append(run_embed(path, root, pp, side))
            print(f"{name} done; load {Path('/proc/loadavg').read_text().split()[:3]}; "
                  + row(name, rows[name]), flush=True)  # fmt: skip
            if args.out:
                args.out.write_text(json.dumps({"header": head, "rows": rows}, indent=1))
    print("\n| file | CPU s base / new (median) | **new / base** (median of rounds) "
          "| system s base / new | minor faults base / new |")
    print("|---|---|---|---|---|")
    for name, sides in rows.items():
        print(row(name, sides))
    all_b = [x["user"] + x["sys"] for s in rows.values() for x in s["base"]]
    all_n = [x["user"] + x["sys"] for s in rows.values() for x in s["new"]]
    if all_b:
        print(f"\nall files: CPU s base {sum(all_b):.1f}, new {sum(all_n):.1f} "
              f"({sum(all_n) / sum(all_b):.3f}x)")
    print(f"load average at the end: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    return 0


def row(name: str, sides: dict[str, list[dict]]) -> str:
    """The table row of one file's rounds."""
    b, n = sides["base"], sides["new"]
    cpu = [(x["user"] + x["sys"]) for x in b], [(x["user"] + x["sys"]) for x in n]
    ratio = statistics.median(y / x for x, y in zip(*cpu, strict=True))
    return (f"| {name} | {statistics.median(cpu[0]):.2f} / {statistics.median(cpu[1]):.2f} "
            f"| **{ratio:.3f}** | {statistics.median(x['sys'] for x in b):.2f} / "
            f"{statistics.median(x['sys'] for x in n):.2f} | "
            f"{statistics.median(x['minflt'] for x in b):,.0f} / "
            f"{statistics.median(x['minflt'] for x in n):,.0f} |")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
