"""The default profile: keyed cells of a canonical pose, each bit a shift of many vertices' radii.

What it keeps from the paper: a keyed assignment of carriers to bits, many carriers voting per bit,
blind extraction with a key whose synchronisation data was measured on the original (the paper's
K; here the original's canonical pose and radius quantiles). What it replaces, and why (measured in
bench/paper; the paper's own two-plane relation is the ``paper`` profile):

* **Synchronisation never uses the modulated quantity.** A vertex's cell is the keyed direction
  sector (a cone from the origin) it lies in, in the canonical frame: whitened principal axes, so
  rotation, translation and scale drop out. Embedding moves vertices along their radius only, so no
  vertex ever changes cell.
* **Many carriers per bit, spread over the surface.** Each bit owns several cones scattered by the
  key, so cropping removes some of a bit's carriers, seldom all.
* **A bit is a statistic of many vertices**: the area-weighted mean of ``cos(2 pi t)``, ``t`` the
  position of the vertex's radius inside its radius bin (equal-area bins of the original; after
  Cho, Prost and Jung 2007, who use the mean of ``t``). The cosine is continuous across bin edges,
  so noise that pushes a vertex over an edge changes the statistic by little, not by a jump; its
  host value is about 0; a small common shift of all radii (a slightly wrong centroid) changes it
  only to second order. Noise averages out; simplification, which resamples the surface, barely
  moves an area-weighted mean of a smooth function.
* **Quantisation index modulation** of that mean, with a keyed dither per bit: the cost of writing a
  bit no longer depends on the host value, which is what made the paper's condition (22) costly.
* **Several poses are tried at extraction**, each a fixed hypothesis counted in the Bonferroni
  correction: the original's pose as stored in the key (copies cropped or decimated in place), the
  suspect's own canonical pose under each sign pattern of its axes (re-posed copies), and axis
  rescalings estimated from the covariance (non-uniformly scaled copies).

Known limit: a copy that is both cropped and re-posed (or cropped and rescaled) leaves no pose that
can be recovered from the suspect and the key alone.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtri

from meshmark.core.errors import DegenerateMeshError, MeshTooSmallError
from meshmark.core.hashing import keyed_permutation, prf_bits, prf_uniform
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.metrics import snr_db
from meshmark.core.pose import vertex_weights
from meshmark.core.statistics import MatchScore, SoftBits, score

PROFILE = "robust"
DEFAULTS: dict = {
    "weighting": "area",
    "radius_quantiles": [0.002, 0.998],
    "n_radial": 16,
    "cells_per_bit": 8,
    "min_vertices_per_bit": 8,
    "pose_rounds": 3,
    "blend_width": 0.5,
}
STRENGTH_RANGE = (1e-3, 1.0)  # the QIM step of the per-bit mean of cos(2 pi t)
SIGN_PATTERNS = [np.array(s, float) for s in itertools.product((1.0, -1.0), repeat=3)]
SOFT_SCALE = 3.0  # a perfectly centred lattice point reads as z = +-3


@dataclass(frozen=True)
class CanonicalPose:
    """``origin`` (3,) area-weighted centroid; ``frame`` (3, 3) rows = principal axes divided by
    the square root of their variance, each axis signed so that its third moment is positive;
    ``axis_variance`` (3,) world-axis variances (for rescaling hypotheses)."""

    origin: np.ndarray
    frame: np.ndarray
    axis_variance: np.ndarray

    def coordinates(self, vertices: np.ndarray) -> np.ndarray:
        """(n, 3) canonical coordinates ``frame @ (v - origin)``."""
        return (vertices - self.origin) @ self.frame.T


@dataclass(frozen=True)
class RobustAnalysis:
    """Key-independent analysis: the mesh, its vertex weights and its own canonical pose."""

    mesh: Mesh
    weights: np.ndarray
    pose: CanonicalPose


def canonical_pose(vertices: np.ndarray, weights: np.ndarray) -> CanonicalPose:
    """Area-weighted centroid and whitened principal frame of ``vertices`` (n, 3)."""
    total = weights.sum()
    if not total > 0:
        raise DegenerateMeshError("the surface has zero area")
    c = (weights[:, None] * vertices).sum(axis=0) / total
    X = vertices - c
    C = (weights[:, None] * X).T @ X / total
    vals, vecs = np.linalg.eigh(C)
    if vals[0] <= 1e-12 * vals[2]:
        raise DegenerateMeshError("the surface is flat: no 3D pose")
    frame = (vecs / np.sqrt(vals)).T[::-1]  # largest axis first
    skew = (weights[:, None] * (X @ frame.T) ** 3).sum(axis=0)
    frame = frame * np.where(skew < 0, -1.0, 1.0)[:, None]
    return CanonicalPose(c, frame, np.diag(C).copy())


def analyze(mesh: Mesh, params: dict | None = None) -> RobustAnalysis:
    p = {**DEFAULTS, **(params or {})}
    mesh.require_surface()
    w = vertex_weights(mesh, p["weighting"])
    return RobustAnalysis(mesh, w, canonical_pose(mesh.vertices, w))


def key_params(analysis: RobustAnalysis, n_bits: int, params: dict | None = None) -> dict:
    """Synchronisation data of the original: its canonical pose and radius bins of equal area."""
    p = {**DEFAULTS, **(params or {})}
    used = analysis.weights > 0
    if int(used.sum()) < n_bits * p["min_vertices_per_bit"]:
        raise MeshTooSmallError(
            f"{int(used.sum())} vertices cannot carry {n_bits} bits "
            f"(needs at least {n_bits * p['min_vertices_per_bit']})"
        )
    u = analysis.pose.coordinates(analysis.mesh.vertices[used])
    r = np.linalg.norm(u, axis=1)
    q_lo, q_hi = p["radius_quantiles"]
    qs = np.linspace(q_lo, q_hi, p["n_radial"] + 1)
    edges = _weighted_quantiles(r, analysis.weights[used], qs)
    if np.any(np.diff(edges) <= 0):
        raise MeshTooSmallError("the surface does not spread over distinct radii")
    return {
        **p,
        "origin": analysis.pose.origin.tolist(),
        "frame": analysis.pose.frame.tolist(),
        "axis_variance": analysis.pose.axis_variance.tolist(),
        "radius_edges": edges.tolist(),
        "n_sectors": n_bits * int(p["cells_per_bit"]),
    }


def calibrate_key(analysis: RobustAnalysis, key: AssetKey, target_snr_db: float) -> AssetKey:
    """Fix the QIM step in the key: the largest step whose embedding keeps the target SNR.

    The detector must know the step, so it cannot vary between the owners' copies; it is measured
    once, on the original, with a keyed random codeword standing in for an owner's.
    """
    probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
    lo, hi = STRENGTH_RANGE
    for _ in range(12):
        mid = float(np.sqrt(lo * hi))
        trial = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "qim_step": mid})
        ok = snr_db(analysis.mesh.vertices, embed(analysis, trial, probe)) >= target_snr_db
        lo, hi = (mid, hi) if ok else (lo, mid)
    return AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "qim_step": lo})


def stored_pose(key: AssetKey) -> CanonicalPose:
    p = key.params
    return CanonicalPose(np.array(p["origin"]), np.array(p["frame"]), np.array(p["axis_variance"]))


def sector_directions(key: AssetKey) -> np.ndarray:
    """(S, 3) keyed unit vectors; a vertex's sector is the one nearest to its direction."""
    n = key.params["n_sectors"]
    g = ndtri(prf_uniform(key.secret, "robust:sectors", 3 * n).clip(1e-12, 1 - 1e-12))
    g = g.reshape(n, 3)  # Gaussian vectors point uniformly over the sphere
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def bit_of_sector(key: AssetKey) -> np.ndarray:  # noqa: D103
    """(S,) int64 which bit each sector carries: a keyed shuffle, every bit as many sectors."""
    n = key.params["n_sectors"]
    return keyed_permutation(key.secret, "robust:sectors-to-bits", n) % key.n_bits


