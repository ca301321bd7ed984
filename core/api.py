"""The core's public API: one key-independent analysis, then cheap keyed steps on top of it.

    analysis = analyze(mesh)                    # once per file, whatever the key
    key = create_key(analysis, n_bits=256)      # once per asset, on the original
    marked = embed(analysis, key, bits, target_snr_db=60.0)
    soft = extract(analyze(suspect_mesh), key)  # blind: the key, never the original
    score(soft, owner_codeword(key.secret, owner_id, key.n_bits), n_candidates)

Two profiles, each a :class:`~meshmark.core.profile.Profile`: ``robust`` (default,
:mod:`meshmark.core.robust`) and ``paper`` (Kuo et al. 2009 as faithfully as the text allows,
:mod:`meshmark.core.paper`). Every call goes to the profile named by the analysis or the key.
"""

from __future__ import annotations

import numpy as np

from meshmark.core import paper, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.profile import Analysis, EmbedResult, Profile
from meshmark.core.statistics import MatchScore, SoftBits, score

PROFILES: dict[str, Profile] = {robust.PROFILE: robust, paper.PROFILE: paper}
DEFAULT_PROFILE = robust.PROFILE
DEFAULT_BITS = 64  # why not 128 or 256: bench/robustness/CODEWORD_LENGTH.md, docs/DESIGN.md
DEFAULT_SNR_DB = 60.0

__all__ = [
    "DEFAULT_BITS",
    "DEFAULT_PROFILE",
    "DEFAULT_SNR_DB",
    "PROFILES",
    "Analysis",
    "EmbedResult",
    "MatchScore",
    "Profile",
    "SoftBits",
    "analyze",
    "create_key",
    "detect",
    "embed",
    "extract",
    "score",
]


def profile_of(name: str) -> Profile:
    """The profile called ``name``; a clear refusal for a name this meshmark does not know."""
    try:
        return PROFILES[name]
    except KeyError:
        raise MeshmarkError(f"unknown profile {name!r} (known: {', '.join(PROFILES)})") from None


def analyze(mesh: Mesh, profile: str = DEFAULT_PROFILE, params: dict | None = None) -> Analysis:
    """Key-independent analysis of ``mesh`` for ``profile`` (cache it: it is the costly step)."""
    return profile_of(profile).analyze(mesh, params)


def create_key(
    analysis: Analysis,
    n_bits: int = DEFAULT_BITS,
    secret: bytes | None = None,
    params: dict | None = None,
    target_snr_db: float = DEFAULT_SNR_DB,
) -> AssetKey:
    """A new asset key for the analysis's profile: a fresh 256-bit secret (unless given) and the
    synchronisation data of the original.

    Profiles whose detector must know the strength (``robust`` with QIM) fix it here, from
    ``target_snr_db``, so every owner's copy of the asset is marked alike.
    """
    profile = profile_of(analysis.profile)
    return profile.create_key(
        analysis, n_bits, secret or AssetKey.new_secret(), params, target_snr_db
    )


def embed(
    analysis: Analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float = DEFAULT_SNR_DB
) -> EmbedResult:
    """Write ``bits`` (n_bits,) bool at the strongest setting whose SNR is at least the target."""
    bits = np.asarray(bits, bool)
    if bits.shape != (key.n_bits,):
        raise MeshmarkError(f"expected {key.n_bits} bits, got {bits.shape}")
    return profile_of(key.profile).embed(analysis, key, bits, target_snr_db)


def extract(analysis: Analysis, key: AssetKey) -> SoftBits:
    """Blind extraction: per-bit confidences and erasures."""
    return profile_of(key.profile).extract(analysis, key)


def detect(
    analysis: Analysis,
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
    return profile_of(key.profile).detect(analysis, key, codewords, n_candidates, stop_below)
