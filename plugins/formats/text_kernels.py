"""Compiled loops (numba) behind the text formats: fixed decimals, the splice, OBJ corners.

:func:`fixed_texts` prints ``%.{d}f`` of each value exactly as Python does (the exact binary value
times 10^d, rounded half to even, in 128-bit integer arithmetic), and flags the values it leaves
to Python (not finite, 2^52 or more in magnitude, d > 19, a result past 64 bits).
:func:`splice_into` copies the kept bytes and the new texts segment by segment. Both replace
numpy and ``%`` passes of a second or more each on a 550k-vertex OBJ (bench/speed/WHOLEPROC.md).
:func:`first_slash_or_end` finds each OBJ corner's vertex index. Imported where used.
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)
MAX_DECIMALS = 19  # 10^19 < 2^64
POW10 = np.array([10**k for k in range(MAX_DECIMALS + 1)], dtype=np.uint64)
WIDTH = 2 + 20 + MAX_DECIMALS  # sign, 20 integer digits, dot, decimals: any text it writes


@_jit
def _mul_128(m, p):
    """(hi, lo) of the 128-bit product of two uint64."""
    mask = np.uint64(0xFFFFFFFF)
    s32 = np.uint64(32)
    ml, mh = m & mask, m >> s32
    pl, ph = p & mask, p >> s32
    ll = ml * pl
    lh = ml * ph
    hl = mh * pl
    hh = mh * ph
    mid = (ll >> s32) + (lh & mask) + (hl & mask)
    lo = (ll & mask) | ((mid & mask) << s32)
    hi = hh + (lh >> s32) + (hl >> s32) + (mid >> s32)
    return hi, lo


@_jit
def _rounded(bits, d, pow10):
    """(ok, q): round-half-even of |x| * 10^d for the float64 with ``bits``; ok False where
    the value is left to Python."""
    zero = np.uint64(0)
    one = np.uint64(1)
    exponent = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    fraction = bits & np.uint64(0xFFFFFFFFFFFFF)
    if exponent == 0x7FF:
        return False, zero
    if exponent == 0:
        m = fraction
        e = np.int64(-1074)
    else:
        m = fraction | (one << np.uint64(52))
        e = exponent - 1075
    if m == zero:
        return True, zero
    if e >= 0:
        return False, zero
    s = -e  # N = m * 10^d, q = N / 2^s rounded
    if s >= 118:  # N < 2^117 <= 2^(s-1): below one half
        return True, zero
    hi, lo = _mul_128(m, pow10[d])
    if s < 64:
        us = np.uint64(s)
        if (hi >> us) != zero:
            return False, zero
        q = (lo >> us) | (hi << (np.uint64(64) - us))  # 1 <= s < 64
        r = lo & ((one << us) - one)
        half = one << (us - one)
        up = r > half or (r == half and (q & one) == one)
    else:
        t = np.uint64(s - 64)
        q = hi >> t
        rh = hi & ((one << t) - one)
        rl = lo
        if t == zero:
            hh, hl = zero, one << np.uint64(63)
        else:
            hh, hl = one << (t - one), zero
        up = rh > hh or (rh == hh and (rl > hl or (rl == hl and (q & one) == one)))
    if up:
        if q == np.uint64(0xFFFFFFFFFFFFFFFF):
            return False, zero
        q += one
    return True, q


@_jit
def fixed_texts(values, decimals, pow10):
    """(buffer, ends, ok): ``%.{d}f`` of each value written back to back (text i ends at
    ``ends[i]``), ok False for the values left to Python (their text is empty)."""
    n = values.shape[0]
    bits = values.view(np.uint64)
    out = np.empty(n * WIDTH, np.uint8)
    ends = np.empty(n, np.int64)
    ok = np.ones(n, np.bool_)
    digits = np.empty(20, np.uint8)
    o = 0
    ten = np.uint64(10)
    zero = np.uint64(0)
    for i in range(n):
        d = decimals[i]
        if d < 0 or d > MAX_DECIMALS:
            ok[i] = False
            ends[i] = o
            continue
        good, q = _rounded(bits[i], d, pow10)
        if not good:
            ok[i] = False
            ends[i] = o
            continue
        if bits[i] >> np.uint64(63):
            out[o] = 45  # '-': Python keeps the sign of -0.0 and of what rounds to 0
            o += 1
        p = pow10[d]
        whole = q // p
        part = q - whole * p
        k = 0
        while True:
            digits[k] = 48 + np.int64(whole % ten)
            whole //= ten
            k += 1
            if whole == zero:
                break
        for j in range(k):
            out[o] = digits[k - 1 - j]
            o += 1
        if d > 0:
            out[o] = 46
            o += 1
            for j in range(d):
                out[o + d - 1 - j] = 48 + np.int64(part % ten)
                part //= ten
            o += d
        ends[i] = o
    return out[:o], ends, ok


@_jit
def splice_into(data, starts, ends, blob, text_starts, text_ends):
    """``data`` with the sorted, disjoint spans [starts, ends) replaced by the texts, as a new
    uint8 array."""
    m = starts.shape[0]
    size = data.shape[0]
    for i in range(m):
        size += (text_ends[i] - text_starts[i]) - (ends[i] - starts[i])
    out = np.empty(size, np.uint8)
    at = 0
    o = 0
    for i in range(m):
        k = starts[i] - at
        out[o : o + k] = data[at : starts[i]]
        o += k
        k = text_ends[i] - text_starts[i]
        out[o : o + k] = blob[text_starts[i] : text_ends[i]]
        o += k
        at = ends[i]
    out[o:] = data[at:]
    return out


@_jit
def first_slash_or_end(buf, starts, ends):
    """Per span [start, end): the offset of its first ``/``, or its end."""
    out = np.empty(starts.shape[0], np.int64)
    for i in range(starts.shape[0]):
        j = starts[i]
        end = ends[i]
        while j < end and buf[j] != 47:
            j += 1
        out[i] = j
    return out
