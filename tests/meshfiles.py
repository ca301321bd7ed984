"""Small self-contained mesh files for the hardening tests (no fixture: plain arrays and bytes).

``bumpy_sphere()`` is a 2,562-vertex surface that carries a 64-bit mark; the writers put it on
disk as OBJ, PLY (ASCII or binary), glTF (external or embedded buffer) and GLB, with hooks to
add side files (``mtllib``, ``map_Kd``, extra buffers, images) so a test can make them hostile.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from meshmark.testing.shapes import icosphere


def bumpy_sphere(subdivisions: int = 4, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 vertices and (m, 3) int64 faces of a lumpy closed surface."""
    sphere = icosphere(subdivisions)
    V, F = np.array(sphere.vertices, dtype=np.float64), np.asarray(sphere.faces, dtype=np.int64)
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(6, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    bumps = sum(0.25 * np.exp(-8.0 * np.sum((V - c) ** 2, axis=1)) for c in centres)
    V = V * (1.0 + bumps)[:, None] * np.array([1.0, 0.8, 0.6])
    return V, F


def obj_text(V: np.ndarray, F: np.ndarray, header: str = "") -> str:
    """OBJ text: ``header`` lines (e.g. ``mtllib m.mtl``), then ``v`` and ``f`` lines."""
    lines = [header] if header else []
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F.tolist()]
    return "\n".join(lines) + "\n"


def write_obj(path: Path, V: np.ndarray, F: np.ndarray, header: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(obj_text(V, F, header))
    return path


def ply_bytes(V: np.ndarray, F: np.ndarray, *, binary: bool = True,
              vertex_count: int | None = None, face_count: int | None = None) -> bytes:
    """A PLY file; the header's counts can be made to lie with ``vertex_count``/``face_count``."""
    fmt = "binary_little_endian" if binary else "ascii"
    head = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(V) if vertex_count is None else vertex_count}"
        "\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(F) if face_count is None else face_count}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode()
    if not binary:
        body = "".join(f"{x} {y} {z}\n" for x, y, z in V.astype(np.float32).tolist())
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in F.tolist())
        return head + body.encode()
    vertex = V.astype("<f4").tobytes()
    face = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, F
    return head + vertex + face.tobytes()


def gltf_document(V: np.ndarray, F: np.ndarray) -> tuple[dict, bytes]:
    """glTF JSON (one mesh, one node) and its binary buffer (positions then uint32 indices)."""
    positions = V.astype("<f4").tobytes()
    indices = F.astype("<u4").tobytes()
    blob = positions + indices
    document = {
        "asset": {"version": "2.0", "generator": "meshmark hardening tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(V), "type": "VEC3",
             "min": V.min(axis=0).astype(np.float32).tolist(),
             "max": V.max(axis=0).astype(np.float32).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": F.size, "type": "SCALAR"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(positions)},
            {"buffer": 0, "byteOffset": len(positions), "byteLength": len(indices)},
        ],
        "buffers": [{"byteLength": len(blob)}],
    }
    return document, blob


