"""The ``paper`` profile: Kuo et al. 2009 as faithfully as its text allows (docs/PAPER.md 1-3).

Choices where the paper is open (docs/DESIGN.md, "The paper profile"; tested in
tests/test_core_paper.py): moments in a local frame (:mod:`meshmark.core.paper.moments`),
Euclidean distance for GD (eq. 17), plane distances in local edge lengths (a scale-free ES that
cropping does not move), degenerate neighbourhoods (no real k, k = 1, an empty class) excluded
from the edge set, the ES hash over [0, ES_max of the original], and the exact smallest move along
the averaged normal for condition (22). Reported as it measures: it is not the default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from meshmark.core.errors import MeshmarkError, MeshTooSmallError
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.metrics import snr_db
from meshmark.core.paper.edges import TwoPlanes, edge_strength, edge_vertices, two_planes
from meshmark.core.paper.hashing import bucket_index, bucket_mask, des_permutation
from meshmark.core.paper.moments import MomentFit, NeighbourhoodPairs, moment_fit
from meshmark.core.paper.topology import averaged_normals, local_edge_length, ring_neighbourhoods
from meshmark.core.profile import Analysis, EmbedResult
from meshmark.core.statistics import MatchScore, SoftBits, score

PROFILE = "paper"
SCHEMA = 1  # of the key's params; a key without one is of schema 1 (the only one so far)
DEFAULTS: dict = {"rings": 3, "n_buckets": 4096, "passes": 2}
STRENGTH_RANGE = (1e-3, 2.0)  # alpha of (22), in local edge lengths
STRENGTH_STEPS = 10


@dataclass(frozen=True)
class PaperAnalysis:
    """Everything section 3.1 computes, for all vertices."""

    profile: ClassVar[str] = PROFILE
    mesh: Mesh
    normals_bar: np.ndarray
    fit: MomentFit
    planes: TwoPlanes
    es: np.ndarray
    is_edge: np.ndarray


def analyze(mesh: Mesh, params: dict | None = None) -> PaperAnalysis:
    p = {**DEFAULTS, **(params or {})}
    mesh.require_surface()
    rings = ring_neighbourhoods(mesh, int(p["rings"]))
    pairs = NeighbourhoodPairs.from_rings(rings)
    nbar = averaged_normals(mesh, rings)
    fit = moment_fit(mesh, pairs, nbar)
    planes = two_planes(mesh, pairs, fit, local_edge_length(mesh, rings))
    es = edge_strength(mesh, planes)
    return PaperAnalysis(mesh, nbar, fit, planes, es, edge_vertices(es, planes.valid))


def _own(analysis: Analysis) -> PaperAnalysis:
    if not isinstance(analysis, PaperAnalysis):
        raise MeshmarkError(
            f"a {analysis.profile}-profile analysis cannot be read as a {PROFILE} one"
        )
    return analysis


def read_key(key: AssetKey) -> AssetKey:
    """The one reader of this profile's key params: refuses a schema this meshmark does not know
    (a key written by a newer one)."""
    schema = key.params.get("schema", 1)
    if schema != SCHEMA:
        raise MeshmarkError(
            f"this asset's key uses paper-profile schema {schema}, this meshmark reads schema "
            f"{SCHEMA}: upgrade meshmark"
        )
    return key


def key_params(analysis: PaperAnalysis, n_bits: int, params: dict | None = None) -> dict:
    """ES range and the bucket mask K of the original (the paper's key)."""
    p = {**DEFAULTS, **(params or {}), "schema": SCHEMA}
    es = analysis.es[analysis.is_edge]
    if len(es) == 0:
        raise MeshTooSmallError("no edge vertices: the paper's scheme has no carriers")
    es_max = float(es.max())
    R = int(p["n_buckets"])
    K = bucket_mask(bucket_index(es / es_max, R), R)
    if np.count_nonzero(K) < n_bits:
        raise MeshTooSmallError(
            f"{np.count_nonzero(K)} hit ES buckets cannot carry {n_bits} bits (the paper needs one "
            "bucket per bit)"
        )
    return {**p, "es_max": es_max, "bucket_mask": np.packbits(K).tobytes().hex()}


def _hit_buckets(key: AssetKey) -> tuple[np.ndarray, np.ndarray]:
    """Hit bucket indices (ascending) and the bit each carries, through the DES permutation."""
    R = key.params["n_buckets"]
    K = np.unpackbits(np.frombuffer(bytes.fromhex(key.params["bucket_mask"]), np.uint8))[:R]
    hit = np.flatnonzero(K)
    perm = des_permutation(K.astype(bool), len(hit))
    bit_of_hit = np.empty(len(hit), np.int64)
    bit_of_hit[perm] = np.arange(len(hit)) % key.n_bits
    return hit, bit_of_hit


def carrier_bits(analysis: PaperAnalysis, key: AssetKey) -> tuple[np.ndarray, np.ndarray]:
    """Edge vertices and the bit each carries: its ES mapped to the closest hit bucket (step 3)."""
    hit, bit_of_hit = _hit_buckets(key)
    R = key.params["n_buckets"]
    carriers = np.flatnonzero(analysis.is_edge)
    pos = np.clip(analysis.es[carriers] / key.params["es_max"], 0, 1) * R - 0.5
    j = (
        np.clip(np.searchsorted(hit, pos), 1, len(hit) - 1)
        if len(hit) > 1
        else np.zeros(len(carriers), np.int64)
    )
    if len(hit) > 1:
        left_closer = np.abs(hit[j - 1] - pos) <= np.abs(hit[j] - pos)
        j = np.where(left_closer, j - 1, j)
    return carriers, bit_of_hit[j]


def smallest_move(a1, b1, a2, b2, target_sign, alpha) -> np.ndarray:
    """Smallest |beta| with s (|a1 + b1 beta| - |a2 + b2 beta|) >= alpha, vectorised; NaN if none.

    ``H_l(v + beta nbar) = a_l + b_l beta`` is linear in beta (docs/PAPER.md after eq. 26), so each
    of the four sign patterns gives a candidate in closed form; this replaces the paper's eqs.
    (24), (26),
    which divide by zero when p1 = p2 or n1 = n2.
    """
    best = np.full(np.shape(a1), np.nan)
    goal = target_sign * alpha
    for s1 in (-1.0, 1.0):
        for s2 in (-1.0, 1.0):
            denom = s1 * b1 - s2 * b2
            with np.errstate(invalid="ignore", divide="ignore"):
                beta = (goal - s1 * a1 + s2 * a2) / denom
            ok = np.isfinite(beta)
            ok &= s1 * (a1 + b1 * beta) >= -1e-12
            ok &= s2 * (a2 + b2 * beta) >= -1e-12
            better = ok & (np.isnan(best) | (np.abs(beta) < np.abs(best)))
            best = np.where(better, beta, best)
    return best


def create_key(
    analysis: Analysis,
    n_bits: int,
    secret: bytes,
    params: dict | None = None,
    target_snr_db: float = 0.0,
) -> AssetKey:
    """A key of the original: its ES range and bucket mask (the strength is searched per copy, so
    ``target_snr_db`` does not enter the key)."""
    return AssetKey(secret, PROFILE, n_bits, key_params(_own(analysis), n_bits, params))


def embed(
    analysis: Analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float
) -> EmbedResult:
    """Write ``bits`` at the largest alpha of condition (22) whose SNR meets the target: a
    bisection on log alpha (the SNR falls monotonically, up to embedding noise, as alpha grows);
    the smallest alpha of ``STRENGTH_RANGE`` if none does."""
    mine, key = _own(analysis), read_key(key)
    original = mine.mesh.vertices

    def attempt(alpha: float) -> tuple[np.ndarray, float]:
        V = mark(mine, key, bits, alpha)
        return V, snr_db(original, V)

    lo, hi = STRENGTH_RANGE
    best = None
    for _ in range(STRENGTH_STEPS):
        mid = float(np.sqrt(lo * hi))
        V, s = attempt(mid)
        if s >= target_snr_db:
            best = (V, s, mid)
            lo = mid
        else:
            hi = mid
    if best is None:
        V, s = attempt(STRENGTH_RANGE[0])
        best = (V, s, STRENGTH_RANGE[0])
    return EmbedResult(best[0], best[1], best[2])


def mark(analysis: PaperAnalysis, key: AssetKey, bits: np.ndarray, alpha: float) -> np.ndarray:
    """Move each carrier by the smallest step along nbar that meets (22), in ``passes`` rounds
    (the planes are refit between rounds, since neighbours' moves shift them)."""
    mesh = analysis.mesh
    current = analysis
    V = mesh.vertices.copy()
    for _ in range(int(key.params["passes"])):
        carriers, bit = carrier_bits(current, key)
        want = np.where(np.asarray(bits, bool)[bit], 1.0, -1.0)
        pl = current.planes
        v = V[carriers]
        nbar = current.normals_bar[carriers]
        h1, h2 = TwoPlanes(
            pl.n1[carriers],
            pl.n2[carriers],
            pl.d1[carriers],
            pl.d2[carriers],
            pl.scale[carriers],
            pl.valid[carriers],
        ).distances(v)
        d = np.abs(h1) - np.abs(h2)
        needs = want * d < alpha
        b1 = np.sum(pl.n1[carriers] * nbar, axis=1) / pl.scale[carriers]
        b2 = np.sum(pl.n2[carriers] * nbar, axis=1) / pl.scale[carriers]
        beta = smallest_move(h1, b1, h2, b2, want, alpha)
        move = needs & np.isfinite(beta)
        V[carriers[move]] += beta[move, None] * nbar[move]
        current = analyze(mesh.with_vertices(V), key.params)
    return V


def extract(analysis: Analysis, key: AssetKey) -> SoftBits:
    """Eq. (27): each edge vertex votes sign(|H1| - |H2|) for its bucket's bit; majority wins."""
    analysis, key = _own(analysis), read_key(key)
    carriers, bit = carrier_bits(analysis, key)
    h1, h2 = analysis.planes.distances(analysis.mesh.vertices)
    vote = (np.abs(h1) - np.abs(h2))[carriers] >= 0
    n = key.n_bits
    ones = np.bincount(bit, vote.astype(np.float64), n)
    total = np.bincount(bit, minlength=n).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(total > 0, (2 * ones - total) / np.sqrt(total), 0.0)
    return SoftBits(z=z, erased=total == 0, carriers=total.astype(np.int64))


def detect(
    analysis: Analysis,
    key: AssetKey,
    codewords: dict[str, np.ndarray],
    n_candidates: int,
    stop_below: float | None = None,
) -> dict[str, MatchScore]:
    """Every owner's score against the one read-out (one pose: ``stop_below`` has nothing to
    skip)."""
    soft = extract(analysis, key)
    return {owner: score(soft, bits, n_candidates) for owner, bits in codewords.items()}


def predict_omitted(soft: SoftBits, side: int | None = None) -> np.ndarray:
    """The paper's option: an omitted bit of a side x side binary image takes the majority of its
    4-neighbours that were read. Returns (n,) bool bits."""
    n = len(soft.z)
    side = side or int(round(np.sqrt(n)))
    bits = soft.bits.copy()
    if side * side != n:
        return bits
    img = np.where(soft.erased, 0.0, np.where(bits, 1.0, -1.0)).reshape(side, side)
    padded = np.pad(img, 1)
    neigh = padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:]
    guess = neigh.ravel() > 0
    return np.where(soft.erased, guess, bits)
