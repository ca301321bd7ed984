"""Vectorised parsing of whitespace-separated text (OBJ, ASCII PLY): numpy over the whole buffer.

Tokens, lines and keywords are found with byte-class passes over the whole buffer; numbers are
parsed digit column by digit column, floats then scaled by a power of ten in one correctly
rounded step (so each equals Python's ``float`` of its text; the few spans that step cannot
settle exactly are given to ``float``). Anything the fast path does not accept raises
:class:`NotPlain`, and the caller falls back to its exact line-by-line parser, which also words
the errors.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

_NEWLINE = 10


class NotPlain(Exception):
    """The buffer holds something the vectorised parser does not handle; use the exact one."""


def as_array(data: bytes) -> np.ndarray:
    """The bytes as a read-only uint8 array (no copy)."""
    return np.frombuffer(data, dtype=np.uint8)


def blank_bytes(buf: np.ndarray) -> np.ndarray:
    """Per byte: whether it is whitespace (compares: numpy's lookup in a 256-entry table is far
    slower over a large buffer)."""
    blank = (buf - np.uint8(9)) < 5  # \t \n \v \f \r
    blank |= buf == 32
    return blank


def tokenize(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) int64 byte offsets of every run of non-whitespace bytes."""
    if len(buf) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    blank = blank_bytes(buf)
    change = np.empty(len(buf) + 1, dtype=bool)  # change[i]: byte i - 1 and byte i differ
    change[0], change[-1] = not blank[0], not blank[-1]  # the buffer's edges count as blank
    np.not_equal(blank[1:], blank[:-1], out=change[1:-1])
    edges = np.flatnonzero(change).astype(np.int64, copy=False)  # starts and ends, alternating
    return edges[0::2], edges[1::2]


