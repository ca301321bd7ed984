"""Keyed pseudo-randomness under an asset's secret, and the owners' codewords.

A PRF built from HMAC-SHA256 (key derivation) and AES-256 in CTR mode (stream), under the asset's
256-bit secret. The ``paper`` profile's DES permutation and ES hash table live in
:mod:`meshmark.core.paper.hashing`.
"""

from __future__ import annotations

import hashlib
import hmac

import numpy as np
from Crypto.Cipher import AES

SECRET_BYTES = 32


def derive_key(secret: bytes, label: str) -> bytes:
    """A 256-bit sub-key for one purpose (``label``), so uses of the secret never collide."""
    return hmac.new(secret, label.encode("utf-8"), hashlib.sha256).digest()


def prf_bytes(secret: bytes, label: str, n_bytes: int) -> bytes:
    """``n_bytes`` pseudo-random bytes determined by (secret, label): AES-256-CTR keystream."""
    cipher = AES.new(derive_key(secret, label), AES.MODE_CTR, nonce=b"", initial_value=0)
    return cipher.encrypt(bytes(n_bytes))


def prf_uniform(secret: bytes, label: str, n: int) -> np.ndarray:
    """(n,) float64 uniform in [0, 1) from the PRF (53-bit resolution)."""
    raw = np.frombuffer(prf_bytes(secret, label, 8 * n), dtype="<u8")
    return (raw >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def prf_bits(secret: bytes, label: str, n: int) -> np.ndarray:
    """(n,) bool pseudo-random bits."""
    raw = np.frombuffer(prf_bytes(secret, label, (n + 7) // 8), dtype=np.uint8)
    return np.unpackbits(raw, bitorder="little")[:n].astype(bool)


def keyed_permutation(secret: bytes, label: str, n: int) -> np.ndarray:
    """(n,) int64 permutation of range(n) determined by (secret, label)."""
    raw = np.frombuffer(prf_bytes(secret, label, 8 * n), dtype="<u8")
    return np.argsort(raw, kind="stable").astype(np.int64)




def owner_codeword(secret: bytes, owner_id: str, n_bits: int) -> np.ndarray:
    """(n_bits,) bool: the fingerprint of one owner for one asset (a keyed PRF of the owner id).

    Codewords of different owners are independent uniform bits, which is what makes the binomial
    false-alarm probability of :mod:`meshmark.core.statistics` exact.
    """
    return prf_bits(secret, "owner:" + owner_id, n_bits)
