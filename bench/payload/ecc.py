"""A blind, soft-decodable payload for 64 channel bits: serial + CRC-16, rate-1/2 K = 7
convolutional code (generators 171 / 133 octal, the NASA/CCSDS pair, d_free = 10), terminated with
6 tail bits, XOR-scrambled with a keyed PRF mask; soft-decision Viterbi decoder in numpy.

    info   = serial (SERIAL_BITS, MSB first) | CRC-16/CCITT of the serial | 6 zero tail bits
    coded  = conv_encode(info)                          # 2 x 32 = 64 bits
    sent   = coded XOR prf_bits(secret, MASK_LABEL, 64)  # balanced, owner-unlinkable channel bits

Decoding takes the extractor's z-values (sign = bit, z > 0 reads 1; |z| = confidence; erased bits
0), undoes the mask by flipping the signs of the masked positions, and finds the trellis path of
maximum correlation sum_j z_j (2 c_j - 1), i.e. the maximum-likelihood info sequence for Gaussian
soft values, over all 2^26 terminated sequences (not only the registered serials). The CRC then
accepts or rejects it.
"""

from __future__ import annotations

import numpy as np

SERIAL_BITS = 10  # 1000 registered owners < 1024
CRC_BITS = 16
CRC_POLY = 0x1021  # CRC-16/CCITT
CRC_INIT = 0xFFFF
K = 7  # constraint length
MEMORY = K - 1
N_STATES = 1 << MEMORY  # 64
GENERATORS = (0o171, 0o133)
INFO_BITS = SERIAL_BITS + CRC_BITS  # 26
STEPS = INFO_BITS + MEMORY  # 32 trellis steps
CODED_BITS = 2 * STEPS  # 64
MASK_LABEL = "payload:ecc-mask"


def _parity(x: np.ndarray) -> np.ndarray:
    return (np.bitwise_count(np.asarray(x, np.uint64)) & 1).astype(np.uint8)


# Trellis. State s = the previous 6 inputs, the newest in bit 5. With input u the 7-bit register is
# r = (u << 6) | s (the generators' MSB taps the current input), the outputs are the parities of
# r & g, and the next state is r >> 1 = (u << 5) | (s >> 1). Seen from a next state ns: its input
# is u = ns >> 5 and its two predecessors are ((ns & 31) << 1) | b, b = the input that falls off.
_NS = np.arange(N_STATES)
PREV = (((_NS & 31) << 1)[:, None] | np.arange(2)[None, :]).astype(np.int64)  # (64, 2)
_REG = ((_NS >> 5) << 6)[:, None] | PREV  # (64, 2) register of each transition
OUT = np.stack([_parity(_REG & g) for g in GENERATORS], axis=-1)  # (64, 2, 2) coded bits
OUT_CODE = (2 * OUT[..., 0] + OUT[..., 1]).astype(np.int64)  # (64, 2) output pair as 0..3
# correlation of a pair of z-values with the output pair 0..3 (bit 1 -> +1: z > 0 reads 1)
PAIR_SIGN = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
INPUT_ONE = (_NS >> 5) == 1  # next states reached with input 1 (forbidden in the tail)


def crc16(bits: np.ndarray) -> np.ndarray:
    """(..., CRC_BITS) uint8 CRC-16/CCITT (MSB first) of the bit rows ``bits`` (..., m)."""
    bits = np.asarray(bits, np.uint8)
    reg = np.full(bits.shape[:-1], CRC_INIT, np.int64)
    for j in range(bits.shape[-1]):
        top = ((reg >> 15) & 1) ^ bits[..., j]
        reg = ((reg << 1) & 0xFFFF) ^ np.where(top == 1, CRC_POLY, 0)
    shifts = np.arange(CRC_BITS - 1, -1, -1)
    return ((reg[..., None] >> shifts) & 1).astype(np.uint8)


def serial_bits(serials) -> np.ndarray:
    """(..., SERIAL_BITS) uint8, MSB first."""
    s = np.asarray(serials, np.int64)
    shifts = np.arange(SERIAL_BITS - 1, -1, -1)
    return ((s[..., None] >> shifts) & 1).astype(np.uint8)


def info_bits(serials) -> np.ndarray:
    """(..., STEPS) uint8: serial | CRC | zero tail."""
    sb = serial_bits(serials)
    tail = np.zeros(sb.shape[:-1] + (MEMORY,), np.uint8)
    return np.concatenate([sb, crc16(sb), tail], axis=-1)


def conv_encode(info: np.ndarray) -> np.ndarray:
    """(..., 2 * steps) uint8 coded bits of the info rows (..., steps), from state 0."""
    info = np.asarray(info, np.int64)
    state = np.zeros(info.shape[:-1], np.int64)
    out = []
    for t in range(info.shape[-1]):
        reg = (info[..., t] << 6) | state
        out += [_parity(reg & g) for g in GENERATORS]
        state = reg >> 1
    return np.stack(out, axis=-1).astype(np.uint8)


def codewords(serials, mask: np.ndarray) -> np.ndarray:
    """(..., 64) bool channel codewords of ``serials`` under the keyed ``mask``."""
    return conv_encode(info_bits(serials)).astype(bool) ^ np.asarray(mask, bool)


