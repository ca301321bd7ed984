"""Vectorised parsing of whitespace-separated text (OBJ, ASCII PLY): numpy over the whole buffer.

Tokens, lines and keywords are found with byte-class passes over the whole buffer; integers are
parsed digit column by digit column; floats by Python's ``float`` on the token slices (exactly
what a line-by-line parser accepts, correctly rounded). Anything the fast path does not accept
raises :class:`NotPlain`, and the caller falls back to its exact line-by-line parser, which also
words the errors.
"""

from __future__ import annotations

import numpy as np

_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True  # bytes.split() and regex \s: \t \n \v \f \r space
_DIGIT = np.zeros(256, dtype=bool)
_DIGIT[48:58] = True
_SIGN = np.zeros(256, dtype=bool)
_SIGN[[43, 45]] = True
_DOT, _E, _e, _SLASH, _NEWLINE = 46, 69, 101, 47, 10


class NotPlain(Exception):
    """The buffer holds something the vectorised parser does not handle; use the exact one."""


def as_array(data: bytes) -> np.ndarray:
    """The bytes as a read-only uint8 array (no copy)."""
    return np.frombuffer(data, dtype=np.uint8)


def tokenize(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) int64 byte offsets of every run of non-whitespace bytes."""
    solid = (~_WHITESPACE[buf]).view(np.int8)
    edges = np.diff(solid, prepend=np.int8(0), append=np.int8(0))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def line_numbers(buf: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """0-based line of each token start (lines end at ``\\n``); ``starts`` must be sorted.

    A token opens a new line when a newline lies between it and the previous token, so one
    search per newline (not per token) marks them.
    """
    newlines = np.flatnonzero(buf == _NEWLINE)
    opens = np.bincount(np.searchsorted(starts, newlines), minlength=len(starts) + 1)
    return np.cumsum(opens[:-1])


def _any_in_span(positions: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per span [start, end): whether one of the sorted ``positions`` falls inside it."""
    if len(positions) == 0:
        return np.zeros(len(starts), dtype=bool)
    at = np.searchsorted(positions, starts)
    return (at < len(positions)) & (positions[np.minimum(at, len(positions) - 1)] < ends)


def parse_floats(data: bytes, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """float64 value of each span, parsed by Python's ``float`` (so exactly what the
    line-by-line parser accepts); :class:`NotPlain` if one is not a number."""
    try:
        values = [float(data[a:b]) for a, b in zip(starts.tolist(), ends.tolist(), strict=True)]
    except ValueError:
        raise NotPlain("not a number") from None
    return np.array(values, dtype=np.float64)


def parse_ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """int64 value of each span; :class:`NotPlain` unless each is ``[+-]digits`` (<= 18)."""
    if len(starts) == 0:
        return np.zeros(0, dtype=np.int64)
    sign = np.where(buf[starts] == ord("-"), -1, 1)
    begin = starts + (_SIGN[buf[starts]] & (ends > starts))
    lengths = ends - begin
    if lengths.min() < 1 or lengths.max() > 18:
        raise NotPlain("empty or long integer")
    value = np.zeros(len(starts), dtype=np.int64)
    last = len(buf) - 1
    for j in range(int(lengths.max())):
        inside = j < lengths
        digit = buf[np.minimum(begin + j, last)].astype(np.int64) - 48
        if np.any(inside & ((digit < 0) | (digit > 9))):
            raise NotPlain("not a plain integer")
        value = np.where(inside, value * 10 + digit, value)
    return sign * value


def decimal_places(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per number span: digits after the dot (>= 1), -1 for an integer, -2 otherwise.

    "Otherwise" is an exponent, ``nan``, ``inf`` or a dot with no digit after it: spans with
    no fixed-decimal text to imitate (``[+-]digits.digits`` and ``[+-]digits`` have one).
    Works on a (spans, longest) matrix of the spans' bytes, never on the whole buffer.
    """
    code = np.full(len(starts), -1, dtype=np.int64)
    if len(starts) == 0:
        return code
    lengths = ends - starts
    width = int(lengths.max())
    if width > 64:  # keeps the byte matrix small; such numbers go to the exact parser
        raise NotPlain("a very long number")
    column = np.arange(width)
    inside = column[None, :] < lengths[:, None]
    chars = buf[np.minimum(starts[:, None] + column[None, :], len(buf) - 1)]
    plain = _DIGIT | _SIGN
    plain[_DOT] = True
    odd = np.any(inside & ~plain[chars], axis=1)
    dot = inside & (chars == _DOT)
    has_dot = dot.any(axis=1)
    after = lengths - np.argmax(dot, axis=1) - 1
    code[has_dot] = after[has_dot]
    code[odd | (has_dot & (after == 0))] = -2
    return code


def first_slash_or_end(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per span, the offset of its first ``/`` or its end (OBJ ``v/vt/vn`` corners)."""
    slashes = np.flatnonzero(buf == _SLASH)
    if len(slashes) == 0:
        return ends.copy()
    at = np.searchsorted(slashes, starts)
    candidate = slashes[np.minimum(at, len(slashes) - 1)]
    return np.where((at < len(slashes)) & (candidate < ends), candidate, ends)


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


def format_numbers(values: np.ndarray, decimals: np.ndarray) -> list[bytes]:
    """Text of each value: ``%.{d}f`` for ``decimals`` d >= 0, shortest ``repr`` for d < 0.

    One ``%`` call per distinct ``d`` formats all its values (C speed, Python's own rounding).
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    decimals = np.asarray(decimals).ravel()
    out = np.empty(len(values), dtype=object)
    for d in np.unique(decimals):
        where = np.flatnonzero(decimals == d)
        pattern = "%r\n" if d < 0 else f"%.{int(d)}f\n"
        text = (pattern * len(where)) % tuple(values[where].tolist())
        out[where] = text.encode("ascii").split(b"\n")[:-1]
    return out.tolist()


def splice(data: bytes, starts: np.ndarray, ends: np.ndarray, texts: list[bytes]) -> bytes:
    """``data`` with the sorted, disjoint spans [starts, ends) replaced by ``texts``."""
    if len(starts) == 0:
        return data
    cuts_from = [0, *ends.tolist()]
    cuts_to = [*starts.tolist(), len(data)]
    pieces: list[bytes] = [b""] * (2 * len(texts) + 1)
    pieces[0::2] = [data[a:b] for a, b in zip(cuts_from, cuts_to, strict=True)]
    pieces[1::2] = texts
    return b"".join(pieces)
