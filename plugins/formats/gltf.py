"""glTF 2.0 (``.gltf`` with external or data-URI buffers, and ``.glb``).

Only POSITION data changes, with its accessor ``min``/``max``. The JSON is edited as the plain
dictionary it was parsed into, not round-tripped through pygltflib's dataclasses, because that
round trip adds default fields (``byteOffset: 0``, ``normalized: false``) and would change more
than positions; pygltflib supplies the component-type constants.

Rules
-----
- ``positions`` are world space: each mesh is placed by the node matrix (``matrix`` or TRS,
  parents applied) of its **first instance** in scene order; a mesh used by several nodes is
  marked once, in the frame of that first node. Meshes no node uses are left alone.
- Skins are ignored (the node transform is used); morph targets stay byte-for-byte.
- Quantised positions (KHR_mesh_quantization: BYTE/SHORT, normalised or not) are read through the
  node's dequantisation transform and written back in their component type, rounded and clamped.
- Points and lines primitives are not part of ``positions``/``faces`` and stay byte-for-byte;
  strips and fans are triangulated for ``faces`` only.
- Draco (KHR_draco_mesh_compression) primitives are decoded with DracoPy and re-encoded with
  the input's position quantisation (see :func:`_draco_position_bits`); see :class:`_DracoSource`.
- Sparse POSITION accessors, meshopt compression and unknown required extensions raise
  :class:`UnsupportedFormatError` naming the feature.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import DracoPy
import numpy as np
import pygltflib

from meshmark.plugins.formats.base import (
    atomic_write_bytes,
    check_new_positions,
    copy_sidecar,
)
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
DRACO = "KHR_draco_mesh_compression"
QUANTIZATION = "KHR_mesh_quantization"

COMPONENT_DTYPES = {
    pygltflib.BYTE: np.dtype("<i1"),
    pygltflib.UNSIGNED_BYTE: np.dtype("<u1"),
    pygltflib.SHORT: np.dtype("<i2"),
    pygltflib.UNSIGNED_SHORT: np.dtype("<u2"),
    pygltflib.UNSIGNED_INT: np.dtype("<u4"),
    pygltflib.FLOAT: np.dtype("<f4"),
}
TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
TRIANGLE_MODES = {pygltflib.TRIANGLES, pygltflib.TRIANGLE_STRIP, pygltflib.TRIANGLE_FAN}

# Required extensions that do not touch geometry storage, so positions can be rewritten safely.
_HARMLESS_REQUIRED = {
    DRACO,
    QUANTIZATION,
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "KHR_lights_punctual",
}
# Used even optionally, these keep a second copy of positions that we could not update.
_REFUSED_EVEN_IF_OPTIONAL = {"EXT_meshopt_compression", "KHR_meshopt_compression"}


@dataclass
class _DracoSource:
    """A Draco-compressed primitive: decoded once, re-encoded on write.

    Non-position attributes are re-encoded losslessly (float32 or integers, no quantisation) as
    Draco generic attributes under their original unique ids, so decoders that look attributes
    up by id (as glTF loaders do) get exactly the input's values; the POSITION id is whatever
    DracoPy assigns and the extension's ``attributes`` map is updated to it.
    """

    extension: dict
    mesh: Any  # DracoPy.DracoMesh
    position_bits: int


@dataclass
class _Block:
    """The vertices of one POSITION accessor, placed by its first node instance."""

    accessor: int
    world: np.ndarray  # (4, 4) float64 node-to-world matrix
    local: np.ndarray  # (k, 3) float64 positions as decoded (dequantised per `normalized`)
    offset: int  # first row of this block in the document's `positions`
    draco: _DracoSource | None = None


@dataclass
class GltfDocument:
    """A loaded glTF or GLB file (see :class:`~meshmark.plugins.formats.base.MeshDocument`)."""

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    gltf: dict
    buffers: list[bytes]
    is_glb: bool
    blocks: list[_Block] = field(default_factory=list)
    format_name: str = "gltf"

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write a copy whose only differences are POSITION data and its accessor min/max.

        Parameters
        ----------
        out_path : Path
            Destination (``.glb`` or ``.gltf``, matching the input's container); atomic.
            External buffers are written, and external images copied, beside it.
        new_positions : (n, 3) float64
            New world-space positions, in the order of ``positions``.
        """
        out_path = Path(out_path)
        P = check_new_positions(new_positions, len(self.positions))
        gltf = json.loads(json.dumps(self.gltf))  # deep copy of plain JSON
        buffers = [bytearray(b) for b in self.buffers]
        for block in self.blocks:
            world_new = P[block.offset : block.offset + len(block.local)]
            local_new = _to_local(block, world_new, self._world(block))
            if block.draco is None:
                _write_plain_positions(gltf, buffers, block, local_new)
            else:
                _write_draco_positions(gltf, buffers, block, local_new)
        if self.is_glb:
            atomic_write_bytes(out_path, _glb_bytes(gltf, buffers))
        else:
            self._write_gltf(out_path, gltf, buffers)

    def _world(self, block: _Block) -> np.ndarray:
        return self.positions[block.offset : block.offset + len(block.local)]

    def _write_gltf(self, out_path: Path, gltf: dict, buffers: list[bytearray]) -> None:
        src_dir, out_dir = self.path.parent, out_path.parent
        for i, buf in enumerate(gltf.get("buffers", [])):
            uri = buf.get("uri")
            if uri is None:
                raise UnsupportedFormatError(f"buffer {i} has no uri in a .gltf file")
            if uri.startswith("data:"):
                head = uri.split(",", 1)[0]
                buf["uri"] = head + "," + base64.b64encode(bytes(buffers[i])).decode("ascii")
                continue
            target = out_dir / unquote(uri)
            if bytes(buffers[i]) == self.buffers[i]:
                copy_sidecar(src_dir / unquote(uri), target)
                continue
            if target.resolve() == (src_dir / unquote(uri)).resolve():
                # never overwrite the input's own buffer: give this copy a name of its own
                new_name = f"{out_path.stem}_{Path(unquote(uri)).name}"
                uri = str(Path(unquote(uri)).with_name(new_name).as_posix())
                buf["uri"] = uri
                target = out_dir / uri
            atomic_write_bytes(target, bytes(buffers[i]))
        for image in gltf.get("images", []):
            uri = image.get("uri")
            if uri and not uri.startswith("data:"):
                copy_sidecar(src_dir / unquote(uri), out_dir / unquote(uri))
        indent = 2 if b"\n" in self._source_json_sample() else None
        text = json.dumps(gltf, indent=indent, ensure_ascii=False)
        atomic_write_bytes(out_path, text.encode("utf-8"))

    def _source_json_sample(self) -> bytes:
        with open(self.path, "rb") as handle:
            return handle.read(4096)