def _any_in_span(positions: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per span [start, end): whether one of the sorted ``positions`` falls inside it."""
    if len(positions) == 0:
        return np.zeros(len(starts), dtype=bool)
    at = np.searchsorted(positions, starts)
    return (at < len(positions)) & (positions[np.minimum(at, len(positions) - 1)] < ends)


_CHUNK = 1 << 15  # spans per pass: the column arrays stay in cache
_MAX_DIGITS = 19  # a uint64 holds any 19-digit decimal
_MAX_WIDTH = 40  # longer number texts go to float()
_MAX_POWER = 27  # 10**27 = 5**27 * 2**27 and 5**27 < 2**63: exact in an x87 long double
_LONG_DOUBLE = np.finfo(np.longdouble).nmant >= 63
_POW10_LONG = np.ones(_MAX_POWER + 1, dtype=np.longdouble)
for _k in range(1, _MAX_POWER + 1):
    _POW10_LONG[_k] = _POW10_LONG[_k - 1] * 10  # exact products, never via a float64
_POW10 = np.array([10.0**k for k in range(23)])  # exact doubles (5**22 < 2**53)


def _chunks(n: int):
    return (slice(k, min(k + _CHUNK, n)) for k in range(0, n, _CHUNK))


def _decimal_digits(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """Per span: (digits as uint64, digit count, digits after the dot, dots, plain, negative)
    where plain spans are ``[+-]? digits [. digits]`` with at least one digit and at most 19
    after the leading zeros (``5.`` and ``.5`` included), no longer than 40 bytes."""
    n = len(starts)
    first = np.take(buf, starts, mode="clip")  # an empty span (an exponent's) is never plain
    neg = first == 45
    signed = neg | (first == 43)
    begin = starts + signed
    rest = ends - begin
    digits = np.zeros(n, dtype=np.uint64)
    count = np.zeros(n, dtype=np.int64)
    significant = np.zeros(n, dtype=np.int64)
    after = np.zeros(n, dtype=np.int64)
    dots = np.zeros(n, dtype=np.int64)
    seen = np.zeros(n, dtype=bool)
    ten = np.uint64(10)
    for j in range(min(int(rest.max(initial=0)), _MAX_WIDTH)):
        inside = j < rest
        c = np.take(buf, begin + j, mode="clip")
        d = c - np.uint8(48)
        is_digit = (d < 10) & inside
        digits = np.where(is_digit, digits * ten + d, digits)
        count += is_digit
        significant += is_digit & (digits > 0)
        after += is_digit & seen
        dot = (c == 46) & inside
        dots += dot
        seen |= dot
    plain = (count + dots == rest) & (dots <= 1) & (count >= 1) & (significant <= _MAX_DIGITS)
    return digits, count, after, dots, plain, neg


def _scaled(digits: np.ndarray, power: np.ndarray, neg: np.ndarray):
    """(values, exact) of ``+-digits * 10**power``, correctly rounded where exact is True.

    With an x87 long double the product is rounded once to 64 bits, then to 53: that can only
    differ from one rounding when the 64-bit result sits exactly on a midpoint between two
    doubles, which is flagged (the caller parses those spans with Python's ``float``).
    Without one, only Clinger's fast path (digits <= 2**53, |power| <= 22) is exact.
    """
    exact = np.abs(power) <= _MAX_POWER
    p = np.clip(power, -_MAX_POWER, _MAX_POWER)
    if _LONG_DOUBLE:
        wide = digits.astype(np.longdouble)
        wide = np.where(p < 0, wide / _POW10_LONG[-np.minimum(p, 0)],
                        wide * _POW10_LONG[np.maximum(p, 0)])  # fmt: skip
        values = wide.astype(np.float64)
        rest = np.abs((wide - values).astype(np.float64))
        size = np.abs(values)
        ulp = np.minimum(np.spacing(size), size - np.nextafter(size, 0))
        exact &= ~((2 * rest >= ulp) & (rest > 0))
    else:
        exact &= (digits <= np.uint64(2**53)) & (np.abs(power) <= 22)
        q = np.clip(power, -22, 22)
        base = digits.astype(np.float64)
        values = np.where(q < 0, base / _POW10[-np.minimum(q, 0)], base * _POW10[np.maximum(q, 0)])
    np.negative(values, out=values, where=neg)
    return values, exact


def _exponent_floats(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """(values, exact) for ``mantissa (e|E) [+-]digits`` spans (at most 4 exponent digits)."""
    n = len(starts)
    at = np.full(n, -1, dtype=np.int64)
    for j in range(int((ends - starts).max(initial=0))):
        inside = starts + j < ends
        c = np.take(buf, starts + j, mode="clip") | np.uint8(32)
        at = np.where(inside & (c == ord("e")) & (at < 0), starts + j, at)
    has = at > starts
    mark = np.where(has, at, starts)
    digits, _, after, _, plain, neg = _decimal_digits(buf, starts, mark)
    e_digits, e_count, _, e_dots, e_plain, e_neg = _decimal_digits(buf, mark + 1, ends)
    ok = has & plain & e_plain & (e_dots == 0) & (e_count <= 4)
    exponent = np.where(e_neg, -1, 1) * np.where(ok, e_digits, 0).astype(np.int64)
    values, exact = _scaled(digits, exponent - after, neg)
    return values, exact & ok


def parse_numbers(
    data: bytes, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """float64 value of each span, exactly as Python's ``float`` parses the span, and its
    decimal places: digits after the dot (>= 1), -1 for an integer, -2 for anything with no
    fixed-decimal text to imitate (an exponent, ``nan``, ``5.``); :class:`NotPlain` if a span
    is not a number.

    Plain decimals (and those with an exponent) are parsed with numpy, digit column by digit
    column, then scaled by a power of ten in one correctly rounded step; the rare span that
    path cannot settle exactly (over 19 digits, ``nan``, ``1_0``...) goes to ``float``.
    """
    buf = as_array(data)
    n = len(starts)
    values = np.empty(n, dtype=np.float64)
    code = np.full(n, -2, dtype=np.int64)
    exact = np.zeros(n, dtype=bool)
    for part in _chunks(n):
        s, e = starts[part], ends[part]
        digits, _, after, dots, plain, neg = _decimal_digits(buf, s, e)
        v, ok = _scaled(digits, -after, neg)
        ok &= plain
        code[part] = np.where(plain, np.where(dots == 0, -1, np.where(after > 0, after, -2)), -2)
        other = np.flatnonzero(~ok)
        if len(other):
            v[other], ok[other] = _exponent_floats(buf, s[other], e[other])
        values[part], exact[part] = v, ok
    slow = np.flatnonzero(~exact)
    if len(slow):
        try:
            values[slow] = [float(data[a:b]) for a, b in zip(starts[slow].tolist(),
                                                             ends[slow].tolist(), strict=True)]
        except ValueError:
            raise NotPlain("not a number") from None
        code[slow] = [_decimal_code(data[a:b]) for a, b in zip(starts[slow].tolist(),
                                                              ends[slow].tolist(), strict=True)]
    return values, code


_PLAIN_DECIMAL = re.compile(rb"[+-]?\d*\.(\d+)")
_PLAIN_INTEGER = re.compile(rb"[+-]?\d+")


def _decimal_code(token: bytes) -> int:
    """The decimal places :func:`parse_numbers` gives one span (its slow path's)."""
    match = _PLAIN_DECIMAL.fullmatch(token)
    if match:
        return len(match.group(1))
    return -1 if _PLAIN_INTEGER.fullmatch(token) else -2


def parse_floats(data: bytes, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """float64 value of each span, exactly as Python's ``float`` parses it (so exactly what
    the line-by-line parser accepts); :class:`NotPlain` if one is not a number."""
    return parse_numbers(data, starts, ends)[0]


_U = np.uint64


def _eight_digit_ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """(values, ok) for spans ``[+-]`` and 1 to 8 digits, eight bytes at a time: each span's
    last eight bytes as one little-endian word, the bytes before it set to ``'0'``, checked to
    be digits and combined in three multiplications (the SWAR method of simdjson/fast_float).
    """
    words = np.ndarray((len(buf) - 7,), dtype="<u8", buffer=buf, strides=(1,))
    first = buf[starts]
    neg = first == 45
    length = ends - starts - (neg | (first == 43))
    ok = (length >= 1) & (length <= 8) & (ends >= 8)
    w = words[np.where(ok, ends - 8, 0)]
    low = (_U(1) << ((8 - np.clip(length, 1, 8)) * 8).astype(np.uint64)) - _U(1)
    w = (w & ~low) | (_U(0x3030303030303030) & low)
    ok &= ((w + _U(0x4646464646464646)) | (w - _U(0x3030303030303030))) & _U(
        0x8080808080808080) == 0  # fmt: skip
    w = ((w & _U(0x0F0F0F0F0F0F0F0F)) * _U(2561)) >> _U(8)
    w = ((w & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    w = ((w & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)
    values = w.astype(np.int64)
    return np.where(neg, -values, values), ok


def _column_ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    first = buf[starts]
    begin = starts + ((first == 43) | (first == 45))
    lengths = ends - begin
    if lengths.min() < 1 or lengths.max() > 18:
        raise NotPlain("empty or long integer")
    value = np.zeros(len(starts), dtype=np.int64)
    for j in range(int(lengths.max())):
        inside = j < lengths
        digit = np.take(buf, begin + j, mode="clip").astype(np.int64) - 48
        if np.any(inside & ((digit < 0) | (digit > 9))):
            raise NotPlain("not a plain integer")
        value = np.where(inside, value * 10 + digit, value)
    return np.where(first == 45, -value, value)


def parse_ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """int64 value of each span; :class:`NotPlain` unless each is ``[+-]digits`` (<= 18).

    Spans of up to 8 digits are read eight bytes at a time; longer ones (and any the word
    check refuses) digit column by digit column, which also refuses what is not an integer.
    """
    if len(starts) == 0:
        return np.zeros(0, dtype=np.int64)
    out = np.empty(len(starts), dtype=np.int64)
    for part in _chunks(len(starts)):
        s, e = starts[part], ends[part]
        if len(buf) >= 8:
            values, ok = _eight_digit_ints(buf, s, e)
            rest = np.flatnonzero(~ok)
            if len(rest):
                values[rest] = _column_ints(buf, s[rest], e[rest])
        else:
            values = _column_ints(buf, s, e)
        out[part] = values
    return out


def first_slash_or_end(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per span, the offset of its first ``/`` or its end (OBJ ``v/vt/vn`` corners), by a
    compiled scan of each span (numpy's search of every slash in the buffer took 0.4-0.7 s on
    a 130 MB OBJ)."""
    from meshmark.plugins.formats import text_kernels

    return text_kernels.first_slash_or_end(
        _ro(buf), _ro(np.asarray(starts, dtype=np.int64)), _ro(np.asarray(ends, dtype=np.int64))
    )


def ramp(lengths: np.ndarray) -> np.ndarray:
    """0, 1, ..., k-1 for each k in ``lengths``, back to back."""
    lengths = np.asarray(lengths, dtype=np.int64)
    return np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)


def line_bounds(
    buf: np.ndarray, starts: np.ndarray, offset: int = 0, lines: int | None = None
) -> np.ndarray:
    """Token index of each line's first token (lines end at ``\\n``, the first starts at
    ``offset``), then one past the last line's: line k holds tokens ``bounds[k]`` to
    ``bounds[k + 1] - 1``. With ``lines``, only that many lines (missing ones are empty)."""
    newlines = np.flatnonzero(buf[offset:] == _NEWLINE) + (offset + 1)
    line_starts = np.concatenate([[offset], newlines])
    if lines is not None:
        line_starts = line_starts[: lines + 1]
    bounds = np.searchsorted(starts, line_starts)
    if lines is not None and len(bounds) < lines + 1:
        bounds = np.concatenate([bounds, np.full(lines + 1 - len(bounds), len(starts))])
    elif lines is None:
        bounds = np.concatenate([bounds, [len(starts)]])
    return bounds


def fan_triangles(corners: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(t, 3) fan triangles ``(p0, p_i, p_i+1)`` of polygons stored back to back in ``corners``.

    Polygons with fewer than 3 corners give none; order is polygon by polygon, as
    :func:`~meshmark.plugins.formats.base.triangulate_fan` gives them.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if len(lengths) and np.all(lengths == 3):
        return corners.reshape(-1, 3)
    counts = np.maximum(lengths - 2, 0)
    offsets = np.cumsum(lengths) - lengths
    polygon = np.repeat(np.arange(len(lengths)), counts)
    step = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    base = offsets[polygon]
    return np.column_stack(
        [corners[base], corners[base + step + 1], corners[base + step + 2]]
    ).astype(np.int64)


@dataclass(frozen=True)
class Texts:
    """Many short texts in one buffer: text ``i`` is ``blob[starts[i]:ends[i]]``."""

    blob: bytes
    starts: np.ndarray
    ends: np.ndarray

    def __len__(self) -> int:
        return len(self.starts)

    def tolist(self) -> list[bytes]:
        """Each text as its own bytes (for tests and small uses)."""
        return [self.blob[a:b] for a, b in zip(self.starts.tolist(), self.ends.tolist(),
                                                 strict=True)]  # fmt: skip


def format_texts(values: np.ndarray, pattern: str) -> Texts:
    """``pattern % value`` of every value (one ``%`` call: C speed, Python's own rounding)."""
    values = np.asarray(values).ravel()
    blob = ((pattern + "\n") * len(values) % tuple(values.tolist())).encode("ascii")
    ends = np.flatnonzero(as_array(blob) == _NEWLINE)
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64) if len(ends) else ends
    return Texts(blob, starts, ends)


def join_texts(parts: list[tuple[np.ndarray, Texts]], n: int) -> Texts:
    """One :class:`Texts` of ``n`` texts from parts, each filling the given positions."""
    starts = np.zeros(n, dtype=np.int64)
    ends = np.zeros(n, dtype=np.int64)
    offset = 0
    for where, texts in parts:
        starts[where] = texts.starts + offset
        ends[where] = texts.ends + offset
        offset += len(texts.blob)
    return Texts(b"".join(texts.blob for _, texts in parts), starts, ends)


def format_numbers(values: np.ndarray, decimals: np.ndarray) -> Texts:
    """Text of each value: ``%.{d}f`` for ``decimals`` d >= 0, shortest ``repr`` for d < 0.

    Fixed decimals are printed by a compiled loop (:func:`.text_kernels.fixed_texts`: Python's
    own digits); the values it leaves, and the ``repr`` ones, by ``%``.
    """
    from meshmark.plugins.formats import text_kernels

    values = np.asarray(values, dtype=np.float64).ravel()
    decimals = np.asarray(decimals, dtype=np.int64).ravel()
    buffer, ends, ok = text_kernels.fixed_texts(_ro(values), _ro(decimals), text_kernels.POW10)
    compiled = np.flatnonzero(ok)
    parts = [(compiled, Texts(buffer.tobytes(), (ends - _text_lengths(ends))[compiled],
                              ends[compiled]))]  # fmt: skip
    rest = np.flatnonzero(~ok)
    for d in np.unique(decimals[rest]):
        where = rest[decimals[rest] == d]
        parts.append((where, format_texts(values[where], "%r" if d < 0 else f"%.{int(d)}f")))
    return join_texts(parts, len(values))


def _text_lengths(ends: np.ndarray) -> np.ndarray:
    """Lengths of texts written back to back that end at ``ends``."""
    return np.diff(ends, prepend=0)


def _ro(a: np.ndarray) -> np.ndarray:
    """``a`` as a read-only C-contiguous array: the compiled loops see one type."""
    a = np.ascontiguousarray(a)
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def splice(data: bytes, starts: np.ndarray, ends: np.ndarray, texts: Texts) -> bytes:
    """``data`` with the sorted, disjoint spans [starts, ends) replaced by ``texts``."""
    if len(starts) == 0:
        return data
    return splice_array(data, starts, ends, texts).tobytes()


def splice_array(data: bytes, starts: np.ndarray, ends: np.ndarray, texts: Texts) -> np.ndarray:
    """:func:`splice` as a uint8 array (for a writer: no copy into ``bytes``), copied segment by
    segment (kept bytes, new text, kept bytes...) by a compiled loop."""
    from meshmark.plugins.formats import text_kernels

    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    if len(starts) and (np.any(ends < starts) or np.any(starts[1:] < ends[:-1])
                        or starts[0] < 0 or ends[-1] > len(data)):  # fmt: skip
        raise ValueError("spans must be sorted and disjoint")
    return text_kernels.splice_into(
        as_array(data), _ro(starts), _ro(ends), as_array(texts.blob),
        _ro(np.asarray(texts.starts, dtype=np.int64)), _ro(np.asarray(texts.ends, dtype=np.int64)),
    )
