"""Shared helpers of the benchmarks: where the models are, how to load them, machine facts."""

from __future__ import annotations

import contextlib
import datetime
import os
import platform
import shlex
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# the test models live beside the repository (../shared/models); MESHMARK_MODELS overrides
MODELS_DIR = Path(os.environ.get("MESHMARK_MODELS", REPO.parent / "shared" / "models"))
MODEL_NAMES = ("dragon", "horse", "bunny")


def models_dir() -> Path:
    """The models folder, or exit with a clear message if it is absent."""
    if not MODELS_DIR.is_dir():
        sys.exit(
            f"meshmark bench: the models folder {MODELS_DIR} does not exist.\n"
            "The benchmarks read dragon.ply, horse.ply and bunny.ply from ../shared/models "
            "(beside the repository); set MESHMARK_MODELS=/path/to/models to point elsewhere."
        )
    return MODELS_DIR


def load_arrays(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(V (n, 3) float64, F (m, 3) int64) of ``<models>/<name>.ply``, read with pymeshlab."""
    import pymeshlab

    path = models_dir() / f"{name}.ply"
    if not path.is_file():
        sys.exit(f"meshmark bench: model {path} not found (known: {', '.join(MODEL_NAMES)})")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


def load_mesh(name: str):
    from meshmark.core.mesh import Mesh

    V, F = load_arrays(name)
    return Mesh.from_arrays(V, F)


def command_line() -> str:
    """The command that is running, relative to the repository root."""
    script = Path(sys.argv[0]).resolve()
    with contextlib.suppress(ValueError):
        script = script.relative_to(REPO)
    return " ".join(["python", shlex.quote(str(script)), *map(shlex.quote, sys.argv[1:])])


def machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (
        f"{platform.node() or 'host'}: {platform.machine()}, nproc = {os.cpu_count()}, "
        f"Python {platform.python_version()}, load average at start "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}"
    )


def now() -> str:
    return datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")


def git_revision() -> str:
    import subprocess

    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except Exception:  # noqa: BLE001
        return "unknown"


def limit_threads() -> None:
    """One BLAS/OpenMP thread per process (call before numpy is imported in workers)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


PACKAGES = ("core", "db", "pipeline", "plugins", "testing")  # the meshmark package's folders


def revision_tree(rev: str, into: Path) -> Path:
    """A directory whose ``meshmark`` package is revision ``rev``'s code (for PYTHONPATH): the
    before side of a bench that times two revisions in one run."""
    import subprocess

    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True,
                             capture_output=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    pkg = into / "pkg" / "meshmark"
    pkg.mkdir(parents=True)
    for name in PACKAGES:
        (pkg / name).symlink_to(into / name)
    return into / "pkg"


def worker_run(script: str, pythonpath: str | None) -> dict:
    """The JSON ``script --worker`` prints last, run in a fresh process whose ``meshmark`` is
    the tree at ``pythonpath`` (a :func:`revision_tree`), or the installed one if None."""
    import json
    import subprocess

    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    done = subprocess.run([sys.executable, script, "--worker"], env=env, check=True,
                          capture_output=True, text=True)  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])