class GltfFormat:
    """glTF 2.0 reader (``.gltf``, ``.glb``)."""

    name = "gltf"
    suffixes = (".gltf", ".glb")

    def read(self, path: Path) -> GltfDocument:
        """Parse ``path`` and decode every triangle primitive's positions into world space."""
        path = Path(path)
        data = path.read_bytes()
        is_glb = data[:4] == GLB_MAGIC
        if is_glb:
            gltf, bin_chunk = _parse_glb(data)
        else:
            gltf, bin_chunk = _parse_json(data), None
        _check_version_and_extensions(gltf)
        buffers = _load_buffers(gltf, bin_chunk, path.parent)
        blocks, faces = _collect_geometry(gltf, buffers)
        if not blocks:
            raise CorruptFileError("no triangle mesh with POSITION data in any scene node")
        positions = np.vstack([_apply(b.world, b.local) for b in blocks])
        return GltfDocument(path, positions, faces, gltf, buffers, is_glb, blocks)


# --- container -----------------------------------------------------------------------------


def _parse_json(data: bytes) -> dict:
    try:
        gltf = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CorruptFileError(f"invalid glTF JSON: {err}") from None
    if not isinstance(gltf, dict):
        raise CorruptFileError("glTF JSON is not an object")
    return gltf


def _parse_glb(data: bytes) -> tuple[dict, bytes | None]:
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
            gltf = _parse_json(chunk)
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = chunk
        pos += 8 + chunk_len
    if gltf is None:
        raise CorruptFileError("GLB has no JSON chunk")
    return gltf, bin_chunk