def viterbi(z: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Soft-decision Viterbi decoding of rows of channel z-values.

    ``z`` (B, 64) or (64,) float (0 for erased bits: no evidence either way); ``mask`` (64,) bool.
    Returns (info (B, STEPS) uint8 of the maximum-correlation terminated path, its metric (B,)
    = sum_j z_j (2 c_j - 1) over the path's channel bits c). Vectorised over rows and the 64 states.
    """
    z = np.atleast_2d(np.asarray(z, np.float64))
    B = z.shape[0]
    zc = np.where(np.asarray(mask, bool), -z, z)  # in the coded (unmasked) domain
    metric = np.full((B, N_STATES), -np.inf)
    metric[:, 0] = 0.0
    choice = np.empty((STEPS, B, N_STATES), np.uint8)
    for t in range(STEPS):
        branch = zc[:, 2 * t : 2 * t + 2] @ PAIR_SIGN.T  # (B, 4): the 4 possible outputs
        c0 = metric[:, PREV[:, 0]] + branch[:, OUT_CODE[:, 0]]  # (B, 64) via predecessor b = 0
        c1 = metric[:, PREV[:, 1]] + branch[:, OUT_CODE[:, 1]]  # via b = 1
        b = c1 > c0
        metric = np.where(b, c1, c0)
        if t >= INFO_BITS:  # tail: only zero inputs
            metric[:, INPUT_ONE] = -np.inf
        choice[t] = b
    state = np.zeros(B, np.int64)  # terminated in state 0
    rows = np.arange(B)
    info = np.empty((B, STEPS), np.uint8)
    for t in range(STEPS - 1, -1, -1):
        info[:, t] = state >> 5
        state = PREV[state, choice[t, rows, state]]
    return info, metric[:, 0]


def decode(z: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of z -> (serial (B,) int64, crc_ok (B,) bool, path metric (B,))."""
    info, metric = viterbi(z, mask)
    sb = info[:, :SERIAL_BITS]
    crc_ok = np.all(crc16(sb) == info[:, SERIAL_BITS:INFO_BITS], axis=1)
    serial = sb.astype(np.int64) @ (1 << np.arange(SERIAL_BITS - 1, -1, -1))
    return serial, crc_ok, metric


def self_test(seed: int = 0) -> list[str]:
    """Checks of the encoder and decoder; returns the failures (empty = all passed)."""
    rng = np.random.default_rng(seed)
    fails: list[str] = []
    mask = rng.random(CODED_BITS) < 0.5
    serials = rng.integers(0, 1 << SERIAL_BITS, 200)
    cw = codewords(serials, mask)  # (200, 64)
    z_clean = np.where(cw, 1.0, -1.0)
    # 1. the trellis tables agree with the encoder: clean codewords decode exactly
    s, ok, m = decode(z_clean, mask)
    if not (np.array_equal(s, serials) and ok.all() and np.allclose(m, CODED_BITS)):
        fails.append("clean codewords do not decode to their serials")
    # 2. d_free = 10: any 4 hard errors are corrected; 9 erasures too (d - 1)
    for n_flip, n_erase in ((1, 0), (2, 0), (3, 0), (4, 0), (0, 9), (2, 5)):
        z = z_clean.copy()
        for i in range(len(z)):
            pos = rng.permutation(CODED_BITS)
            z[i, pos[:n_flip]] *= -1.0
            z[i, pos[n_flip : n_flip + n_erase]] = 0.0
        s, ok, _ = decode(z, mask)
        if not (np.array_equal(s, serials) and ok.all()):
            bad = int(np.count_nonzero(s != serials))
            fails.append(f"{n_flip} flips + {n_erase} erasures: {bad}/{len(z)} rows wrong")
    # 3. soft decisions: 8 wrong but unconfident bits (|z| = 0.2, twice what a hard decoder
    # corrects) are outvoted by the confident ones: a rival path differs in >= 10 bits, so in
    # >= 2 confident ones (-2) against <= 8 weak ones (+1.6)
    z = z_clean.copy()
    for i in range(len(z)):
        z[i, rng.permutation(CODED_BITS)[:8]] *= -0.2
    s, ok, _ = decode(z, mask)
    if not (np.array_equal(s, serials) and ok.all()):
        fails.append("8 weak flips not outvoted by the confident bits")
    # 4. Viterbi is ML over all terminated paths: its metric >= the best of the 1024 serials'
    # codeword correlations on noisy input, with equality when it returns one of them
    z = z_clean[:50] + rng.normal(0.0, 1.2, (50, CODED_BITS))
    info, metric = viterbi(z, mask)
    book = np.where(codewords(np.arange(1 << SERIAL_BITS), mask), 1.0, -1.0)  # (1024, 64)
    corr = z @ book.T
    s, ok, _ = decode(z, mask)
    best = corr.max(axis=1)
    if np.any(metric < best - 1e-9):
        fails.append("Viterbi metric below an exhaustive codebook correlation")
    own = corr[np.arange(50), s]
    if np.any(ok & ~np.isclose(own, metric)):
        fails.append("Viterbi metric differs from its decoded codeword's correlation")
    re = conv_encode(info)
    re_corr = np.sum(np.where(re.astype(bool) ^ mask, 1.0, -1.0) * z, axis=1)
    if not np.allclose(re_corr, metric):
        fails.append("re-encoded Viterbi path does not have the reported metric")
    return fails