@dataclass(frozen=True)
class Carriers:
    """Where each vertex writes: its two nearest sectors' bits with blending weights (so a
    vertex that noise moves across a sector boundary changes no statistic by a jump), and the
    in-bin radius position ``t`` in [0, 1] with its radius bin. Arrays are (n, 2) or (n,);
    ``bit`` is -1 outside the radius range."""

    bit: np.ndarray
    blend: np.ndarray
    t: np.ndarray
    radial_bin: np.ndarray


def carriers(u: np.ndarray, key: AssetKey, sectors: cKDTree) -> Carriers:
    """Carriers of canonical points ``u`` (n, 3)."""
    edges = np.asarray(key.params["radius_edges"])
    n_radial = len(edges) - 1
    r = np.linalg.norm(u, axis=1)
    b = np.searchsorted(edges, r, side="right") - 1
    outside = (b < 0) | (b >= n_radial)
    b = np.clip(b, 0, n_radial - 1)
    t = np.clip((r - edges[b]) / (edges[b + 1] - edges[b]), 0.0, 1.0)
    unit = u / np.where(r > 0, r, 1.0)[:, None]
    dist, idx = sectors.query(unit, k=2)
    # chord distances d1 <= d2; equal on the boundary, where the blend is 1/2 : 1/2
    width = key.params["blend_width"] * np.sqrt(4.0 / key.params["n_sectors"])
    first = 0.5 + 0.5 * np.clip((dist[:, 1] - dist[:, 0]) / width, 0.0, 1.0)
    blend = np.column_stack([first, 1.0 - first])
    bit = bit_of_sector(key)[idx]
    bit[outside] = -1
    return Carriers(bit, blend, t, b)