def _glb_bytes(gltf: dict, buffers: list[bytearray]) -> bytes:
    """A GLB container: JSON chunk padded with spaces, BIN chunk (buffer 0) padded with zeros."""
    has_bin = bool(gltf.get("buffers")) and "uri" not in gltf["buffers"][0]
    if has_bin:
        gltf["buffers"][0]["byteLength"] = len(buffers[0])
    text = json.dumps(gltf, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), CHUNK_JSON) + text
    if has_bin:
        binary = bytes(buffers[0]) + b"\0" * (-len(buffers[0]) % 4)
        chunks += struct.pack("<II", len(binary), CHUNK_BIN) + binary
    return struct.pack("<4sII", GLB_MAGIC, 2, 12 + len(chunks)) + chunks


def _check_version_and_extensions(gltf: dict) -> None:
    version = str(gltf.get("asset", {}).get("version", ""))
    if not version.startswith("2."):
        raise UnsupportedFormatError(f"glTF version {version or '(missing)'}; only 2.x supported")
    used = set(gltf.get("extensionsUsed", []))
    for name in sorted(used & _REFUSED_EVEN_IF_OPTIONAL):
        raise UnsupportedFormatError(f"extension {name} (compressed buffers) is not supported")
    for name in sorted(gltf.get("extensionsRequired", [])):
        if name not in _HARMLESS_REQUIRED and not name.startswith("KHR_materials_"):
            raise UnsupportedFormatError(f"required extension {name} is not supported")


def _load_buffers(gltf: dict, bin_chunk: bytes | None, folder: Path) -> list[bytes]:
    buffers = []
    for i, buf in enumerate(gltf.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if i != 0 or bin_chunk is None:
                raise CorruptFileError(f"buffer {i} has no uri and there is no GLB BIN chunk")
            data = bin_chunk
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=True)
            except (IndexError, ValueError):
                raise CorruptFileError(f"buffer {i} has a malformed data URI") from None
        else:
            file = folder / unquote(uri)
            if not file.is_file():
                raise CorruptFileError(f"external buffer {uri!r} not found")
            data = file.read_bytes()
        if len(data) < int(buf.get("byteLength", 0)):
            raise CorruptFileError(
                f"buffer {i} is truncated: {len(data)} of {buf.get('byteLength')} bytes"
            )
        buffers.append(bytes(data))
    return buffers


# --- scene graph ---------------------------------------------------------------------------


