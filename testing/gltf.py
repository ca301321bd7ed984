"""glTF and GLB files assembled field by field, so tests control every byte.

Used by the format tests and benchmarks; none of the product imports it.
"""

from __future__ import annotations

import base64
import json
import struct
import zlib
from pathlib import Path

import numpy as np

# component types (glTF 2.0 spec, accessor.componentType)
FLOAT, SHORT, BYTE, USHORT, UINT = 5126, 5122, 5120, 5123, 5125


class GltfBuilder:
    """Assemble glTF JSON and one binary buffer by hand, so every field is under test control."""

    def __init__(self) -> None:
        self.json: dict = {
            "asset": {"version": "2.0", "generator": "meshmark tests"},
            "accessors": [],
            "bufferViews": [],
            "meshes": [],
            "nodes": [],
            "scenes": [{"nodes": []}],
            "scene": 0,
        }
        self.blob = bytearray()

    def view(self, data: bytes, **extra) -> int:
        """Append a bufferView (4-byte aligned) holding ``data``; returns its index."""
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.json["bufferViews"].append(
            {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data), **extra}
        )
        self.blob += data
        return len(self.json["bufferViews"]) - 1

    def accessor(self, array: np.ndarray, kind: str, component: int, **extra) -> int:
        """An accessor over a new view of ``array``; ``bounds=True`` adds min/max."""
        view = self.view(np.ascontiguousarray(array).tobytes())
        acc = {"bufferView": view, "componentType": component, "count": len(array), "type": kind}
        if extra.pop("bounds", False):
            acc["min"] = [v.item() for v in array.min(axis=0)]
            acc["max"] = [v.item() for v in array.max(axis=0)]
        acc.update(extra)
        self.json["accessors"].append(acc)
        return len(self.json["accessors"]) - 1

    def mesh(self, primitives: list[dict]) -> int:
        self.json["meshes"].append({"primitives": primitives})
        return len(self.json["meshes"]) - 1

    def node(self, root: bool = True, **fields) -> int:
        self.json["nodes"].append(fields)
        index = len(self.json["nodes"]) - 1
        if root:
            self.json["scenes"][0]["nodes"].append(index)
        return index

    def glb(self, path: Path) -> Path:
        """Write a GLB (JSON chunk + BIN chunk) to ``path``."""
        self.json["buffers"] = [{"byteLength": len(self.blob)}]
        text = json.dumps(self.json).encode()
        text += b" " * (-len(text) % 4)
        blob = bytes(self.blob) + b"\0" * (-len(self.blob) % 4)
        body = struct.pack("<II", len(text), 0x4E4F534A) + text
        body += struct.pack("<II", len(blob), 0x004E4942) + blob
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        return path

    def gltf(self, path: Path, data_uri: bool = False) -> Path:
        """Write a .gltf with the buffer beside it (``<stem>.bin``) or inline as a data URI."""
        if data_uri:
            uri = "data:application/octet-stream;base64," + base64.b64encode(self.blob).decode()
        else:
            uri = path.stem + ".bin"
            (path.parent / uri).write_bytes(bytes(self.blob))
        self.json["buffers"] = [{"byteLength": len(self.blob), "uri": uri}]
        path.write_text(json.dumps(self.json, indent=2))
        return path


def tiny_png() -> bytes:
    """A valid 1x1 RGB PNG (the validator decodes image headers)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    pixels = zlib.compress(b"\0\xff\0\0")
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", pixels) + chunk(
        b"IEND", b""
    )


def grid_surface(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 3) float32 bumpy grid and (2(n-1)^2, 3) uint16 triangles."""
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    P = np.column_stack([u.ravel(), v.ravel(), 0.2 * np.sin(3 * u.ravel()) * v.ravel()])
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    F = np.vstack([np.column_stack([a, a + 1, a + n]), np.column_stack([a + 1, a + n + 1, a + n])])
    return P.astype(np.float32), F.astype(np.uint16)


def quat(axis, angle: float) -> list[float]:
    """Unit quaternion [x, y, z, w] of a rotation by ``angle`` radians about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return [*(axis * np.sin(angle / 2)).tolist(), float(np.cos(angle / 2))]
