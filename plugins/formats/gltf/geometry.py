"""The triangle geometry of a glTF scene: one block of positions per POSITION accessor (or Draco
stream), placed by its first node instance, and the triangles of every primitive using it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pygltflib

from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.gltf import draco
from meshmark.plugins.formats.gltf.accessors import (
    TRIANGLE_MODES,
    dequantize,
    read_accessor,
    triangles,
)
from meshmark.plugins.formats.gltf.container import DRACO
from meshmark.plugins.formats.gltf.scene import mesh_instances


@dataclass
class Block:
    """The vertices of one POSITION accessor, placed by its first node instance."""

    accessor: int
    world: np.ndarray  # (4, 4) float64 node-to-world matrix
    local: np.ndarray  # (k, 3) float64 positions as decoded (dequantised per `normalized`)
    offset: int  # first row of this block in the document's `positions`
    draco: draco.DracoSource | None = None


def collect_geometry(gltf: dict, buffers: list[bytes]) -> tuple[list[Block], np.ndarray]:
    """Blocks in scene order and all (m, 3) int64 triangles indexing their concatenation."""
    meshes = gltf.get("meshes", [])
    blocks: dict[Any, Block] = {}
    faces = []
    offset = 0
    for mesh_index, world in mesh_instances(gltf):
        if abs(np.linalg.det(world[:3, :3])) < 1e-300:
            raise UnsupportedFormatError(f"mesh {mesh_index} is placed by a singular transform")
        for prim_index, prim in enumerate(meshes[mesh_index].get("primitives", [])):
            mode = prim.get("mode", pygltflib.TRIANGLES)
            if mode not in TRIANGLE_MODES or "POSITION" not in prim.get("attributes", {}):
                continue  # points and lines carry no surface: kept as they are
            where = f"mesh {mesh_index} primitive {prim_index}"
            extension = prim.get("extensions", {}).get(DRACO)
            position = prim["attributes"]["POSITION"]
            key = ("draco", extension["bufferView"]) if extension else position
            if key not in blocks:
                block = _read_block(gltf, buffers, prim, extension, world, offset, where)
                blocks[key] = block
                offset += len(block.local)
            block = blocks[key]
            tri = _primitive_triangles(gltf, buffers, prim, block, mode, where)
            faces.append(tri + block.offset)
    F = np.vstack(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    return list(blocks.values()), F.astype(np.int64)


def _read_block(
    gltf: dict,
    buffers: list[bytes],
    prim: dict,
    extension: dict | None,
    world: np.ndarray,
    offset: int,
    where: str,
) -> Block:
    accessor_index = prim["attributes"]["POSITION"]
    accessor = gltf["accessors"][accessor_index]
    if extension is not None:
        source = draco.decode(gltf, buffers, extension, where)
        local = draco.attribute(source.mesh, extension["attributes"]["POSITION"], where)
        return Block(accessor_index, world, local.astype(np.float64), offset, source)
    if "sparse" in accessor:
        raise UnsupportedFormatError(f"{where}: sparse POSITION accessors are not supported")
    if accessor.get("type") != "VEC3":
        raise CorruptFileError(f"{where}: POSITION accessor is not VEC3")
    raw = read_accessor(gltf, buffers, accessor_index)
    return Block(accessor_index, world, dequantize(raw, accessor), offset)


def _primitive_triangles(
    gltf: dict, buffers: list[bytes], prim: dict, block: Block, mode: int, where: str
) -> np.ndarray:
    """(t, 3) int64 triangles of one primitive, indexing its block (strips and fans expanded)."""
    if block.draco is not None:
        return np.asarray(block.draco.mesh.faces, dtype=np.int64).reshape(-1, 3)
    if "indices" in prim:
        indices = read_accessor(gltf, buffers, prim["indices"]).ravel().astype(np.int64)
    else:
        indices = np.arange(len(block.local), dtype=np.int64)
    if len(indices) and indices.max() >= len(block.local):
        raise CorruptFileError(f"{where}: an index exceeds the POSITION count")
    return triangles(indices, mode)