def _node_matrix(node: dict) -> np.ndarray:
    """(4, 4) local matrix of a node: ``matrix`` (column-major) or T * R * S."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    M = np.eye(4)
    M[:3, :3] = R * np.array(node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64)[None, :]
    M[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return M


def _mesh_instances(gltf: dict) -> list[tuple[int, np.ndarray]]:
    """(mesh index, world matrix) of the first node instancing each mesh, in scene order."""
    nodes = gltf.get("nodes", [])
    scenes = gltf.get("scenes", [])
    if scenes:
        roots = scenes[gltf.get("scene", 0)].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    seen: dict[int, np.ndarray] = {}
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    visited = 0
    while stack:
        index, parent = stack.pop()
        visited += 1
        if visited > 10 * len(nodes) + 10:
            raise CorruptFileError("the node hierarchy has a cycle")
        node = nodes[index]
        world = parent @ _node_matrix(node)
        if "mesh" in node and node["mesh"] not in seen:
            seen[node["mesh"]] = world
        stack.extend((c, world) for c in reversed(node.get("children", [])))
    return list(seen.items())


def _apply(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ M[:3, :3].T + M[:3, 3]


def _to_local(block: _Block, world_new: np.ndarray, world_old: np.ndarray) -> np.ndarray:
    """Map the world displacement back through the inverse linear part of the node matrix.

    Adding the mapped displacement to the decoded local positions (rather than inverting the
    new world positions) leaves unmoved vertices bit-identical.
    """
    delta = world_new - world_old
    moved = np.any(delta != 0, axis=1)
    local = block.local.copy()
    inverse = np.linalg.inv(block.world[:3, :3])
    local[moved] += delta[moved] @ inverse.T
    return local


# --- geometry ------------------------------------------------------------------------------


def _collect_geometry(gltf: dict, buffers: list[bytes]) -> tuple[list[_Block], np.ndarray]:
    meshes = gltf.get("meshes", [])
    blocks: dict[Any, _Block] = {}
    faces = []
    offset = 0
    for mesh_index, world in _mesh_instances(gltf):
        if abs(np.linalg.det(world[:3, :3])) < 1e-300:
            raise UnsupportedFormatError(f"mesh {mesh_index} is placed by a singular transform")
        for prim_index, prim in enumerate(meshes[mesh_index].get("primitives", [])):
            mode = prim.get("mode", pygltflib.TRIANGLES)
            if mode not in TRIANGLE_MODES or "POSITION" not in prim.get("attributes", {}):
                continue  # points and lines carry no surface: kept as they are
            where = f"mesh {mesh_index} primitive {prim_index}"
            draco = prim.get("extensions", {}).get(DRACO)
            key = ("draco", draco["bufferView"]) if draco else prim["attributes"]["POSITION"]
            if key not in blocks:
                block = _read_block(gltf, buffers, prim, draco, world, offset, where)
                blocks[key] = block
                offset += len(block.local)
            block = blocks[key]
            tri = _primitive_triangles(gltf, buffers, prim, block, mode, where)
            faces.append(tri + block.offset)
    F = np.vstack(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    return list(blocks.values()), F.astype(np.int64)


def _read_block(gltf, buffers, prim, draco, world, offset, where) -> _Block:
    accessor_index = prim["attributes"]["POSITION"]
    accessor = gltf["accessors"][accessor_index]
    if draco is not None:
        source = _decode_draco(gltf, buffers, draco, where)
        local = _draco_attribute(source.mesh, draco["attributes"]["POSITION"], where)
        return _Block(accessor_index, world, local.astype(np.float64), offset, source)
    if "sparse" in accessor:
        raise UnsupportedFormatError(f"{where}: sparse POSITION accessors are not supported")
    if accessor.get("type") != "VEC3":
        raise CorruptFileError(f"{where}: POSITION accessor is not VEC3")
    raw = read_accessor(gltf, buffers, accessor_index)
    return _Block(accessor_index, world, _dequantize(raw, accessor), offset)


def read_accessor(gltf: dict, buffers: list[bytes], index: int) -> np.ndarray:
    """Raw (count, components) values of a non-sparse accessor, in its component dtype.

    Honours ``byteStride`` (interleaved views). Raises :class:`CorruptFileError` if the data
    lies outside its buffer.
    """
    accessor = gltf["accessors"][index]
    dtype = COMPONENT_DTYPES.get(accessor.get("componentType"))
    ncomp = TYPE_COMPONENTS.get(accessor.get("type"))
    if dtype is None or ncomp is None:
        raise UnsupportedFormatError(
            f"accessor {index}: {accessor.get('type')} of component {accessor.get('componentType')}"
        )
    if "bufferView" not in accessor:
        raise UnsupportedFormatError(f"accessor {index} has no bufferView (implicit zeros)")
    start, stride, data = _accessor_layout(gltf, buffers, accessor, dtype.itemsize * ncomp)
    count = int(accessor["count"])
    rows = start + np.arange(count, dtype=np.int64)[:, None] * stride
    idx = rows + np.arange(dtype.itemsize * ncomp, dtype=np.int64)[None, :]
    if count and idx[-1, -1] >= len(data):
        raise CorruptFileError(f"accessor {index} reads past the end of its buffer")
    raw = np.frombuffer(data, dtype=np.uint8)[idx]
    return raw.view(dtype).reshape(count, ncomp)


def _accessor_layout(gltf, buffers, accessor, element_size) -> tuple[int, int, bytes]:
    view = gltf["bufferViews"][accessor["bufferView"]]
    start = int(view.get("byteOffset", 0)) + int(accessor.get("byteOffset", 0))
    stride = int(view.get("byteStride", element_size))
    return start, stride, buffers[view["buffer"]]


def _normalization(dtype: np.dtype) -> float:
    return float(np.iinfo(dtype).max)


def _dequantize(raw: np.ndarray, accessor: dict) -> np.ndarray:
    """Float positions: normalised integers per the glTF formula, plain integers as is."""
    values = raw.astype(np.float64)
    if accessor.get("normalized") and raw.dtype.kind in "iu":
        values /= _normalization(raw.dtype)
        if raw.dtype.kind == "i":
            values = np.maximum(values, -1.0)
    return values


def _quantize(values: np.ndarray, dtype: np.dtype, normalized: bool) -> np.ndarray:
    """Inverse of :func:`_dequantize`: rounded and clamped to the component type's range."""
    if dtype.kind == "f":
        return values.astype(dtype)
    scaled = values * _normalization(dtype) if normalized else values
    info = np.iinfo(dtype)
    return np.clip(np.rint(scaled), info.min, info.max).astype(dtype)


