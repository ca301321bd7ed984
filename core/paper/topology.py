"""Neighbourhoods and normals for all vertices at once, by sparse matrices (no vertex loop)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from meshmark.core.mesh import Mesh, normalize_rows

if TYPE_CHECKING:  # scipy is imported where it is used: commands without a mesh skip it
    import scipy.sparse as sp


def ring_neighbourhoods(mesh: Mesh, r: int = 3) -> sp.csr_matrix:
    """Vertices within ``r`` edges of each vertex, the vertex itself included.

    Parameters
    ----------
    mesh : Mesh
    r : int
        Ring radius in edges (the paper uses 3).

    Returns
    -------
    (n, n) csr_matrix of int8, 1 where vertex j is in N(v_i). Row i lists N(v_i).
    """
    n = mesh.n_vertices
    import scipy.sparse as sp

    step = (mesh.adjacency + sp.identity(n, dtype=np.int8, format="csr")).astype(np.int32)
    reach = step
    for _ in range(r - 1):
        reach = reach @ step
        reach.data[:] = 1  # keep the entries 0/1 so counts cannot overflow
    reach = reach.astype(np.int8)
    reach.sort_indices()
    return reach


def averaged_normals(mesh: Mesh, rings: sp.csr_matrix) -> np.ndarray:
    """(n, 3) unit mean of the vertex normals over each neighbourhood (the paper's n-bar)."""
    return normalize_rows(rings @ mesh.vertex_normals)


def local_edge_length(mesh: Mesh, rings: sp.csr_matrix) -> np.ndarray:
    """(n,) mean length of the edges incident to the vertices of each neighbourhood.

    A local length scale: it makes edge strength scale-free without a global quantity that cropping
    would move (docs/PAPER.md section 1, last open point).
    """
    E = mesh.edges
    lengths = np.linalg.norm(mesh.vertices[E[:, 0]] - mesh.vertices[E[:, 1]], axis=1)
    n = mesh.n_vertices
    total = np.bincount(E[:, 0], lengths, n) + np.bincount(E[:, 1], lengths, n)
    degree = np.bincount(E[:, 0], minlength=n) + np.bincount(E[:, 1], minlength=n)
    sums = rings @ total
    counts = rings @ degree.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.where(counts > 0, counts, 1.0), 0.0)
