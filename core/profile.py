"""The interface every watermarking profile implements, and what its steps return.

A profile is a module (``meshmark.core.robust``, ``meshmark.core.paper``) that satisfies
:class:`Profile`; :mod:`meshmark.core.api` picks one by the analysis's or the key's ``profile``
name and calls it, never testing what kind of object it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.statistics import MatchScore, SoftBits


class Analysis(Protocol):
    """A profile's key-independent analysis of one mesh (the costly step: cache it)."""

    @property
    def profile(self) -> str:
        """Name of the profile that made it (and the only one that can read it)."""
        ...

    @property
    def mesh(self) -> Mesh:
        """The analysed mesh."""
        ...


@dataclass(frozen=True)
class EmbedResult:
    """``vertices`` (n, 3) marked positions; ``snr_db`` achieved (docs/PAPER.md eq. 29);
    ``strength`` the profile's strength parameter that achieved it."""

    vertices: np.ndarray
    snr_db: float
    strength: float


class Profile(Protocol):
    """One watermarking scheme: analysis, key, embedding, blind read-out and owner scores."""

    PROFILE: str  # the name keys and analyses carry

    def analyze(self, mesh: Mesh, params: dict | None = None) -> Analysis:
        """Key-independent analysis of ``mesh``."""
        ...

    def create_key(
        self,
        analysis: Analysis,
        n_bits: int,
        secret: bytes,
        params: dict | None,
        target_snr_db: float,
    ) -> AssetKey:
        """A new key under ``secret``: the original's synchronisation data (and, for a profile
        whose detector must know the strength, the strength of ``target_snr_db``)."""
        ...

    def embed(
        self, analysis: Analysis, key: AssetKey, bits: np.ndarray, target_snr_db: float
    ) -> EmbedResult:
        """Write ``bits`` (n_bits,) bool at an SNR of at least ``target_snr_db``."""
        ...

    def extract(self, analysis: Analysis, key: AssetKey) -> SoftBits:
        """Blind read-out: per-bit confidences and erasures."""
        ...

    def detect(
        self,
        analysis: Analysis,
        key: AssetKey,
        codewords: dict[str, np.ndarray],
        n_candidates: int,
        stop_below: float | None,
    ) -> dict[str, MatchScore]:
        """Every owner's score, Bonferroni-corrected for ``n_candidates`` (times whatever the
        profile tries per candidate)."""
        ...