def _primitive_triangles(gltf, buffers, prim, block: _Block, mode: int, where: str) -> np.ndarray:
    """(t, 3) int64 triangles of one primitive, indexing its block (strips and fans expanded)."""
    if block.draco is not None:
        return np.asarray(block.draco.mesh.faces, dtype=np.int64).reshape(-1, 3)
    if "indices" in prim:
        indices = read_accessor(gltf, buffers, prim["indices"]).ravel().astype(np.int64)
    else:
        indices = np.arange(len(block.local), dtype=np.int64)
    if len(indices) and indices.max() >= len(block.local):
        raise CorruptFileError(f"{where}: an index exceeds the POSITION count")
    return _triangles(indices, mode)


def _triangles(indices: np.ndarray, mode: int) -> np.ndarray:
    n = len(indices)
    if mode == pygltflib.TRIANGLES:
        return indices[: n - n % 3].reshape(-1, 3)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(n - 2)
    if mode == pygltflib.TRIANGLE_STRIP:
        even = k % 2 == 0  # odd strip triangles swap their first two corners to keep winding
        a = np.where(even, indices[k], indices[k + 1])
        b = np.where(even, indices[k + 1], indices[k])
        return np.column_stack([a, b, indices[k + 2]])
    return np.column_stack([np.full(n - 2, indices[0]), indices[k + 1], indices[k + 2]])


def _write_plain_positions(gltf, buffers, block: _Block, local_new: np.ndarray) -> None:
    accessor = gltf["accessors"][block.accessor]
    dtype = COMPONENT_DTYPES[accessor["componentType"]]
    moved = np.flatnonzero(np.any(local_new != block.local, axis=1))
    stored = read_accessor(gltf, buffers, block.accessor).copy()
    stored[moved] = _quantize(local_new[moved], dtype, bool(accessor.get("normalized")))
    view = gltf["bufferViews"][accessor["bufferView"]]
    start, stride, _ = _accessor_layout(gltf, buffers, accessor, dtype.itemsize * 3)
    target = buffers[view["buffer"]]
    row_bytes = stored.tobytes()
    size = dtype.itemsize * 3
    for i in moved:
        at = start + int(i) * stride
        target[at : at + size] = row_bytes[int(i) * size : (int(i) + 1) * size]
    _set_min_max(accessor, stored)


def _set_min_max(accessor: dict, stored: np.ndarray) -> None:
    """Bounds in the accessor's own component values, as the glTF spec asks."""
    if stored.dtype.kind == "f":
        lo = [float(v) for v in stored.min(axis=0)]
        hi = [float(v) for v in stored.max(axis=0)]
    else:
        lo = [int(v) for v in stored.min(axis=0)]
        hi = [int(v) for v in stored.max(axis=0)]
    accessor["min"], accessor["max"] = lo, hi


# --- Draco ---------------------------------------------------------------------------------


def _buffer_view_bytes(gltf, buffers, view_index: int) -> bytes:
    view = gltf["bufferViews"][view_index]
    start = int(view.get("byteOffset", 0))
    data = buffers[view["buffer"]][start : start + int(view["byteLength"])]
    if len(data) != int(view["byteLength"]):
        raise CorruptFileError(f"bufferView {view_index} runs past the end of its buffer")
    return bytes(data)


def _decode_draco(gltf, buffers, extension: dict, where: str) -> _DracoSource:
    data = _buffer_view_bytes(gltf, buffers, extension["bufferView"])
    try:
        mesh = DracoPy.decode(data)
    except Exception as err:
        raise CorruptFileError(f"{where}: cannot decode Draco data ({err})") from None
    if not hasattr(mesh, "faces"):
        raise UnsupportedFormatError(f"{where}: Draco point clouds are not supported")
    position = _draco_attribute(mesh, extension["attributes"]["POSITION"], where)
    return _DracoSource(extension, mesh, _draco_position_bits(mesh, position))


def _draco_attribute(mesh, unique_id: int, where: str) -> np.ndarray:
    attribute = mesh.get_attribute_by_unique_id(unique_id)
    if attribute is None or attribute["data"] is None:
        raise CorruptFileError(f"{where}: Draco data lacks attribute id {unique_id}")
    return attribute["data"]


