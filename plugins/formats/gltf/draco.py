"""KHR_draco_mesh_compression: decode a primitive with DracoPy, re-encode it with new positions.

Non-position attributes are re-encoded losslessly (float32 or integers, no quantisation) as
Draco generic attributes under their original unique ids, so decoders that look attributes up by
id (as glTF loaders do) get exactly the input's values; the POSITION id is whatever DracoPy
assigns and the extension's ``attributes`` map is updated to it. Positions keep the input's
quantisation (:func:`position_bits`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import DracoPy
import numpy as np

from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.gltf.accessors import buffer_view_bytes, set_min_max
from meshmark.plugins.formats.gltf.container import DRACO, MESHOPT


@dataclass
class DracoSource:
    """A Draco-compressed primitive: decoded once, re-encoded on write."""

    extension: dict
    mesh: Any  # DracoPy.DracoMesh
    position_bits: int


def decode(gltf: dict, buffers: list[bytes], extension: dict, where: str) -> DracoSource:
    """Decode the bufferView an extension points to (meshes only, not point clouds)."""
    data = buffer_view_bytes(gltf, buffers, extension["bufferView"])
    try:
        mesh = DracoPy.decode(data)
    except Exception as err:
        raise CorruptFileError(f"{where}: cannot decode Draco data ({err})") from None
    if not hasattr(mesh, "faces"):
        raise UnsupportedFormatError(f"{where}: Draco point clouds are not supported")
    position = attribute(mesh, extension["attributes"]["POSITION"], where)
    return DracoSource(extension, mesh, position_bits(mesh, position))


def attribute(mesh: Any, unique_id: int, where: str) -> np.ndarray:
    """The decoded values of the attribute with Draco id ``unique_id``."""
    found = mesh.get_attribute_by_unique_id(unique_id)
    if found is None or found["data"] is None:
        raise CorruptFileError(f"{where}: Draco data lacks attribute id {unique_id}")
    return found["data"]


def position_bits(mesh: Any, positions: np.ndarray, minimum: int = 11) -> int:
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


def write_positions(
    gltf: dict, buffers: list[bytearray], accessor: int, source: DracoSource, local: np.ndarray
) -> None:
    """Re-encode ``source`` with new local positions and splice it into its bufferView."""
    view_index = source.extension["bufferView"]
    prim_ext = _extensions(gltf, view_index)[0]
    ids = {name: uid for name, uid in prim_ext["attributes"].items() if name != "POSITION"}
    generic = {uid: attribute(source.mesh, uid, "draco") for uid in ids.values()}
    faces = np.asarray(source.mesh.faces, dtype=np.uint32)
    encoded = DracoPy.encode(
        local.astype(np.float32),
        faces,
        quantization_bits=source.position_bits,
        preserve_order=True,
        generic_attributes=generic or None,
    )
    check = DracoPy.decode(encoded)
    _verify(check, faces, generic)
    position_attr = next(a for a in check.attributes if a["attribute_type"] == 0)
    for ext in _extensions(gltf, view_index):
        ext["attributes"]["POSITION"] = int(position_attr["unique_id"])
    _replace_buffer_view(gltf, buffers, view_index, encoded)
    stored = np.asarray(position_attr["data"], dtype=np.float32)
    set_min_max(gltf["accessors"][accessor], stored)


def _verify(check: Any, faces: np.ndarray, generic: dict) -> None:
    """Refuse to write unless faces and non-position attributes decode back exactly."""
    if not np.array_equal(np.asarray(check.faces, dtype=np.uint32), faces):
        raise UnsupportedFormatError("Draco re-encoding changed the triangle order")
    for uid, values in generic.items():
        got = check.get_attribute_by_unique_id(uid)
        if got is None or not np.array_equal(got["data"], values):
            raise UnsupportedFormatError(f"Draco re-encoding changed attribute {uid}")


def _extensions(gltf: dict, view_index: int) -> list[dict]:
    """Every primitive's Draco extension that points to bufferView ``view_index``."""
    return [
        p["extensions"][DRACO]
        for m in gltf.get("meshes", [])
        for p in m.get("primitives", [])
        if p.get("extensions", {}).get(DRACO, {}).get("bufferView") == view_index
    ]


def _replace_buffer_view(gltf: dict, buffers: list[bytearray], view_index: int, data: bytes):
    """Splice new bytes into a bufferView, shifting later views (and meshopt streams) of the
    same buffer.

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
        for name in MESHOPT:  # meshopt streams stored in this buffer after the Draco data
            ext = other.get("extensions", {}).get(name)
            here = ext is not None and ext.get("buffer") == buffer_index
            if here and int(ext.get("byteOffset", 0)) >= old_end:
                ext["byteOffset"] = int(ext.get("byteOffset", 0)) + shift
    gltf["buffers"][buffer_index]["byteLength"] = len(buffers[buffer_index])