def sector_tree(key: AssetKey) -> cKDTree:
    return cKDTree(sector_directions(key))


def _bit_sums(c: Carriers, values: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """Sum over carriers of blend x weight x values (n,) -> per-bit (n_bits,)."""
    ok = c.bit >= 0
    wi = np.where(ok, c.blend * w[:, None], 0.0)
    gi = np.where(ok, c.bit, 0)
    return np.bincount(gi.ravel(), (wi * values[:, None]).ravel(), n)


def embed(analysis: RobustAnalysis, key: AssetKey, bits: np.ndarray, strength=None) -> np.ndarray:
    """Marked vertices (n, 3); the QIM step comes from the key (``strength`` is ignored).

    Each round moves every carrier along its radius from the stored origin (``t -> t + delta
    sin(2 pi t) / 2 pi``, which keeps it inside its radius bin; delta blends the deltas of the
    vertex's two bits) and then applies the near-identity affine map that gives the marked mesh
    the original's canonical pose back, so that re-posed copies read in their own pose see what
    in-place copies see.
    """
    target_pose = stored_pose(key)
    tree = sector_tree(key)
    V = analysis.mesh.vertices.copy()
    w = analysis.weights
    for _ in range(int(key.params["pose_rounds"])):
        V = _embed_once(V, w, key, np.asarray(bits, bool), tree)
        V = _restore_pose(V, w, target_pose)
    return V


def _embed_once(V, w, key: AssetKey, bits: np.ndarray, tree: cKDTree) -> np.ndarray:
    pose = stored_pose(key)
    u = pose.coordinates(V)
    c = carriers(u, key, tree)
    n = key.n_bits
    ok = c.bit >= 0
    gi = np.where(ok, c.bit, 0)
    lam = np.where(ok, c.blend, 0.0)
    total = _bit_sums(c, np.ones(len(V)), w, n)
    total = np.where(total > 0, total, 1.0)
    angle = 2 * np.pi * c.t
    mean = _bit_sums(c, np.cos(angle), w, n) / total
    target = _qim_target(mean, bits, key.params["qim_step"], _dither(key))
    delta = np.zeros(n)
    for _ in range(6):  # Newton per bit, Jacobi over the blended neighbours
        d = np.sum(lam * delta[gi], axis=1)
        moved = angle + d * np.sin(angle)
        value = _bit_sums(c, np.cos(moved), w, n) / total
        grad = -np.sin(moved) * np.sin(angle)
        slope = np.bincount(gi.ravel(), (lam**2 * (w * grad)[:, None]).ravel(), n) / total
        step = np.where(np.abs(slope) > 1e-9, (target - value) / np.where(slope == 0, 1, slope), 0)
        delta = np.clip(delta + step, -0.9, 0.9)
    d = np.clip(np.sum(lam * delta[gi], axis=1), -0.9, 0.9)
    edges = np.asarray(key.params["radius_edges"])
    new_t = c.t + d * np.sin(angle) / (2 * np.pi)
    r = np.linalg.norm(u, axis=1)
    b = c.radial_bin
    new_r = np.where(ok[:, 0], edges[b] + new_t * (edges[b + 1] - edges[b]), r)
    scale = np.where(r > 0, new_r / np.where(r > 0, r, 1.0), 1.0)
    return pose.origin + (V - pose.origin) * scale[:, None]


def _restore_pose(V: np.ndarray, w: np.ndarray, target: CanonicalPose) -> np.ndarray:
    """The affine image of ``V`` whose canonical pose equals ``target`` (a near-identity map)."""
    own = canonical_pose(V, w)
    # u = F (v - c) must agree in both poses: v' = c_t + F_t^-1 F_o (v - c_o)
    A = np.linalg.solve(target.frame, own.frame)
    return target.origin + (V - own.origin) @ A.T


def pose_hypotheses(analysis: RobustAnalysis, key: AssetKey) -> list[tuple[str, np.ndarray]]:
    """Candidate canonical coordinates (n, 3) of the suspect, one per fixed pose hypothesis."""
    V = analysis.mesh.vertices
    original = stored_pose(key)
    own = analysis.pose
    out = [("in-place", original.coordinates(V))]
    u_own = own.coordinates(V)
    for signs in SIGN_PATTERNS:
        out.append(("own" + "".join("+" if s > 0 else "-" for s in signs), u_own * signs))
    with np.errstate(invalid="ignore", divide="ignore"):
        rescale = np.sqrt(original.axis_variance / own.axis_variance)
    if np.all(np.isfinite(rescale)) and np.all(rescale > 0):
        out.append(("rescaled", (V - own.origin) * rescale @ original.frame.T))
        out.append(("rescaled-origin", original.coordinates(V * rescale)))
    return out


def read_pose(u: np.ndarray, weights: np.ndarray, key: AssetKey, tree: cKDTree) -> SoftBits:
    """Per-bit soft values for one pose: +-3 at the centre of the bit-1 / bit-0 lattice."""
    c = carriers(u, key, tree)
    n = key.n_bits
    total = _bit_sums(c, np.ones(len(u)), weights, n)
    count = np.bincount(np.where(c.bit >= 0, c.bit, 0)[:, 0], (c.bit[:, 0] >= 0), n)
    present = total > 0
    mean = _bit_sums(c, np.cos(2 * np.pi * c.t), weights, n) / np.where(present, total, 1.0)
    phase = (mean - _dither(key)) / key.params["qim_step"]
    z = -SOFT_SCALE * np.cos(2.0 * np.pi * phase)  # bit 0 at phase 0, bit 1 at phase 1/2
    return SoftBits(z=np.where(present, z, 0.0), erased=~present, carriers=count.astype(np.int64))


def extract_all(analysis: RobustAnalysis, key: AssetKey) -> list[tuple[str, SoftBits]]:
    """Soft bits under every pose hypothesis."""
    tree = sector_tree(key)
    return [
        (name, read_pose(u, analysis.weights, key, tree))
        for name, u in pose_hypotheses(analysis, key)
    ]


def extract(analysis: RobustAnalysis, key: AssetKey) -> SoftBits:
    """Blind read-out under the most confident pose (mean |z|: a QIM reading off the lattice
    scatters uniformly, an aligned one sits near +-3)."""
    return max(extract_all(analysis, key), key=lambda item: np.mean(np.abs(item[1].z)))[1]


def detect(
    analysis: RobustAnalysis, key: AssetKey, codewords: dict[str, np.ndarray], n_candidates: int
) -> dict[str, MatchScore]:
    """Best score of each owner over every pose hypothesis, Bonferroni-corrected for all of them."""
    readings = extract_all(analysis, key)
    tries = n_candidates * len(readings)
    best: dict[str, MatchScore] = {}
    for _, soft in readings:
        for owner, bits in codewords.items():
            s = score(soft, bits, tries)
            if owner not in best or s.log10_false_alarm < best[owner].log10_false_alarm:
                best[owner] = s
    return best


def _dither(key: AssetKey) -> np.ndarray:
    """(n_bits,) keyed offsets of the QIM lattices, uniform over one step."""
    return prf_uniform(key.secret, "robust:dither", key.n_bits) * key.params["qim_step"]


def _qim_target(mean: np.ndarray, bits: np.ndarray, step: float, dither: np.ndarray) -> np.ndarray:
    """Nearest point to ``mean`` of the lattice ``dither + step (j + bit / 2)``, kept in the range
    the radial map can reach (|mean cos| < 0.4)."""
    offset = dither + np.where(bits, step / 2.0, 0.0)
    target = offset + np.round((mean - offset) / step) * step
    target = np.where(target < -0.4, target + step * np.ceil((-0.4 - target) / step), target)
    return np.where(target > 0.4, target - step * np.ceil((target - 0.4) / step), target)


def _weighted_quantiles(values: np.ndarray, weights: np.ndarray, qs) -> np.ndarray:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order]) - 0.5 * weights[order]
    cdf /= weights.sum()
    return np.interp(qs, cdf, values[order])
