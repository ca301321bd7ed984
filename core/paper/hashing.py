"""The paper's ES hash table and its DES permutation (docs/PAPER.md section 2).

The paper keys DES with a digest of the bucket mask K itself, which makes the "key" guessable from
the model: kept only so that the ``paper`` profile is the paper's scheme, never used by the default.
"""

from __future__ import annotations

import hashlib

import numpy as np
from Crypto.Cipher import DES


def des_permutation(bucket_mask: np.ndarray, n: int) -> np.ndarray:
    """The paper's permutation: DES keyed by a digest of the bucket mask K, over counters."""
    des_key = hashlib.sha256(np.packbits(bucket_mask.astype(np.uint8)).tobytes()).digest()[:8]
    cipher = DES.new(des_key, DES.MODE_ECB)
    counters = np.arange(n, dtype=">u8").tobytes()
    raw = np.frombuffer(cipher.encrypt(counters), dtype=">u8")
    return np.argsort(raw, kind="stable").astype(np.int64)


def bucket_index(es_normalised: np.ndarray, n_buckets: int) -> np.ndarray:
    """Closest of ``n_buckets`` uniform buckets over [0, 1] for each normalised ES (int64)."""
    idx = np.floor(np.clip(es_normalised, 0.0, 1.0) * n_buckets).astype(np.int64)
    return np.minimum(idx, n_buckets - 1)


def bucket_mask(buckets: np.ndarray, n_buckets: int) -> np.ndarray:
    """(n_buckets,) bool: K of the paper, True where some edge vertex falls in the bucket."""
    mask = np.zeros(n_buckets, dtype=bool)
    mask[buckets] = True
    return mask
