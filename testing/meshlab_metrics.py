"""Geometric distance between two meshes through MeshLab's Hausdorff filter."""

from __future__ import annotations

import math

import numpy as np
import pymeshlab

from meshmark.core.mesh import Mesh


def hausdorff_distance(a: Mesh, b: Mesh) -> dict:
    """Symmetric Hausdorff distance, sampled both ways with MeshLab ``get_hausdorff_distance``.

    Each direction samples the vertices and faces of one mesh (as many samples as the larger
    mesh has vertices, at least 1000) and measures the distance to the other surface.

    Parameters
    ----------
    a, b : Mesh
        The two meshes, in the same units.

    Returns
    -------
    dict
        ``{"max", "mean", "rms"}`` in model units: the larger maximum of the two directions,
        the mean of the two means and the RMS over both sample sets; plus ``"a_to_b"`` and
        ``"b_to_a"`` with each direction's ``max``, ``mean``, ``rms`` and ``n_samples``.
    """
    ms = pymeshlab.MeshSet()
    for mesh in (a, b):
        ms.add_mesh(
            pymeshlab.Mesh(
                vertex_matrix=np.asarray(mesh.vertices, dtype=np.float64),
                face_matrix=np.asarray(mesh.faces, dtype=np.int32),
            )
        )
    samples = max(a.n_vertices, b.n_vertices, 1000)
    a_to_b = _one_way(ms, 0, 1, samples)
    b_to_a = _one_way(ms, 1, 0, samples)
    total = a_to_b["n_samples"] + b_to_a["n_samples"]
    squares = a_to_b["rms"] ** 2 * a_to_b["n_samples"] + b_to_a["rms"] ** 2 * b_to_a["n_samples"]
    return {
        "max": max(a_to_b["max"], b_to_a["max"]),
        "mean": 0.5 * (a_to_b["mean"] + b_to_a["mean"]),
        "rms": math.sqrt(squares / total) if total else 0.0,
        "a_to_b": a_to_b,
        "b_to_a": b_to_a,
    }


def _one_way(ms: pymeshlab.MeshSet, sampled: int, target: int, samples: int) -> dict:
    result = ms.get_hausdorff_distance(
        sampledmesh=sampled,
        targetmesh=target,
        savesample=False,
        samplevert=True,
        sampleface=True,
        samplenum=samples,
    )
    return {
        "max": float(result["max"]),
        "mean": float(result["mean"]),
        "rms": float(result["RMS"]),
        "n_samples": int(result["n_samples"]),
    }
