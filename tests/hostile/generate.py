"""More than 60 kinds of bad file across OBJ, PLY, glTF and GLB, each with what meshmark must do.

``generate(folder, home)`` writes every case under ``folder`` (side files beside them, symlinks
into ``home`` where a case wants the master key) and returns the :class:`Case` list. Every case
here must make both ``meshmark scan FILE`` and ``meshmark embed FILE --owner alice --out ...``
exit 2 with exactly one stderr line that names the file; the suite checks the rest (input bytes
unchanged, nothing written outside the output folder, memory under the ceiling).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from meshfiles import (
    bumpy_sphere,
    glb_bytes,
    gltf_document,
    meshopt_gltf_document,
    obj_text,
    ply_bytes,
)


@dataclass(frozen=True)
class Case:
    """One hostile file: ``kind`` (its id), the format, the file, and the exit codes expected."""

    kind: str
    fmt: str
    path: Path
    scan_exit: int = 2
    embed_exit: int = 2


V, F = bumpy_sphere(2)  # 162 vertices: small, but a real surface
RNG = np.random.default_rng(12)


def _obj(header: str = "", V=V, F=F) -> bytes:
    return obj_text(V, F, header).encode()


def _gltf_json(mutate: Callable[[dict], None] | None = None, blob: bytes | None = None) -> bytes:
    import base64

    document, data = gltf_document(V, F)
    data = data if blob is None else blob
    document["buffers"] = [{"byteLength": len(data), "uri": "data:application/octet-stream;"
                            "base64," + base64.b64encode(data).decode()}]
    if mutate:
        mutate(document)
    return json.dumps(document).encode()


def _glb(mutate: Callable[[dict], None] | None = None, blob: bytes | None = None) -> bytes:
    document, data = gltf_document(V, F)
    if mutate:
        mutate(document)
    return glb_bytes(document, data if blob is None else blob)


def _set(path: list, value) -> Callable[[dict], None]:
    def mutate(document: dict) -> None:
        target = document
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return mutate


MESHOPT = "EXT_meshopt_compression"


def _meshopt_glb(mutate: Callable[[dict], None] | None = None,
                 garble: int | None = None) -> bytes:
    """A meshopt-compressed GLB (gltfpack's layout); ``garble`` = a view whose stream is
    scrambled (its header byte included, so no decoder can take it for a stream)."""
    document, blob = meshopt_gltf_document(V, F)
    if garble is not None:
        ext = document["bufferViews"][garble]["extensions"][MESHOPT]
        start, end = ext["byteOffset"], ext["byteOffset"] + ext["byteLength"]
        blob = blob[:start] + bytes((b * 37 + 11) % 256 for b in blob[start:end]) + blob[end:]
    if mutate:
        mutate(document)
    return glb_bytes(document, blob)


def _meshopt_gltf(garble: int | None) -> bytes:
    """:func:`_meshopt_glb` as a .gltf with its stream buffer in a data URI."""
    import base64

    data = _meshopt_glb(garble=garble)
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    blob = data[20 + length + 8 :]
    document["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                     + base64.b64encode(blob).decode())
    return json.dumps(document).encode()


def _meshopt_set(view: int, **fields) -> Callable[[dict], None]:
    def mutate(document: dict) -> None:
        document["bufferViews"][view]["extensions"][MESHOPT].update(fields)

    return mutate


def _positions_blob(values: np.ndarray) -> bytes:
    return values.astype("<f4").tobytes() + F.astype("<u4").tobytes()


def generate(folder: Path, home: Path) -> list[Case]:
    """Write every case under ``folder``; see the module docstring."""
    folder.mkdir(parents=True, exist_ok=True)
    key = home / "master.key"
    cases: list[Case] = []

    def add(kind: str, name: str, data: bytes | None, **expect: int) -> Path:
        case_dir = folder / kind
        case_dir.mkdir()
        path = case_dir / name
        if data is not None:
            path.write_bytes(data)
        fmt = {".obj": "obj", ".ply": "ply", ".gltf": "gltf", ".glb": "glb"}[
            os.path.splitext(os.fsencode(name))[1].decode("ascii", "replace").lower()]
        cases.append(Case(kind, fmt, path, **expect))
        return path

    nan = V.copy()
    nan[5, 1] = np.nan
    inf = V.copy()
    inf[7, 0] = np.inf
    flat = V.copy()
    flat[:, 2] = 0.0
    same = np.zeros_like(V)
    line = np.column_stack([np.linspace(0, 1, len(V))] * 3)

    # ---------------------------------------------------------------- OBJ
    add("obj-empty", "m.obj", b"")
    add("obj-random-bytes", "m.obj", RNG.bytes(4096))
    add("obj-comments-only", "m.obj", b"# nothing here\n# at all\n")
    add("obj-vertices-no-faces", "m.obj", obj_text(V, F[:0]).encode())
    add("obj-bad-float", "m.obj", _obj() + b"v a b c\n")
    add("obj-two-coordinates", "m.obj", b"v 1 2\n" + _obj())
    add("obj-face-index-zero", "m.obj", _obj() + b"f 0 1 2\n")
    add("obj-face-index-past-end", "m.obj", _obj() + b"f 1 2 99999\n")
    add("obj-negative-index-past-start", "m.obj", _obj() + b"f -1 -2 -99999\n")
    add("obj-face-garbage", "m.obj", _obj() + b"f a b c\n")
    add("obj-nan", "m.obj", obj_text(nan, F).encode().replace(b"nan", b"nan"))
    add("obj-inf", "m.obj", obj_text(inf, F).encode())
    add("obj-1e300", "m.obj", obj_text(V * 1e300, F).encode())
    add("obj-all-one-point", "m.obj", obj_text(same, F).encode())
    add("obj-collinear", "m.obj", obj_text(line, F).encode())
    add("obj-flat", "m.obj", obj_text(flat, F).encode())
    add("obj-nul-bytes", "m.obj", b"\0" * 2048)
    add("obj-truncated", "m.obj", _obj()[: len(_obj()) // 2].rsplit(b"\n", 1)[0] + b"\nv 1.0")
    add("obj-utf16", "m.obj", _obj().decode().encode("utf-16"))
    p = add("obj-mtllib-symlink-to-master-key", "m.obj", _obj("mtllib m.mtl"))
    (p.parent / "m.mtl").symlink_to(key)
    p = add("obj-hidden-mtllib-symlink-to-master-key", "m.obj", _obj("mtllib .m.mtl"))
    (p.parent / ".m.mtl").symlink_to(key)
    p = add("obj-texture-symlink-to-master-key", "m.obj", _obj("mtllib m.mtl"))
    (p.parent / "m.mtl").write_text("newmtl a\nmap_Kd key.png\n")
    (p.parent / "key.png").symlink_to(key)
    p = add("obj-mtllib-escapes-the-folder", "m.obj", _obj("mtllib ../obj-escape-target.mtl"))
    (folder / "obj-escape-target.mtl").write_text("newmtl a\n")
    p = add("obj-mtllib-absolute", "m.obj", _obj(f"mtllib {os.path.abspath(key)}"))
    p = add("obj-mtllib-fifo", "m.obj", _obj("mtllib m.mtl"))
    os.mkfifo(p.parent / "m.mtl")
    p = add("obj-texture-dev-zero", "m.obj", _obj("mtllib m.mtl"))
    (p.parent / "m.mtl").write_text("newmtl a\nmap_Kd zero.png\n")
    (p.parent / "zero.png").symlink_to("/dev/zero")

    # ---------------------------------------------------------------- PLY
    good_ply = ply_bytes(V, F)
    add("ply-empty", "m.ply", b"")
    add("ply-random-bytes", "m.ply", RNG.bytes(4096))
    add("ply-magic-only", "m.ply", b"ply\n")
    add("ply-no-end-header", "m.ply", good_ply.split(b"end_header")[0])
    add("ply-bad-format-line", "m.ply", good_ply.replace(b"binary_little_endian", b"binary_42"))
    add("ply-binary-truncated", "m.ply", good_ply[: len(good_ply) * 2 // 3])
    ascii_ply = ply_bytes(V, F, binary=False)
    add("ply-ascii-truncated", "m.ply", ascii_ply[: len(ascii_ply) * 2 // 3])
    add("ply-vertex-count-2e9", "m.ply", ply_bytes(V, F, vertex_count=2_000_000_000))
    add("ply-face-count-1e7", "m.ply", ply_bytes(V, F, face_count=10_000_000))
    add("ply-ascii-face-count-2e9", "m.ply", ply_bytes(V, F, binary=False,
                                                       face_count=2_000_000_000))
    add("ply-negative-count", "m.ply", ply_bytes(V, F, vertex_count=-5))
    add("ply-face-index-past-end", "m.ply", ply_bytes(V, np.vstack([F, [[0, 1, 9999]]])))
    add("ply-negative-face-index", "m.ply", ply_bytes(V, np.vstack([F, [[0, 1, -7]]])))
    add("ply-nan", "m.ply", ply_bytes(nan, F))
    add("ply-inf", "m.ply", ply_bytes(inf, F))
    add("ply-1e300-ascii", "m.ply", ply_bytes(V, F, binary=False).replace(b"\n0.", b"\n1e300", 3))
    add("ply-no-faces", "m.ply", ply_bytes(V, F[:0]))
    add("ply-no-vertex-element", "m.ply",
        b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        b"end_header\n3 0 1 2\n")
    add("ply-missing-z", "m.ply", good_ply.replace(b"property float z\n", b"", 1))
    add("ply-flat", "m.ply", ply_bytes(flat, F))
    add("ply-one-point", "m.ply", ply_bytes(same, F))
    add("ply-list-length-255", "m.ply", good_ply[:-40] + b"\xff" + RNG.bytes(39))

    # ---------------------------------------------------------------- glTF (JSON)
    add("gltf-empty", "m.gltf", b"")
    add("gltf-random-bytes", "m.gltf", RNG.bytes(4096))
    add("gltf-invalid-json", "m.gltf", b'{"asset": {"version": "2.0"}, "meshes": [')
    add("gltf-json-array", "m.gltf", b"[1, 2, 3]")
    add("gltf-version-1", "m.gltf", _gltf_json(_set(["asset", "version"], "1.0")))
    add("gltf-no-meshes", "m.gltf", _gltf_json(_set(["meshes"], [])))
    add("gltf-accessor-count-2e9", "m.gltf", _gltf_json(_set(["accessors", 0, "count"],
                                                             2_000_000_000)))
    add("gltf-accessor-count-1e7", "m.gltf", _gltf_json(_set(["accessors", 1, "count"],
                                                             10_000_000)))
    add("gltf-index-past-positions", "m.gltf",
        _gltf_json(blob=V.astype("<f4").tobytes() + (F + 500).astype("<u4").tobytes()))
    add("gltf-view-offset-huge", "m.gltf", _gltf_json(_set(["bufferViews", 0, "byteOffset"],
                                                           2**40)))
    add("gltf-missing-external-buffer", "m.gltf",
        _gltf_json(_set(["buffers", 0, "uri"], "nowhere.bin")))
    add("gltf-bad-data-uri", "m.gltf", _gltf_json(_set(["buffers", 0, "uri"],
                                                       "data:application/octet-stream;base64,@@")))
    add("gltf-deeply-nested", "m.gltf", b'{"asset": ' + b"[" * 100_000 + b"]" * 100_000 + b"}")
    add("gltf-node-cycle", "m.gltf", _gltf_json(_set(["nodes"], [{"mesh": 0, "children": [0]}])))
    add("gltf-nan-matrix", "m.gltf", _gltf_json(_set(["nodes", 0, "matrix"], [float("nan")] * 16))
        .replace(b"NaN", b"NaN"))
    add("gltf-unknown-component-type", "m.gltf",
        _gltf_json(_set(["accessors", 0, "componentType"], 9999)))
    add("gltf-nan-positions", "m.gltf", _gltf_json(blob=_positions_blob(nan)))
    p = add("gltf-buffer-symlink-to-master-key", "m.gltf", None)
    (p.parent / "spare.bin").symlink_to(key)
    p.write_bytes(_gltf_json(lambda d: d["buffers"].append({"uri": "spare.bin",
                                                             "byteLength": 32})))
    p = add("gltf-image-symlink-to-dev-zero", "m.gltf", None)
    (p.parent / "img.png").symlink_to("/dev/zero")
    p.write_bytes(_gltf_json(_set(["images"], [{"uri": "img.png"}])))
    p = add("gltf-buffer-escapes-the-folder", "m.gltf", None)
    (folder / "gltf-escape-target.bin").write_bytes(gltf_document(V, F)[1])
    p.write_bytes(_gltf_json(_set(["buffers", 0, "uri"], "../gltf-escape-target.bin")))
    p = add("gltf-buffer-fifo", "m.gltf", None)
    os.mkfifo(p.parent / "b.bin")
    p.write_bytes(_gltf_json(_set(["buffers", 0, "uri"], "b.bin")))

    # ---------------------------------------------------------------- GLB
    good_glb = _glb()
    add("glb-empty", "m.glb", b"")
    add("glb-random-bytes", "m.glb", b"glTF" + RNG.bytes(4096))
    add("glb-magic-only", "m.glb", b"glTF")
    add("glb-truncated-header", "m.glb", good_glb[:15])
    add("glb-version-1", "m.glb", good_glb[:4] + struct.pack("<I", 1) + good_glb[8:])
    add("glb-length-lies", "m.glb", good_glb[:8] + struct.pack("<I", 2**31) + good_glb[12:])
    add("glb-chunk-length-lies", "m.glb", good_glb[:12] + struct.pack("<I", 2**31 - 8)
        + good_glb[16:])
    add("glb-truncated-body", "m.glb", good_glb[: len(good_glb) * 2 // 3])
    add("glb-no-json-chunk", "m.glb", struct.pack("<4sII", b"glTF", 2, 12))
    add("glb-accessor-count-2e9", "m.glb", _glb(_set(["accessors", 0, "count"], 2_000_000_000)))
    add("glb-every-count-2e9", "m.glb", _glb(lambda d: [a.__setitem__("count", 2_000_000_000)
                                                      for a in d["accessors"]]))
    add("glb-stride-zero", "m.glb", _glb(_set(["bufferViews", 0, "byteStride"], 0)))
    add("glb-index-past-positions", "m.glb",
        _glb(blob=V.astype("<f4").tobytes() + (F + 500).astype("<u4").tobytes()))
    add("glb-1e300-positions", "m.glb", _glb(blob=(np.full_like(V, 3e38)).astype("<f4").tobytes()
                                             + F.astype("<u4").tobytes()))
    add("glb-flat", "m.glb", _glb(blob=_positions_blob(flat)))

    # ---------------------------------------------------------------- GLB, meshopt-compressed
    add("glb-meshopt-garbled-positions", "m.glb", _meshopt_glb(garble=0))
    add("gltf-meshopt-garbled-indices", "m.gltf", _meshopt_gltf(garble=1))
    add("glb-meshopt-garbled-indices", "m.glb", _meshopt_glb(garble=1))
    add("glb-meshopt-truncated-stream", "m.glb", _meshopt_glb(_meshopt_set(0, byteLength=40)))
    add("glb-meshopt-count-2e9", "m.glb", _meshopt_glb(lambda d: (
        _meshopt_set(0, count=2_000_000_000)(d),
        d["bufferViews"][0].update(byteLength=16_000_000_000))))
    add("glb-meshopt-index-count-1e7", "m.glb", _meshopt_glb(lambda d: (
        _meshopt_set(1, count=30_000_000)(d), d["bufferViews"][1].update(byteLength=120_000_000),
        d["accessors"][1].update(count=30_000_000))))
    add("glb-meshopt-unknown-mode", "m.glb", _meshopt_glb(_meshopt_set(0, mode="ZSTD")))
    add("glb-meshopt-stride-7", "m.glb", _meshopt_glb(lambda d: (
        _meshopt_set(0, byteStride=7)(d),
        d["bufferViews"][0].update(byteStride=7, byteLength=7 * len(V)))))
    add("glb-meshopt-stream-offset-huge", "m.glb", _meshopt_glb(_meshopt_set(1,
                                                                         byteOffset=2**40)))
    add("glb-meshopt-fallback-2e12", "m.glb", _meshopt_glb(lambda d: (
        d["buffers"][1].update(byteLength=2 * 10**12),
        d["bufferViews"][1].update(byteOffset=2 * 10**12 - d["bufferViews"][1]["byteLength"]))))
    add("glb-meshopt-plain-view-on-placeholder", "m.glb",
        _meshopt_glb(lambda d: d["bufferViews"][1].pop("extensions")))
    add("glb-meshopt-filter-on-indices", "m.glb", _meshopt_glb(_meshopt_set(1,
                                                                        filter="EXPONENTIAL")))
    add("glb-meshopt-both-extensions", "m.glb", _meshopt_glb(lambda d: d["bufferViews"][0][
        "extensions"].update({"KHR_meshopt_compression": d["bufferViews"][0]["extensions"][
            MESHOPT]})))

    # ---------------------------------------------------------------- special files and names
    p = add("special-fifo", "m.ply", None)
    os.mkfifo(p)
    p = add("special-dev-zero-symlink", "m.obj", None)
    p.symlink_to("/dev/zero")
    p = add("special-dev-null-symlink", "m.glb", None)
    p.symlink_to("/dev/null")
    p = add("special-directory", "m.ply", None)
    p.mkdir()
    add("special-non-utf8-name", os.fsdecode(b"bad\xff\xfe.ply"), RNG.bytes(512))
    add("special-newline-name", "a\nmeshmark: spoofed.obj", obj_text(flat, F).encode())
    add("special-bidi-name", "m\u202egpl.obj", obj_text(flat, F).encode())
    return cases
