"""The default profile: keyed lattice cells of a canonical pose, each holding its mean radius on a
QIM lattice.

What it keeps from the paper: a keyed assignment of carriers to bits, many carriers voting per bit,
blind extraction with a key whose synchronisation data was measured on the original (the paper's K;
here the original's canonical pose). What it replaces, and why (each measured in bench/paper; the
paper's own two-plane relation is the ``paper`` profile):

* **Synchronisation never uses the modulated quantity.** Cells are the nodes of a keyed, randomly
  rotated and offset cubic lattice in the canonical frame (whitened principal axes: rotation,
  translation and scale drop out). A vertex belongs to the 8 nodes around it with trilinear
  weights, a partition of unity: a vertex that noise or resampling moves a little changes every
  cell's statistic a little, never by a jump.
* **Many carriers per bit, spread over the surface.** Each bit owns the nodes that a keyed hash of
  their integer coordinates gives it, scattered over the model; cropping removes some of a bit's
  cells, seldom all, and leaves the others intact.
* **A cell's statistic is a surface integral**: the area-weighted, trilinear-weighted mean radius of
  the surface around the node. Noise averages out; simplification, which resamples the same
  surface, barely moves it; it is compact, so a crop leaves the cells it does not touch exactly as
  they were.
* **Quantisation index modulation** of each cell's statistic with a keyed dither: a cell's mean
  radius is moved to the nearest point of its bit's lattice by a smooth radial displacement (the
  trilinear blend of per-cell shifts, solved as one sparse linear system). The cost no longer
  depends on the host, which is what made the paper's condition (22) costly.
* **Several poses are tried at extraction**, each a fixed hypothesis counted in the Bonferroni
  correction: the original's pose as stored in the key (copies cropped or decimated in place), the
  suspect's own canonical pose under each sign pattern of its axes (re-posed copies: embedding ends
  by restoring the original's exact pose so this reads the same), and axis rescalings estimated from
  the covariance (non-uniformly scaled copies).

Known limit: a copy that is both cropped and re-posed (or cropped and rescaled) leaves no pose that
can be recovered from the suspect and the key alone.
"""

from __future__ import annotations

import base64
import itertools
from dataclasses import dataclass

import numpy as np
from Crypto.Cipher import AES
from scipy.special import ndtri

from meshmark.core.errors import DegenerateMeshError, MeshTooSmallError
from meshmark.core.hashing import derive_key, prf_bits, prf_uniform
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.metrics import snr_db
from meshmark.core.pose import vertex_weights
from meshmark.core.statistics import MatchScore, SoftBits, score

PROFILE = "robust"
DEFAULTS: dict = {
    "weighting": "area",
    "cells_per_bit": 4,
    "min_vertices_per_bit": 8,
    "pose_rounds": 2,
    "min_cell_weight": 0.25,
}
STRENGTH_RANGE = (1e-5, 0.1)  # the QIM step on a cell's mean radius, in canonical units
SIGN_PATTERNS = [np.array(s, float) for s in itertools.product((1.0, -1.0), repeat=3)]
SOFT_SCALE = 3.0  # a perfectly centred lattice point reads as z = +-3
MIN_GAIN = 0.15  # a cell whose vertices barely move its statistic cannot be written cheaply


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
    """Synchronisation data of the original (its canonical pose) and the lattice spacing that gives
    about ``cells_per_bit`` cells per bit on it."""
    p = {**DEFAULTS, **(params or {})}
    used = analysis.weights > 0
    if int(used.sum()) < n_bits * p["min_vertices_per_bit"]:
        raise MeshTooSmallError(
            f"{int(used.sum())} vertices cannot carry {n_bits} bits "
            f"(needs at least {n_bits * p['min_vertices_per_bit']})"
        )
    u = analysis.pose.coordinates(analysis.mesh.vertices)
    faces = analysis.mesh.faces
    # lattice spacing: the one whose well-filled cells number cells_per_bit x n_bits
    wanted = n_bits * p["cells_per_bit"]
    lo, hi = 1e-3, 4.0
    for _ in range(24):
        mid = float(np.sqrt(lo * hi))
        W = _cell_areas(u, faces, mid)
        if np.count_nonzero(p["min_cell_weight"] * np.median(W) <= W) > wanted:
            lo = mid
        else:
            hi = mid
    reference = float(np.median(_cell_areas(u, faces, lo)))
    p = {
        **p,
        "origin": analysis.pose.origin.tolist(),
        "frame": analysis.pose.frame.tolist(),
        "axis_variance": analysis.pose.axis_variance.tolist(),
        "spacing": lo,
        "reference_cell_area": reference,
    }
    return p


