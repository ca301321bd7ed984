"""The default profile: bins of affine-invariant radii, each bin's mean pushed up or down.

What it keeps from the paper: a keyed assignment of carriers to bits, many carriers voting per bit,
blind extraction with the key alone. What it replaces, and why (measurements in bench/paper):

* Synchronisation does not use the modulated quantity: a carrier's bin is fixed by its whitened
  radius ``|W (v - c)|`` (``meshmark.core.pose``), which is invariant to rotation, translation and any
  axis scaling, uniform or not, and changes little under noise and simplification. The bin range
  (radius quantiles of the original) is part of the key.
* Each bit is written in a statistic of many vertices, the mean of the in-bin normalised radius
  (after Cho, Prost and Jung 2007, method I), so per-vertex noise averages out and the host's own
  value is about 1/2 with a small spread: moves are small for the same robustness.
* Means are weighted by vertex area, so simplification (which removes vertices where the surface is
  flat) does not bias them.
* Strength is set from a target SNR (eq. 29), by a secant search over ``alpha``.

Known limit: the centroid and covariance are global, so cropping moves every radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core.errors import MeshTooSmallError
from meshmark.core.hashing import keyed_permutation
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.pose import AffinePose, affine_pose, vertex_weights
from meshmark.core.statistics import SoftBits

PROFILE = "robust"
DEFAULTS: dict = {
    "weighting": "area",
    "radius_quantiles": [0.01, 0.99],
    "bins_per_bit": 1,
    "pose_iterations": 3,
    "min_vertices_per_bin": 4,
}
UNIFORM_SD = 1.0 / np.sqrt(12.0)
STRENGTH_RANGE = (1e-4, 0.45)  # alpha: shift of a bin mean, in bin widths
STRENGTH_STEPS = 12


@dataclass(frozen=True)
class RobustAnalysis:
    """Key-independent analysis: the mesh, its vertex weights and its affine pose."""

    mesh: Mesh
    weights: np.ndarray
    pose: AffinePose


def analyze(mesh: Mesh, params: dict | None = None) -> RobustAnalysis:
    p = {**DEFAULTS, **(params or {})}
    mesh.require_surface()
    w = vertex_weights(mesh, p["weighting"])
    return RobustAnalysis(mesh, w, affine_pose(mesh.vertices, w))


def key_params(analysis: RobustAnalysis, n_bits: int, params: dict | None = None) -> dict:
    """The synchronisation data measured on the original: radius bin edges of equal surface area.

    Equal-area bins (weighted quantiles) give every bit the same number of carriers; bins of equal
    width, as in Cho et al., leave the extreme radii nearly empty.
    """
    p = {**DEFAULTS, **(params or {})}
    used = analysis.weights > 0
    r, w = analysis.pose.radii[used], analysis.weights[used]
    n_bins = n_bits * int(p["bins_per_bit"])
    if len(r) < n_bins * p["min_vertices_per_bin"]:
        raise MeshTooSmallError(
            f"{len(r)} vertices cannot carry {n_bits} bits "
            f"(needs at least {n_bins * p['min_vertices_per_bin']})"
        )
    q_lo, q_hi = p["radius_quantiles"]
    edges = _weighted_quantiles(r, w, np.linspace(q_lo, q_hi, n_bins + 1))
    counts = np.bincount(_bins(r, edges)[0].clip(0), minlength=n_bins)
    if np.any(np.diff(edges) <= 0) or counts.min() < p["min_vertices_per_bin"]:
        raise MeshTooSmallError(
            f"the surface does not spread over {n_bins} radius bins "
            f"(fewest vertices in a bin: {counts.min()})"
        )
    return {**p, "radius_edges": [float(e) for e in edges], "n_bins": n_bins}


def bin_to_bit(key: AssetKey) -> np.ndarray:
    """(n_bins,) int64: which bit each radius bin carries (keyed, so bins cannot be guessed)."""
    return keyed_permutation(key.secret, "robust:bins", key.params["n_bins"]) % key.n_bits


def embed(analysis: RobustAnalysis, key: AssetKey, bits: np.ndarray, alpha: float) -> np.ndarray:
    """Marked vertices (n, 3) for the given strength ``alpha`` in (0, 0.5).

    Bins whose mean already lies beyond ``1/2 +- alpha`` are left alone; the others are remapped by
    a power law ``t -> t^k`` (which keeps every vertex inside its bin). The pose is recomputed and
    the step repeated, because moving vertices moves the centroid and covariance a little.
    """
    p = key.params
    edges = np.asarray(p["radius_edges"])
    n_bins = p["n_bins"]
    direction = np.where(np.asarray(bits, bool)[bin_to_bit(key)], 1.0, -1.0)
    w = analysis.weights
    V = analysis.mesh.vertices.copy()
    for _ in range(int(p["pose_iterations"])):
        pose = affine_pose(V, w)
        b, frac = _bins(pose.radii, edges)
        inside = (b >= 0) & (w > 0)
        target = 0.5 + direction * alpha * 1.02  # a little beyond, so the next pose keeps it
        mean = _bin_mean(frac, w, b, inside, n_bins)
        needs = direction * (mean - 0.5) < alpha
        if not np.any(needs):
            break
        k = _solve_power(frac, w, b, inside, needs, target, n_bins)
        new_frac = np.where(inside, frac ** k[np.clip(b, 0, None)], frac)
        bc = np.clip(b, 0, None)
        new_r = np.where(inside, edges[bc] + new_frac * (edges[bc + 1] - edges[bc]), pose.radii)
        scale = np.where(pose.radii > 0, new_r / np.where(pose.radii > 0, pose.radii, 1.0), 1.0)
        V = pose.centroid + (V - pose.centroid) * scale[:, None]
    return V


def extract(analysis: RobustAnalysis, key: AssetKey) -> SoftBits:
    """Blind read-out: per-bit z-scores of the bin means' departure from 1/2."""
    p = key.params
    n_bins = p["n_bins"]
    w = analysis.weights
    b, frac = _bins(analysis.pose.radii, p["radius_edges"])
    inside = (b >= 0) & (w > 0)
    bi = np.where(inside, b, 0)
    wi = np.where(inside, w, 0.0)
    sw = np.bincount(bi, wi, n_bins)
    sw2 = np.bincount(bi, wi * wi, n_bins)
    swt = np.bincount(bi, wi * frac, n_bins)
    count = np.bincount(bi, inside.astype(np.float64), n_bins).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = swt / sw
        n_eff = sw * sw / sw2
        z_bin = (mean - 0.5) / (UNIFORM_SD / np.sqrt(n_eff))
    present = count > 0
    z_bin = np.where(present, z_bin, 0.0)
    bit = bin_to_bit(key)
    z_sum = np.bincount(bit, z_bin, key.n_bits)
    n_present = np.bincount(bit, present.astype(np.float64), key.n_bits)
    carriers = np.bincount(bit, count.astype(np.float64), key.n_bits).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(n_present > 0, z_sum / np.sqrt(n_present), 0.0)
    return SoftBits(z=z, erased=n_present == 0, carriers=carriers)