def meshopt_gltf_document(
    V: np.ndarray, F: np.ndarray, bits: int = 14, ext: str = "EXT_meshopt_compression",
    version: int = 0,
) -> tuple[dict, bytes]:
    """Like :func:`gltf_document`, laid out as gltfpack does with meshopt compression.

    Positions are ``bits``-bit unsigned integers (KHR_mesh_quantization, USHORT padded to 4
    components, placed by the node's scale and translation) in an ATTRIBUTES stream (codec
    ``version``), the triangles a TRIANGLES stream, both in buffer 0; buffer 1 is the fallback
    placeholder. ``ext`` is EXT_ or KHR_meshopt_compression.
    """
    import meshopt

    lo = V.min(axis=0)
    step = float((V.max(axis=0) - lo).max()) / (2**bits - 1)
    q = np.zeros((len(V), 4), "<u2")
    q[:, :3] = np.rint((V - lo) / step)
    indices = F.astype("<u4").ravel()
    streams = [meshopt.encode_gltf_buffer(q, "ATTRIBUTES", version),
               meshopt.encode_gltf_buffer(indices, "TRIANGLES")]
    blob, offsets = b"", []
    for stream in streams:
        offsets.append(len(blob))
        blob += stream + b"\0" * (-len(stream) % 4)
    layout = [(len(V), 8, "ATTRIBUTES", 34962), (F.size, 4, "TRIANGLES", 34963)]
    views, start = [], 0
    for (count, stride, mode, target), offset, stream in zip(layout, offsets, streams, strict=True):
        view = {"buffer": 1, "byteOffset": start, "byteLength": count * stride, "target": target,
                "extensions": {ext: {"buffer": 0, "byteOffset": offset, "byteLength": len(stream),
                                     "byteStride": stride, "mode": mode, "count": count}}}
        if mode == "ATTRIBUTES":
            view["byteStride"] = stride
        views.append(view)
        start += count * stride
    stored = q[:, :3]
    document = {
        "asset": {"version": "2.0", "generator": "meshmark hardening tests"},
        "extensionsUsed": ["KHR_mesh_quantization", ext],
        "extensionsRequired": ["KHR_mesh_quantization", ext],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": lo.tolist(), "scale": [step] * 3}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5123, "count": len(V), "type": "VEC3",
             "min": stored.min(axis=0).tolist(), "max": stored.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": F.size, "type": "SCALAR"},
        ],
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)},
                    {"byteLength": start, "extensions": {ext: {"fallback": True}}}],
    }
    return document, blob


def glb_bytes(document: dict, blob: bytes | None) -> bytes:
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text
    if blob is not None:
        padded = blob + b"\0" * (-len(blob) % 4)
        body += struct.pack("<II", len(padded), 0x004E4942) + padded
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def write_glb(path: Path, V: np.ndarray, F: np.ndarray) -> Path:
    document, blob = gltf_document(V, F)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(glb_bytes(document, blob))
    return path


def write_gltf(path: Path, V: np.ndarray, F: np.ndarray, *, embedded: bool = False,
               extra: dict | None = None) -> Path:
    """A .gltf with its buffer in ``<stem>.bin`` (or a data URI); ``extra`` merges into the JSON
    (e.g. ``{"images": [{"uri": "tex.png"}]}``)."""
    document, blob = gltf_document(V, F)
    path.parent.mkdir(parents=True, exist_ok=True)
    if embedded:
        uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    else:
        uri = path.stem + ".bin"
        (path.parent / uri).write_bytes(blob)
    document["buffers"] = [{"byteLength": len(blob), "uri": uri}]
    for key, value in (extra or {}).items():
        if isinstance(value, list) and isinstance(document.get(key), list):
            document[key] = document[key] + value
        else:
            document[key] = value
    path.write_text(json.dumps(document, indent=2))
    return path


def call_with_deadline(function, seconds: float, fifos: tuple[Path, ...] = ()):
    """``function()`` in a thread; if it has not returned after ``seconds``, the FIFOs it may be
    blocked on are opened for writing and closed (unblocking it) and AssertionError is raised.
    Returns ``function``'s result or re-raises its exception."""
    import contextlib
    import os
    import threading

    box: dict = {}

    def run() -> None:
        try:
            box["value"] = function()
        except BaseException as exc:  # handed back to the caller
            box["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        for fifo in fifos:
            with contextlib.suppress(OSError):
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        thread.join(5.0)
        raise AssertionError(f"still blocked after {seconds} s")
    if "error" in box:
        raise box["error"]
    return box.get("value")


def run_limited(code: str, memory_bytes: int, timeout: float = 120.0):
    """Run ``code`` in a fresh Python under ``RLIMIT_AS = memory_bytes``; the completed process.

    The child's environment is the parent's, so the editable meshmark install is importable.
    """
    import resource
    import subprocess
    import sys

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=limit)
