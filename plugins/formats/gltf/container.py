"""The glTF container: JSON or GLB chunks, buffers (GLB BIN chunk, data URI, external file), and
the extensions whose presence decides whether a file can be rewritten safely."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from urllib.parse import unquote

from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.safety import read_regular, side_file_source

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
DRACO = "KHR_draco_mesh_compression"
QUANTIZATION = "KHR_mesh_quantization"
MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")

# Required extensions that do not touch geometry storage, so positions can be rewritten safely.
HARMLESS_REQUIRED = {
    DRACO,
    QUANTIZATION,
    *MESHOPT,
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "KHR_lights_punctual",
}


def parse_json(data: bytes) -> dict:
    """The glTF JSON object (a UTF-8 BOM is accepted); :class:`CorruptFileError` otherwise."""
    try:
        gltf = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CorruptFileError(f"invalid glTF JSON: {err}") from None
    if not isinstance(gltf, dict):
        raise CorruptFileError("glTF JSON is not an object")
    return gltf


def parse_glb(data: bytes) -> tuple[dict, bytes | None]:
    """Split a GLB into its JSON dictionary and BIN chunk (None if absent)."""
    if len(data) < 20:
        raise CorruptFileError("GLB is truncated (shorter than its header)")
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise UnsupportedFormatError(f"GLB container version {version}; only 2 is supported")
    if length > len(data):
        raise CorruptFileError(f"GLB is truncated: {len(data)} of {length} bytes")
    gltf, bin_chunk, pos = None, None, 12
    while pos + 8 <= length:
        chunk_len, chunk_type = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + chunk_len]
        if len(chunk) != chunk_len:
            raise CorruptFileError("GLB chunk is truncated")
        if chunk_type == CHUNK_JSON and gltf is None:
            gltf = parse_json(chunk)
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = chunk
        pos += 8 + chunk_len
    if gltf is None:
        raise CorruptFileError("GLB has no JSON chunk")
    return gltf, bin_chunk


def glb_bytes(gltf: dict, buffers: list[bytearray], bin_is_placeholder: bool = False) -> bytes:
    """A GLB container: JSON chunk padded with spaces, BIN chunk (buffer 0) padded with zeros.

    ``bin_is_placeholder``: buffer 0 has no data (a meshopt fallback): no BIN chunk.
    """
    has_bin = bool(gltf.get("buffers")) and "uri" not in gltf["buffers"][0]
    has_bin = has_bin and not bin_is_placeholder
    if has_bin:
        gltf["buffers"][0]["byteLength"] = len(buffers[0])
    text = json.dumps(gltf, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks: list[bytes | bytearray] = [struct.pack("<II", len(text), CHUNK_JSON), text]
    if has_bin:
        padding = -len(buffers[0]) % 4
        chunks += [struct.pack("<II", len(buffers[0]) + padding, CHUNK_BIN), buffers[0]]
        chunks.append(b"\0" * padding)
    size = 12 + sum(len(c) for c in chunks)
    return b"".join([struct.pack("<4sII", GLB_MAGIC, 2, size), *chunks])


def check_version_and_extensions(gltf: dict) -> None:
    """Refuse glTF 1.x and required extensions we cannot keep intact."""
    version = str(gltf.get("asset", {}).get("version", ""))
    if not version.startswith("2."):
        raise UnsupportedFormatError(f"glTF version {version or '(missing)'}; only 2.x supported")
    for name in sorted(gltf.get("extensionsRequired", [])):
        if name not in HARMLESS_REQUIRED and not name.startswith("KHR_materials_"):
            raise UnsupportedFormatError(f"required extension {name} is not supported")


def placeholder_buffers(gltf: dict, bin_chunk: bytes | None) -> set[int]:
    """Buffers with no data: no uri, and not the GLB BIN chunk (meshopt fallback buffers)."""
    return {
        i
        for i, buf in enumerate(gltf.get("buffers", []))
        if isinstance(buf, dict)
        and buf.get("uri") is None
        and not (i == 0 and bin_chunk is not None)
    }


def load_buffers(
    gltf: dict, bin_chunk: bytes | None, folder: Path, placeholders: bool = False
) -> list[bytes]:
    """Every buffer's bytes, each at least its declared ``byteLength`` long.

    With ``placeholders`` (meshopt compression in use), a buffer without data is empty bytes
    instead of an error; the decoder checks that only compressed views refer to it.
    """
    buffers = []
    for i, buf in enumerate(gltf.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if i != 0 or bin_chunk is None:
                if placeholders:
                    buffers.append(b"")
                    continue
                raise CorruptFileError(f"buffer {i} has no uri and there is no GLB BIN chunk")
            data = bin_chunk
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=True)
            except (IndexError, ValueError):
                raise CorruptFileError(f"buffer {i} has a malformed data URI") from None
        else:
            file = side_file_source(folder, unquote(uri))
            if file is None:
                raise CorruptFileError(f"external buffer {uri!r} not found")
            data = read_regular(file, "side file")
        if len(data) < int(buf.get("byteLength", 0)):
            raise CorruptFileError(
                f"buffer {i} is truncated: {len(data)} of {buf.get('byteLength')} bytes"
            )
        buffers.append(bytes(data))
    return buffers
