"""Quality and robustness measures (docs/PAPER.md eqs. 29 and 31), relative where units mislead.

The Hausdorff distance uses MeshLab's filter and therefore lives in
``meshmark.testing.meshlab_metrics``; this module stays pure numpy.
"""

from __future__ import annotations

import numpy as np


def snr_db(original: np.ndarray, marked: np.ndarray) -> float:
    """Eq. (29) with a centred numerator: 10 log10(sum |v - c|^2 / sum |v - v~|^2), in dB.

    ``original``, ``marked`` : (n, 3) float64, same vertex order. ``inf`` if nothing moved.
    """
    signal = np.sum((original - original.mean(axis=0)) ** 2)
    noise = np.sum((original - marked) ** 2)
    if noise == 0:
        return float("inf")
    return float(10.0 * np.log10(signal / noise))


def bounding_box_diagonal(vertices: np.ndarray) -> float:
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def rms_relative(original: np.ndarray, marked: np.ndarray) -> float:
    """RMS vertex displacement divided by the bounding-box diagonal of ``original``."""
    rms = np.sqrt(np.mean(np.sum((original - marked) ** 2, axis=1)))
    return float(rms / bounding_box_diagonal(original))


def bit_accuracy(
    embedded: np.ndarray, extracted: np.ndarray, erased: np.ndarray | None = None
) -> float:
    """Fraction of the ``embedded`` bits read back right; an erased bit counts as wrong."""
    right = np.asarray(embedded, bool) == np.asarray(extracted, bool)
    if erased is not None:
        right &= ~np.asarray(erased, bool)
    return float(np.mean(right))


def detection_ratio(carrier_bits: np.ndarray, carrier_votes: np.ndarray) -> float:
    """Eq. (31): D_w = 1 - (1/N_w) sum e_w(v_i), over the N_w carriers that voted.

    ``carrier_bits`` : (N_w,) bool bit each carrier was meant to carry; ``carrier_votes`` : (N_w,)
    bool what it voted. 0.0 when no carrier voted (nothing was detected).
    """
    if len(carrier_bits) == 0:
        return 0.0
    return float(np.mean(np.asarray(carrier_bits, bool) == np.asarray(carrier_votes, bool)))