def _cell_areas(u: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Windowed surface area of every cube of an axis-aligned lattice of ``spacing`` (key-free:
    only to choose the spacing)."""
    points, area = surface_samples(u, faces)
    x = points / spacing
    base = np.floor(x).astype(np.int64)
    window = np.prod(np.sin(np.pi * (x - base)), axis=1)
    _, inverse = np.unique(base, axis=0, return_inverse=True)
    return np.bincount(inverse.ravel(), area * window)


def cell_table(analysis: RobustAnalysis, key: AssetKey) -> dict:
    """The cells of the original that hold enough surface to be read, and the bit of each.

    Like the paper's bucket mask K, this part of the key is measured on the original. The cells
    are dealt to the bits in a keyed order, round robin, so every bit gets as many cells (a bit
    with none would be lost before any attack); cells absent from the table are never read.
    """
    u = stored_pose(key).coordinates(analysis.mesh.vertices)
    faces = analysis.mesh.faces
    W, _, c = cell_statistics(u, faces, key)
    vc = cells(u, key, c.keys)
    gain = _shift_gain(
        u, faces, key, c, np.maximum(vc.cell, 0), np.where(vc.cell >= 0, vc.window, 0)
    )
    # a cell must hold enough surface to be read, and enough of its own vertices to be written
    readable = key.params["min_cell_weight"] * key.params["reference_cell_area"] <= W
    keep = c.keys[readable & (gain >= MIN_GAIN)]
    if len(keep) < key.n_bits:
        raise MeshTooSmallError(f"only {len(keep)} readable cells for {key.n_bits} bits")
    order = np.argsort(_cell_hash(key, keep)[:, 0], kind="stable")
    bits = np.empty(len(keep), np.int64)
    bits[order] = np.arange(len(keep)) % key.n_bits
    packed = _pack(keep)
    sort = np.argsort(packed)
    return {
        "cells": base64.b64encode(packed[sort].astype("<i8").tobytes()).decode("ascii"),
        "cell_bits": base64.b64encode(bits[sort].astype("<u2").tobytes()).decode("ascii"),
    }


def _table(key: AssetKey) -> tuple[np.ndarray, np.ndarray]:
    """Sorted packed cell coordinates (c,) and their bits (c,), from the key."""
    packed = np.frombuffer(base64.b64decode(key.params["cells"]), "<i8")
    bits = np.frombuffer(base64.b64decode(key.params["cell_bits"]), "<u2").astype(np.int64)
    return packed, bits


def calibrate_key(analysis: RobustAnalysis, key: AssetKey, target_snr_db: float) -> AssetKey:
    """Fix the QIM step in the key: the largest step whose embedding keeps the target SNR.

    The detector must know the step, so it cannot vary between the owners' copies; it is measured
    once, on the original, with a keyed random codeword standing in for an owner's.
    """
    key = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, **cell_table(analysis, key)})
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


def lattice_transform(key: AssetKey) -> tuple[np.ndarray, np.ndarray]:
    """Keyed rotation (3, 3) and offset (3,) of the cell lattice, in lattice units."""
    g = ndtri(prf_uniform(key.secret, "robust:lattice", 12).clip(1e-12, 1 - 1e-12))
    q, r = np.linalg.qr(g[:9].reshape(3, 3))
    q = q * np.sign(np.diag(r))
    offset = prf_uniform(key.secret, "robust:lattice-offset", 3)
    return q, offset


@dataclass(frozen=True)
class Cells:
    """Which lattice cube each point lies in, and how much it counts there.

    ``cell`` (n,) int64 index into ``keys`` ((c, 3) int64 integer coordinates of the cubes met);
    ``window`` (n,) in [0, 1]: prod_d sin(pi f_d) of the point's position f in its cube, 1 at the
    centre and 0 on the faces, so that a point crossing a face (noise, resampling) carries no
    weight on either side and the displacement field is continuous across cells."""

    cell: np.ndarray
    window: np.ndarray
    keys: np.ndarray


def cells(u: np.ndarray, key: AssetKey, keys: np.ndarray | None = None) -> Cells:
    """Lattice membership of canonical points ``u`` (n, 3); with ``keys``, indices into them
    (-1 for a cube not listed)."""
    rot, offset = lattice_transform(key)
    x = u @ rot.T / key.params["spacing"] + offset
    base = np.floor(x).astype(np.int64)
    window = np.prod(np.sin(np.pi * (x - base)), axis=1)
    if keys is None:
        keys, inverse = np.unique(base, axis=0, return_inverse=True)
        return Cells(inverse.ravel(), window, keys)
    return Cells(_lookup(keys, base), window, keys)


def _lookup(keys: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Index of each row of ``rows`` (n, 3) in sorted unique ``keys`` (c, 3), -1 if absent."""
    packed_keys = _pack(keys)
    packed = _pack(rows)
    order = np.argsort(packed_keys)
    pos = np.searchsorted(packed_keys[order], packed)
    pos = np.clip(pos, 0, len(order) - 1)
    found = packed_keys[order][pos] == packed
    return np.where(found, order[pos], -1)


def _pack(rows: np.ndarray) -> np.ndarray:
    shifted = rows + (1 << 20)
    return (shifted[:, 0] << 42) | (shifted[:, 1] << 21) | shifted[:, 2]


# three-point Gauss rule on a triangle: the statistic is a surface integral, not a vertex sum, so
# that simplification (which resamples the same surface) moves it 5x less (bench/paper).
QUADRATURE = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def surface_samples(u: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature points (3m, 3) of every face of the canonical mesh, and their area weights."""
    T = u[faces]
    points = np.einsum("qk,fkd->fqd", QUADRATURE, T).reshape(-1, 3)
    area = 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    return points, np.repeat(area / 3.0, 3)


def _cell_hash(key: AssetKey, nodes: np.ndarray) -> np.ndarray:
    """(c, 2) uint64: AES-256 of lattice cell coordinates (c, 3) under a sub-key of the secret."""
    cipher = AES.new(derive_key(key.secret, "robust:cells"), AES.MODE_ECB)
    block = np.zeros((len(nodes), 4), "<i4")
    block[:, :3] = nodes
    return np.frombuffer(cipher.encrypt(block.tobytes()), "<u8").reshape(-1, 2)


def node_codes(key: AssetKey, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bit index (c,) int64, -1 for a cell not in the key's table, and keyed QIM dither in [0, 1)
    (c,) of lattice cells (c, 3) int64."""
    packed, table_bits = _table(key)
    pos = np.clip(np.searchsorted(packed, _pack(nodes)), 0, len(packed) - 1)
    bit = np.where(packed[pos] == _pack(nodes), table_bits[pos], -1)
    h = _cell_hash(key, nodes)
    dither = (h[:, 1] >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return bit, dither


def cell_statistics(u: np.ndarray, faces: np.ndarray, key: AssetKey, keys=None):
    """Per-cell windowed surface area W (c,) and mean radius S (c,) of the canonical mesh, with
    the cells (their ``keys``) and the sample points' cells."""
    points, area = surface_samples(u, faces)
    c = cells(points, key, keys)
    ok = c.cell >= 0
    ww = np.where(ok, area * c.window, 0.0)
    idx = np.where(ok, c.cell, 0)
    n = len(c.keys)
    W = np.bincount(idx, ww, n)
    S = np.bincount(idx, ww * np.linalg.norm(points, axis=1), n) / np.where(W > 0, W, 1.0)
    return W, S, c


def embed(analysis: RobustAnalysis, key: AssetKey, bits: np.ndarray, strength=None) -> np.ndarray:
    """Marked vertices (n, 3); the QIM step comes from the key (``strength`` is ignored).

    Every vertex moves along its radius from the stored origin by its cell's shift times its
    window; the shifts put each cell's mean radius on its bit's lattice (a fixed-point iteration:
    cells barely interact, since windows vanish where they meet). Each round ends with the
    near-identity affine map that gives the marked mesh the original's canonical pose back, so
    re-posed copies read in their own pose see what in-place copies see.
    """
    target_pose = stored_pose(key)
    pose = target_pose
    faces = analysis.mesh.faces
    V0 = analysis.mesh.vertices
    w = analysis.weights
    u0 = pose.coordinates(V0)
    r0 = np.linalg.norm(u0, axis=1)
    W, S, c = cell_statistics(u0, faces, key)
    bit, dither = node_codes(key, c.keys)
    step = key.params["qim_step"]
    offset = (dither + np.where(np.asarray(bits, bool)[bit], 0.5, 0.0)) * step
    target = offset + np.round((S - offset) / step) * step
    # cells too empty to be read are not written either (the reader gives them no weight)
    active = key.params["min_cell_weight"] * key.params["reference_cell_area"] <= W
    vc = cells(u0, key, c.keys)  # the vertices' own cells, for the displacement field
    vcell = np.where(vc.cell >= 0, vc.cell, 0)
    vwin = np.where(vc.cell >= 0, vc.window, 0.0)
    # gain: how much S moves per unit shift, when the vertices move by shift x window
    eps = np.zeros(len(W))
    V = V0
    for _ in range(int(key.params["pose_rounds"])):
        for _ in range(5):
            u = pose.coordinates(V)
            _, S_now, _ = cell_statistics(u, faces, key, c.keys)
            gain = _shift_gain(u, faces, key, c, vcell, vwin)
            movable = active & (gain > 0.5 * MIN_GAIN)
            change = (target - S_now) / np.where(movable, gain, 1.0)
            eps = np.clip(eps + np.where(movable, change, 0.0), -1.5 * step, 1.5 * step)
            new_r = r0 + eps[vcell] * vwin
            scale = np.where(r0 > 0, new_r / np.where(r0 > 0, r0, 1.0), 1.0)
            V = pose.origin + (V0 - pose.origin) * scale[:, None]
        V = _restore_pose(V, w, target_pose)
        V0, u0 = V, pose.coordinates(V)
        r0 = np.linalg.norm(u0, axis=1)
        eps = np.zeros(len(W))
    return V


def _shift_gain(u, faces, key, c: Cells, vcell, vwin) -> np.ndarray:
    """d S_j / d eps_j when every vertex of cell j moves out by eps_j x its window (per cell)."""
    points, area = surface_samples(u, faces)
    pc = cells(points, key, c.keys)
    ok = pc.cell >= 0
    ww = np.where(ok, area * pc.window, 0.0)
    idx = np.where(ok, pc.cell, 0)
    # a sample's radial shift is the quadrature blend of its corners' shifts (same cell only)
    corner_cell = vcell[faces]  # (m, 3)
    corner_win = vwin[faces]
    sample_cell = idx.reshape(-1, 3)
    own = np.einsum(
        "qk,fqk->fq",
        QUADRATURE,
        (corner_cell[:, None, :] == sample_cell[:, :, None]) * corner_win[:, None, :],
    ).ravel()
    n = len(c.keys)
    W = np.bincount(idx, ww, n)
    return np.bincount(idx, ww * own, n) / np.where(W > 0, W, 1.0)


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
    rescaled = _undo_axis_scaling(analysis, original)
    if rescaled is not None:
        factors, rescaled_pose = rescaled
        out.append(("rescaled", rescaled_pose.coordinates(V * factors)))
        out.append(("rescaled-origin", original.coordinates(V * factors)))
    return out


def _undo_axis_scaling(analysis: RobustAnalysis, original: CanonicalPose):
    """World-axis factors that give the suspect the original's axis variances, and the resulting
    pose (a fixed point: area weights change with the scaling, so re-weigh and repeat)."""
    factors = np.ones(3)
    mesh = analysis.mesh
    pose = analysis.pose
    for _ in range(4):
        with np.errstate(invalid="ignore", divide="ignore"):
            update = np.sqrt(original.axis_variance / pose.axis_variance)
        if not (np.all(np.isfinite(update)) and np.all(update > 0)):
            return None
        factors = factors * update
        scaled = mesh.with_vertices(mesh.vertices * factors)
        pose = canonical_pose(scaled.vertices, vertex_weights(scaled, "area"))
    # the original's axes and signs, the rescaled suspect's own centroid
    return factors, CanonicalPose(pose.origin, original.frame, pose.axis_variance)


def read_pose(u: np.ndarray, faces: np.ndarray, key: AssetKey) -> SoftBits:
    """Per-bit soft values for one pose: each cell's lattice phase, weighted by how much surface
    it holds, summed over the bit's cells (+-3 per cell at the centre of a coset)."""
    W, S, c = cell_statistics(u, faces, key)
    bit, dither = node_codes(key, c.keys)
    step = key.params["qim_step"]
    phase = S / step - dither
    vote = -SOFT_SCALE * np.cos(2.0 * np.pi * phase)  # bit 0 at phase 0, bit 1 at phase 1/2
    reference = key.params["reference_cell_area"]
    reliability = np.clip(W / reference, 0.0, 1.0)
    reliability[(reference * key.params["min_cell_weight"] > W) | (bit < 0)] = 0.0
    n = key.n_bits
    bit = np.where(bit >= 0, bit, 0)
    num = np.bincount(bit, reliability * vote, n)
    den = np.sqrt(np.bincount(bit, reliability**2, n))
    count = np.bincount(bit, (reliability > 0).astype(np.float64), n).astype(np.int64)
    present = den > 0
    z = np.where(present, num / np.where(present, den, 1.0), 0.0)
    return SoftBits(z=z, erased=~present, carriers=count)


def extract_all(analysis: RobustAnalysis, key: AssetKey) -> list[tuple[str, SoftBits]]:
    """Soft bits under every pose hypothesis."""
    hypotheses = pose_hypotheses(analysis, key)
    faces = analysis.mesh.faces
    return [(name, read_pose(u, faces, key)) for name, u in hypotheses]


def extract(analysis: RobustAnalysis, key: AssetKey) -> SoftBits:
    """Blind read-out under the most confident pose (mean |z|: a reading off the lattice scatters,
    an aligned one sits near the coset centres)."""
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


def _weighted_quantiles(values: np.ndarray, weights: np.ndarray, qs) -> np.ndarray:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order]) - 0.5 * weights[order]
    cdf /= weights.sum()
    return np.interp(qs, cdf, values[order])
