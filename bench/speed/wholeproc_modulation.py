"""Whole-process `meshmark embed` of the ~551k-vertex bunny OBJ with a QIM key and with an
antipodal key (schema 5), against MeshLab's load + curvature + save of the same file, alternated
in each round (wholeproc.py's subprocesses, CPU seconds from the children's rusage; the key's
modulation is the registry's setting, a TOML file named by MESHMARK_CONFIG). numba's kernels:
one untimed embed of a 10k blob OBJ per side first (this tree's cache).

    MESHMARK_MODELS=/work/shared/models python bench/speed/wholeproc_modulation.py --rounds 2
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import wholeproc as wp  # noqa: E402


def embed(path: Path, root: Path, tag: str, modulation: str) -> float:
    config = root / f"{modulation}.toml"
    config.write_text(f'modulation = "{modulation}"\n')
    env = {**wp.fresh_home(root, tag), "MESHMARK_CONFIG": str(config)}
    out = root / f"out-{tag}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    wp.timed_run(wp.meshmark_command() + ["embed", str(path), "--owner", "x", "--out", str(out)],
                 env)  # fmt: skip
    shutil.rmtree(out)
    return wp.LAST_CPU[0]


def meshlab(path: Path, root: Path) -> float:
    ml_out = root / f"ml{path.suffix}"
    wp.timed_run([sys.executable, "-c", wp.MESHLAB_SCRIPT, str(path), str(ml_out)], None)
    ml_out.unlink(missing_ok=True)
    return wp.LAST_CPU[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="meshmark-wpmod-") as tmp:
        root = Path(tmp)
        from meshmark.testing.shapes import blob

        small = blob(subdivisions=5)
        warm = wp.write_inputs(root, "warm", small.vertices, small.faces, ["obj"])["obj"]
        for m in ("qim", "antipodal"):
            embed(warm, root, f"warm-{m}", m)
        V, F, _ = wp.make_arrays("bunny", False)
        path = wp.write_inputs(root, "bunny", V, F, ["obj"])["obj"]
        got: dict[str, list[float]] = {"meshlab": [], "qim": [], "antipodal": []}
        for r in range(args.rounds):
            sides = ["meshlab", "qim", "antipodal"] if r % 2 == 0 else ["antipodal", "qim",
                                                                        "meshlab"]  # fmt: skip
            for s in sides:
                got[s].append(meshlab(path, root) if s == "meshlab" else
                              embed(path, root, f"{s}{r}", s))  # fmt: skip
            print({s: round(v[-1], 2) for s, v in got.items()}, wp.loadavg(), flush=True)
        ratios = {s: [a / b for a, b in zip(got[s], got["meshlab"], strict=True)]
                  for s in ("qim", "antipodal")}  # fmt: skip
        print(json.dumps({"vertices": len(V), "cpu_s": got, "ratio": ratios,
                          "median": {s: statistics.median(v) for s, v in ratios.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
