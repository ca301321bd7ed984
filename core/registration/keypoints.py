"""Keypoints of a surface sample: the paper's edge vertices, and curvature extrema where a
smooth shape has too few of them.

**Edge points** are Kuo et al.'s edge vertices (docs/PAPER.md eqs. 1-21) computed on a sample's
k-nearest-neighbour neighbourhoods instead of mesh rings, with the paper profile's formulas
(:mod:`meshmark.core.paper.moments`, :mod:`meshmark.core.paper.edges`): the moment-preserving
two-point fit in a local frame, the two planes, and the edge strength ES in units of the sample's
spacing (scale-free), compiled in :mod:`.kernels` (the same formulas; tested against the
paper profile's code). Rings count edges, so they change with the resolution; a neighbourhood of
a fixed number of voxel-thinned samples is a fixed fraction of the model's size instead. A
keypoint is a point whose ES exceeds the paper's threshold and is largest among its neighbours.

**Curvature points** (the second detector) are local maxima of the surface variation
(smallest eigenvalue of the neighbourhood's covariance over their sum): bump tops and saddles of
an organic shape. They are added when the edge points are fewer than ``MIN_EDGE_POINTS``
(docs/DESIGN.md, "Registration", says how often that is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core.paper.edges import ES_FLOOR
from meshmark.core.registration.kernels import edge_strength

DETECT_NEIGHBOURS = 16  # the moment fit's and the curvature's neighbourhood, in samples
MIN_EDGE_POINTS = 48  # fewer edge points than this: curvature points are added
EDGE = 0
CURVATURE = 1


@dataclass(frozen=True, eq=False)
class Detected:
    """``index`` (k,) into the sample, ``score`` (k,), ``kind`` (k,) EDGE or CURVATURE."""

    index: np.ndarray
    score: np.ndarray
    kind: np.ndarray


def local_maxima(score: np.ndarray, nbr: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Indices of candidates whose score is the largest of their neighbourhood (ties: lowest
    index), by descending score."""
    neighbour = score[nbr]
    top = neighbour.max(axis=1)
    keep = candidate & (score >= top)
    idx = np.flatnonzero(keep)
    return idx[np.argsort(-score[idx], kind="stable")]


def detect(
    points: np.ndarray,
    normals: np.ndarray,
    nbr: np.ndarray,
    spacing: float,
    limit: int,
    curv: np.ndarray,
) -> Detected:
    """At most ``limit`` keypoints: edge points, then curvature points if the edge points are
    fewer than ``MIN_EDGE_POINTS`` (``nbr``: each point's neighbours, itself first; ``curv``
    each point's surface variation)."""
    es, valid = edge_strength(points, normals, nbr, spacing)
    tau = max(float(es[valid].mean()), ES_FLOOR) if np.any(valid) else np.inf
    edge = local_maxima(es, nbr, valid & (es > tau))[:limit]
    index, score = [edge], [es[edge]]
    kind = [np.full(len(edge), EDGE)]
    if len(edge) < MIN_EDGE_POINTS:
        taken = np.zeros(len(points), bool)
        taken[nbr[edge].ravel()] = True  # not beside an edge point
        extra = local_maxima(curv, nbr, ~taken & (curv > np.median(curv)))
        extra = extra[: max(0, limit - len(edge))]
        index.append(extra)
        score.append(curv[extra])
        kind.append(np.full(len(extra), CURVATURE))
    return Detected(np.concatenate(index), np.concatenate(score), np.concatenate(kind))