def _draco_position_bits(mesh, positions: np.ndarray, minimum: int = 11) -> int:
    """Quantisation bits of the input's Draco positions.

    DracoPy reports them only for some streams; otherwise they are inferred as the fewest bits
    whose grid (origin at the minimum, step = largest extent / (2**bits - 1), as the Draco
    encoder builds it) holds every decoded position. Inference cannot tell bits apart when a
    model has very few distinct coordinates (a cube), so at least ``minimum`` (Draco's default)
    is used.
    """
    options = getattr(mesh, "encoding_options", None)
    if options is not None and getattr(options, "quantization_bits", None):
        return int(options.quantization_bits)
    P = np.asarray(positions, dtype=np.float64)
    origin = P.min(axis=0)
    extent = float((P.max(axis=0) - origin).max())
    if extent <= 0:
        return minimum
    float32_error = float(np.abs(P).max()) * 2.0**-23
    for bits in range(1, 31):
        step = extent / (2**bits - 1)
        k = (P - origin) / step
        if np.abs(k - np.rint(k)).max() <= 1e-3 + float32_error / step:
            return max(bits, minimum)
    return 30


def _write_draco_positions(gltf, buffers, block: _Block, local_new: np.ndarray) -> None:
    source = block.draco
    assert source is not None
    prim_ext = _find_draco_extension(gltf, source.extension["bufferView"])
    ids = {name: uid for name, uid in prim_ext["attributes"].items() if name != "POSITION"}
    generic = {uid: _draco_attribute(source.mesh, uid, "draco") for uid in ids.values()}
    faces = np.asarray(source.mesh.faces, dtype=np.uint32)
    points = local_new.astype(np.float32)
    encoded = DracoPy.encode(
        points,
        faces,
        quantization_bits=source.position_bits,
        preserve_order=True,
        generic_attributes=generic or None,
    )
    check = DracoPy.decode(encoded)
    _verify_draco(check, faces, generic)
    position_attr = next(a for a in check.attributes if a["attribute_type"] == 0)
    for ext in _all_draco_extensions(gltf, source.extension["bufferView"]):
        ext["attributes"]["POSITION"] = int(position_attr["unique_id"])
    _replace_buffer_view(gltf, buffers, source.extension["bufferView"], encoded)
    stored = np.asarray(position_attr["data"], dtype=np.float32)
    _set_min_max(gltf["accessors"][block.accessor], stored)


def _verify_draco(check, faces: np.ndarray, generic: dict) -> None:
    """Refuse to write unless faces and non-position attributes decode back exactly."""
    if not np.array_equal(np.asarray(check.faces, dtype=np.uint32), faces):
        raise UnsupportedFormatError("Draco re-encoding changed the triangle order")
    for uid, values in generic.items():
        got = check.get_attribute_by_unique_id(uid)
        if got is None or not np.array_equal(got["data"], values):
            raise UnsupportedFormatError(f"Draco re-encoding changed attribute {uid}")


def _all_draco_extensions(gltf: dict, view_index: int) -> list[dict]:
    return [
        p["extensions"][DRACO]
        for m in gltf.get("meshes", [])
        for p in m.get("primitives", [])
        if p.get("extensions", {}).get(DRACO, {}).get("bufferView") == view_index
    ]


def _find_draco_extension(gltf: dict, view_index: int) -> dict:
    return _all_draco_extensions(gltf, view_index)[0]


def _replace_buffer_view(gltf, buffers, view_index: int, data: bytes) -> None:
    """Splice new bytes into a bufferView, shifting later views of the same buffer.

    Shifts are kept multiples of 8 so every later view keeps its alignment.
    """
    view = gltf["bufferViews"][view_index]
    buffer_index = view["buffer"]
    start = int(view.get("byteOffset", 0))
    old_end = start + int(view["byteLength"])
    padded = bytes(data) + b"\0" * (-(len(data) - int(view["byteLength"])) % 8)
    shift = len(padded) - int(view["byteLength"])
    buf = buffers[buffer_index]
    buffers[buffer_index] = bytearray(buf[:start] + padded + buf[old_end:])
    view["byteLength"] = len(data)
    for i, other in enumerate(gltf["bufferViews"]):
        later = int(other.get("byteOffset", 0)) >= old_end
        if i != view_index and other["buffer"] == buffer_index and later:
            other["byteOffset"] = int(other.get("byteOffset", 0)) + shift
    gltf["buffers"][buffer_index]["byteLength"] = len(buffers[buffer_index])