def carrier_votes(analysis: RobustAnalysis, key: AssetKey) -> tuple[np.ndarray, np.ndarray]:
    """Per-carrier bit index (-1 outside the range) and vote (its bin's mean above 1/2), for D_w."""
    soft_bins = _bin_z(analysis, key)
    b, _ = _bins(analysis.pose.radii, key.params["radius_edges"])
    bit = np.where(b >= 0, bin_to_bit(key)[np.clip(b, 0, None)], -1)
    return bit, np.where(b >= 0, soft_bins[np.clip(b, 0, None)] > 0, False)


def _bin_z(analysis: RobustAnalysis, key: AssetKey) -> np.ndarray:
    n_bins = key.params["n_bins"]
    b, frac = _bins(analysis.pose.radii, key.params["radius_edges"])
    inside = (b >= 0) & (analysis.weights > 0)
    return _bin_mean(frac, analysis.weights, b, inside, n_bins) - 0.5


def _bins(r: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin index (-1 outside the edges) and position inside the bin in (0, 1) of each radius."""
    edges = np.asarray(edges)
    n_bins = len(edges) - 1
    b = np.searchsorted(edges, r, side="right") - 1
    outside = (b < 0) | (b >= n_bins)
    bc = np.clip(b, 0, n_bins - 1)
    frac = (r - edges[bc]) / (edges[bc + 1] - edges[bc])
    return np.where(outside, -1, b), np.clip(frac, 1e-9, 1.0 - 1e-9)


def _bin_mean(frac, w, b, inside, n_bins) -> np.ndarray:
    bi = np.where(inside, b, 0)
    wi = np.where(inside, w, 0.0)
    sw = np.bincount(bi, wi, n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sw > 0, np.bincount(bi, wi * frac, n_bins) / np.where(sw > 0, sw, 1), 0.5)


def _solve_power(frac, w, b, inside, needs, target, n_bins) -> np.ndarray:
    """Per-bin exponent k with weighted mean of frac^k equal to ``target`` (bisection on log k)."""
    lo = np.full(n_bins, -6.0)
    hi = np.full(n_bins, 6.0)
    log_frac = np.log(frac)
    bi = np.where(inside, b, 0)
    for _ in range(22):
        mid = 0.5 * (lo + hi)
        k = np.exp(mid)
        mean = _bin_mean(np.exp(k[bi] * log_frac), w, b, inside, n_bins)
        too_high = mean > target  # mean falls as k grows
        lo = np.where(too_high, mid, lo)
        hi = np.where(too_high, hi, mid)
    return np.where(needs, np.exp(0.5 * (lo + hi)), 1.0)


def _weighted_quantiles(values: np.ndarray, weights: np.ndarray, qs) -> np.ndarray:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order]) - 0.5 * weights[order]
    cdf /= weights.sum()
    return np.interp(qs, cdf, values[order])
