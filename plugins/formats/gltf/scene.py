"""The scene graph: node matrices, the first instance of each mesh, local <-> world moves."""

from __future__ import annotations

import numpy as np

from meshmark.plugins.formats.base import changed_rows
from meshmark.plugins.formats.errors import CorruptFileError


def node_matrix(node: dict) -> np.ndarray:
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


def mesh_instances(gltf: dict) -> list[tuple[int, np.ndarray]]:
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
        world = parent @ node_matrix(node)
        if "mesh" in node and node["mesh"] not in seen:
            seen[node["mesh"]] = world
        stack.extend((c, world) for c in reversed(node.get("children", [])))
    return list(seen.items())


def apply(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(k, 3) points ``P`` transformed by the (4, 4) affine matrix ``M``."""
    return P @ M[:3, :3].T + M[:3, 3]


def to_local(
    local: np.ndarray, world_matrix: np.ndarray, world_new: np.ndarray, world_old: np.ndarray
) -> np.ndarray:
    """New local positions: the world displacement mapped through the inverse linear part.

    Adding the mapped displacement to the decoded local positions (rather than inverting the
    new world positions) leaves unmoved vertices bit-identical.
    """
    delta = world_new - world_old
    moved = changed_rows(world_new, world_old)
    inverse = np.linalg.inv(world_matrix[:3, :3])
    step = np.einsum("nj,ij->ni", delta, inverse)  # its own loop: no BLAS threads to wake
    return np.where(moved[:, None], local + step, local).astype(local.dtype, copy=False)
