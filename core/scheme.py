"""The core's public API: one key-independent analysis, then cheap keyed steps on top of it.

    analysis = analyze(mesh)                    # once per file, whatever the key
    key = create_key(analysis, n_bits=256)      # once per asset, on the original
    marked = embed(analysis, key, bits, target_snr_db=60.0)
    soft = extract(analyze(suspect_mesh), key)  # blind: the key, never the original
    score(soft, owner_codeword(key.secret, owner_id, key.n_bits), n_candidates)

Two profiles: ``robust`` (default, :mod:`meshmark.core.robust`) and ``paper`` (Kuo et al. 2009 as
faithfully as the text allows, :mod:`meshmark.core.paper`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshmark.core import paper, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.metrics import snr_db
from meshmark.core.statistics import MatchScore, SoftBits, score

PROFILES = {"robust": robust, "paper": paper}
DEFAULT_PROFILE = "robust"
DEFAULT_BITS = 64  # fewer, larger cells per bit: what survives noise (bench/paper)
DEFAULT_SNR_DB = 60.0


@dataclass(frozen=True)
class EmbedResult:
    """``vertices`` (n, 3) marked positions; ``snr_db`` achieved (eq. 29); ``strength`` the
    profile's strength parameter that achieved it."""

    vertices: np.ndarray
    snr_db: float
    strength: float


def _module(profile: str):
    try:
        return PROFILES[profile]
    except KeyError:
        raise MeshmarkError(f"unknown profile {profile!r} (known: {', '.join(PROFILES)})") from None


def analyze(mesh: Mesh, profile: str = DEFAULT_PROFILE, params: dict | None = None):
    """Key-independent analysis of ``mesh`` for ``profile`` (cache it: it is the costly step)."""
    return _module(profile).analyze(mesh, params)


def create_key(
    analysis,
    n_bits: int = DEFAULT_BITS,
    secret: bytes | None = None,
    params: dict | None = None,
    target_snr_db: float = DEFAULT_SNR_DB,
) -> AssetKey:
    """A new asset key: a fresh 256-bit secret and the synchronisation data of the original.

    Profiles whose detector must know the strength (``robust`` with QIM) fix it here, from
    ``target_snr_db``, so every owner's copy of the asset is marked alike.
    """
    module = PROFILES["paper"] if isinstance(analysis, paper.PaperAnalysis) else PROFILES["robust"]
    sync = module.key_params(analysis, n_bits, params)
    key = AssetKey(secret or AssetKey.new_secret(), module.PROFILE, n_bits, sync)
    if hasattr(module, "calibrate_key"):
        key = module.calibrate_key(analysis, key, target_snr_db)
    return key


def embed(
    analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float = DEFAULT_SNR_DB
) -> EmbedResult:
    """Write ``bits`` (n_bits,) bool at the strongest setting whose SNR is at least the target."""
    bits = np.asarray(bits, bool)
    if bits.shape != (key.n_bits,):
        raise MeshmarkError(f"expected {key.n_bits} bits, got {bits.shape}")
    module = _module(key.profile)
    original = analysis.mesh.vertices

    def attempt(strength: float) -> tuple[np.ndarray, float]:
        V = module.embed(analysis, key, bits, strength)
        return V, snr_db(original, V)

    if "qim_step" in key.params:  # the strength is part of the key
        V, s = attempt(key.params["qim_step"])
        if s < target_snr_db:  # this owner's bits cost a little more than the calibration's
            shrink = 10.0 ** ((s - target_snr_db - 1e-3) / 20.0)  # 0.001 dB clear of rounding
            V = original + shrink * (V - original)
            s = snr_db(original, V)
        return EmbedResult(V, s, key.params["qim_step"])
    lo, hi = module.STRENGTH_RANGE
    best = None
    # bisection on log strength: SNR falls monotonically (up to embedding noise) as strength grows
    for _ in range(module.STRENGTH_STEPS):
        mid = float(np.sqrt(lo * hi))
        V, s = attempt(mid)
        if s >= target_snr_db:
            best = (V, s, mid)
            lo = mid
        else:
            hi = mid
    if best is None:
        V, s = attempt(module.STRENGTH_RANGE[0])
        best = (V, s, module.STRENGTH_RANGE[0])
    return EmbedResult(best[0], best[1], best[2])


def extract(analysis, key: AssetKey) -> SoftBits:
    """Blind extraction: per-bit confidences and erasures."""
    return _module(key.profile).extract(analysis, key)


def detect(
    analysis,
    key: AssetKey,
    codewords: dict[str, np.ndarray],
    n_candidates: int = 1,
    stop_below: float | None = None,
) -> dict[str, MatchScore]:
    """Score every candidate owner's codeword against what the key reads from ``analysis``.

    ``codewords`` maps owner id -> (n_bits,) bool (``hashing.owner_codeword``). ``n_candidates``
    is the total number of (asset, owner) pairs the caller tests, for the Bonferroni correction;
    a profile that tries several poses multiplies it by the poses it may try. ``stop_below``: a
    profile may stop trying poses once an owner's probability is at most this.
    """
    module = _module(key.profile)
    if hasattr(module, "detect"):
        return module.detect(analysis, key, codewords, n_candidates, stop_below)
    soft = module.extract(analysis, key)
    return {owner: score(soft, bits, n_candidates) for owner, bits in codewords.items()}
