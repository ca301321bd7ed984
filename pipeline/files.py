"""Small file helpers the use cases share: content hashes and writing a generated mesh."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from meshmark.plugins.formats.base import atomic_write
from meshmark.plugins.formats.errors import CorruptFileError

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes: identifies a source asset, a delivered copy, a scan."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise CorruptFileError(f"cannot read file: {exc.strerror or exc}", str(path)) from None
    return digest.hexdigest()


def write_ply_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a bare triangle mesh as binary PLY (atomically).

    The format plugins only rewrite files they read; generated meshes (demo, tests, a leak
    simulated by an attack) need a writer from scratch.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions, stored as float32 like most exporters do.
    faces : (m, 3) int
        Triangles.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    vertex = np.empty(len(V), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    vertex["x"], vertex["y"], vertex["z"] = V[:, 0], V[:, 1], V[:, 2]
    face = np.empty(len(F), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = F
    ply = PlyData(
        [PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")], text=False
    )
    atomic_write(Path(path), ply.write)


def write_obj_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a bare triangle mesh as OBJ (``v`` and ``f`` lines, atomically)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64) + 1
    text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
    text += "".join(f"f {a} {b} {c}\n" for a, b, c in F.tolist())
    atomic_write(Path(path), lambda handle: handle.write(text.encode("ascii")))
