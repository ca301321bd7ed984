"""EXT_meshopt_compression / KHR_meshopt_compression: compressed bufferViews decoded on read, the
ones holding positions re-encoded on write (the ``meshopt`` package, meshoptimizer's codecs).

Decoding writes each compressed view's data where its bufferView says (``buffer``,
``byteOffset``): in a copy of that buffer, or in a zero-filled one when it is a placeholder with
no data (the usual fallback buffer). Accessors then read decoded data as from any buffer.

On write only the views whose decoded bytes changed are re-encoded, with the input's mode,
filter, stride, count and codec version, and checked by decoding them again; every other
compressed view keeps its bytes (its offset moves if an earlier stream changed length). A
fallback buffer that holds data gets the changed bytes too, so no uncompressed copy keeps the
old positions. EXPONENTIAL-filtered positions are re-quantised on each moved component's own
exponent (the input's grid); positions under the other filters cannot be written back.

A view's claimed size is bounded before anything is allocated: by the read limits, and by the
most a stream of its length can expand to under its codec (see :func:`_max_decoded`), so a short
stream cannot claim gigabytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import meshopt
import numpy as np

from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.safety import check_counts

EXT = "EXT_meshopt_compression"
KHR = "KHR_meshopt_compression"
NAMES = (EXT, KHR)
MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = {EXT: ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL"),
           KHR: ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL", "COLOR")}
ATTRIBUTE_HEADER = 0xA0  # first byte of an ATTRIBUTES stream: 0xa0 | codec version


@dataclass
class CompressedView:
    """One bufferView with a meshopt extension, as read."""

    index: int
    name: str  # EXT_ or KHR_meshopt_compression
    mode: str
    filter: str
    count: int
    stride: int
    version: int  # ATTRIBUTES codec version (header byte), kept on re-encoding


@dataclass
class MeshoptBuffers:
    """What writing needs: the buffers as stored and the compressed views."""

    stored: list[bytes]
    views: dict[int, CompressedView]
    placeholders: set[int]  # buffers with no data (written back as they were: no uri)
    targets: set[int]  # buffers compressed views decode into

    def holds(self, gltf: dict, accessor: int) -> bool:
        """True if accessor ``accessor`` reads a compressed view."""
        return gltf["accessors"][accessor].get("bufferView") in self.views


def used(gltf: dict) -> bool:
    """True if any bufferView carries a meshopt extension."""
    return any(
        isinstance(v, dict) and any(n in v.get("extensions", {}) for n in NAMES)
        for v in gltf.get("bufferViews", [])
    )


def decode(
    gltf: dict, stored: list[bytes], placeholders: set[int]
) -> tuple[list[bytes], MeshoptBuffers]:
    """Buffers with every compressed view decoded in place, and the state to write them back.

    ``placeholders`` are buffers without data (no uri, not the GLB BIN chunk); every view of
    one must be compressed.
    """
    views: dict[int, CompressedView] = {}
    streams: dict[int, bytes] = {}
    for index, view in enumerate(gltf.get("bufferViews", [])):
        found = [n for n in NAMES if n in view.get("extensions", {})]
        if not found:
            if view.get("buffer") in placeholders:
                raise CorruptFileError(
                    f"bufferView {index} is not compressed but its buffer "
                    f"{view.get('buffer')} has no data"
                )
            continue
        if len(found) > 1:
            raise CorruptFileError(f"bufferView {index} has both {EXT} and {KHR}")
        views[index], streams[index] = _parse(gltf, stored, placeholders, index, found[0])
    sources = {gltf["bufferViews"][i]["extensions"][cv.name]["buffer"] for i, cv in views.items()}
    logical = _targets(gltf, stored, placeholders, views, sources)
    for index, cv in views.items():
        view = gltf["bufferViews"][index]
        start = int(view.get("byteOffset", 0))
        data = _decode_stream(streams[index], cv, cv.filter)
        logical[view["buffer"]][start : start + len(data)] = data
    buffers = [bytes(b) if isinstance(b, bytearray) else b for b in logical]
    targets = {gltf["bufferViews"][i]["buffer"] for i in views}
    return buffers, MeshoptBuffers(list(stored), views, set(placeholders), targets)


def _int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise CorruptFileError(f"{what} is not a non-negative integer")
    return value


def _parse(
    gltf: dict, stored: list[bytes], placeholders: set[int], index: int, name: str
) -> tuple[CompressedView, bytes]:
    view = gltf["bufferViews"][index]
    ext = view["extensions"][name]
    where = f"bufferView {index} ({name})"
    if not isinstance(ext, dict):
        raise CorruptFileError(f"{where}: extension is not an object")
    mode, filt = ext.get("mode"), ext.get("filter", "NONE")
    if mode not in MODES:
        raise CorruptFileError(f"{where}: unknown mode {mode!r}")
    if filt not in FILTERS[name] or (mode != "ATTRIBUTES" and filt != "NONE"):
        raise CorruptFileError(f"{where}: filter {filt!r} is not allowed in mode {mode}")
    count = _int(ext.get("count"), f"{where}: count")
    stride = _int(ext.get("byteStride"), f"{where}: byteStride")
    source = _int(ext.get("buffer"), f"{where}: buffer")
    offset = _int(ext.get("byteOffset", 0), f"{where}: byteOffset")
    length = _int(ext.get("byteLength"), f"{where}: byteLength")
    _check_layout(view, where, mode, filt, count, stride)
    if source >= len(stored) or source in placeholders:
        raise CorruptFileError(f"{where}: compressed data buffer {source} has no data")
    stream = stored[source][offset : offset + length]
    if len(stream) != length:
        raise CorruptFileError(f"{where}: compressed data runs past the end of buffer {source}")
    if count * stride > _max_decoded(stream, mode):
        raise CorruptFileError(
            f"{where}: {length} compressed bytes cannot hold {count} elements of {stride} bytes"
        )
    if mode == "ATTRIBUTES":
        check_counts(count, 0)
    else:
        check_counts(0, count // 3)
    version = stream[0] & 0x0F if mode == "ATTRIBUTES" and stream else 0
    return CompressedView(index, name, mode, filt, count, stride, version), stream


def _check_layout(view: dict, where: str, mode: str, filt: str, count: int, stride: int) -> None:
    """The extension's layout rules (EXT_meshopt_compression, "JSON schema updates")."""
    if "byteStride" in view and view["byteStride"] != stride:
        raise CorruptFileError(f"{where}: byteStride differs from the bufferView's")
    if view.get("byteLength") != count * stride:
        raise CorruptFileError(f"{where}: bufferView byteLength is not count * byteStride")
    if mode == "ATTRIBUTES" and not (0 < stride <= 256 and stride % 4 == 0):
        raise CorruptFileError(f"{where}: ATTRIBUTES byteStride must be 4 to 256, in fours")
    if mode != "ATTRIBUTES" and stride not in (2, 4):
        raise CorruptFileError(f"{where}: {mode} byteStride must be 2 or 4")
    if mode == "TRIANGLES" and count % 3:
        raise CorruptFileError(f"{where}: TRIANGLES count is not a multiple of 3")
    if filt in ("OCTAHEDRAL", "COLOR") and stride not in (4, 8):
        raise CorruptFileError(f"{where}: {filt} byteStride must be 4 or 8")
    if filt == "QUATERNION" and stride != 8:
        raise CorruptFileError(f"{where}: QUATERNION byteStride must be 8")


def _max_decoded(stream: bytes, mode: str) -> int:
    """The most bytes a stream of this length can decode to (meshoptimizer's codecs).

    ATTRIBUTES: each block of at most 256 elements costs at least 1 header byte per 64 bytes of
    each byte channel in version 0, and 1 control byte per 4 channels (of at most 256 bytes
    each) in version 1. TRIANGLES: at least one code byte per triangle (12 bytes of 32-bit
    indices). INDICES: at least one byte per index (4 bytes).
    """
    n = len(stream)
    if mode == "ATTRIBUTES":
        version = stream[0] & 0x0F if n else 0
        return n * (64 if version == 0 else 1024)
    return n * (12 if mode == "TRIANGLES" else 4)


def _targets(
    gltf: dict,
    stored: list[bytes],
    placeholders: set[int],
    views: dict[int, CompressedView],
    sources: set[int],
) -> list[bytes | bytearray]:
    """Writable copies of the buffers compressed views decode into; others as they are.

    A buffer cannot be both (re-encoding would move what is decoded into it). A placeholder is
    allocated up to the end of its last view, and refused if that is far more than its views
    hold (its ``byteLength`` is only a claim).
    """
    logical: list[bytes | bytearray] = list(stored)
    ends: dict[int, int] = {}
    held: dict[int, int] = {}
    for index in views:
        view = gltf["bufferViews"][index]
        target = _int(view.get("buffer"), f"bufferView {index}: buffer")
        if target >= len(stored):
            raise CorruptFileError(f"bufferView {index} names missing buffer {target}")
        end = _int(view.get("byteOffset", 0), f"bufferView {index}: byteOffset") + int(
            view["byteLength"]
        )
        ends[target] = max(ends.get(target, 0), end)
        held[target] = held.get(target, 0) + int(view["byteLength"])
    for target, end in ends.items():
        if target in sources:
            raise UnsupportedFormatError(
                f"buffer {target} holds compressed streams and decoded views at once"
            )
        declared = gltf["buffers"][target].get("byteLength", 0)
        if not isinstance(declared, int) or end > declared:
            raise CorruptFileError(f"a compressed bufferView runs past the end of buffer {target}")
        if target in placeholders:
            if end > 2 * held[target] + 4096:
                raise UnsupportedFormatError(
                    f"fallback buffer {target}: its views fill {held[target]} of the {end} "
                    "bytes they span"
                )
            logical[target] = bytearray(end)
        else:
            if end > len(stored[target]):
                raise CorruptFileError(f"a compressed bufferView runs past buffer {target}")
            logical[target] = bytearray(stored[target])
    return logical


def _decode_stream(stream: bytes, cv: CompressedView, filt: str | None) -> bytes:
    if cv.count == 0:
        return b""
    try:
        decoded = meshopt.decode_gltf_buffer(stream, cv.count, cv.stride, cv.mode, filt)
    except (ValueError, RuntimeError) as err:
        raise CorruptFileError(
            f"bufferView {cv.index}: cannot decode {cv.name} data ({err})"
        ) from None
    return np.ascontiguousarray(decoded).tobytes()


# --- writing --------------------------------------------------------------------------------


def encode(
    gltf: dict, state: MeshoptBuffers, before: list[bytes], after: list[bytearray]
) -> list[bytearray]:
    """The buffers to store: compressed views whose decoded bytes changed, re-encoded.

    ``before``/``after`` are the decoded buffers as read and as edited (buffers no view decodes
    into are stored as they are in ``after``); ``after`` is updated to
    what a decoder will see (EXPONENTIAL re-quantisation), so min/max can follow it. The
    bufferView and extension offsets in ``gltf`` follow any change of stream length.
    """
    # A buffer no view decodes into is stored as edited (uncompressed positions, streams); one
    # with data that views decode into keeps its own bytes there (a fallback copy need not
    # equal the decoded data) and takes edits elsewhere (plain views beside them).
    stored = [bytearray(b) for b in after]
    for i in state.targets:
        if i in state.placeholders:
            stored[i] = bytearray(state.stored[i])
    for index in state.views:
        view = gltf["bufferViews"][index]
        target = view["buffer"]
        if target not in state.placeholders:
            start = int(view.get("byteOffset", 0))
            end = start + int(view["byteLength"])
            stored[target][start:end] = state.stored[target][start:end]
    for index in sorted(state.views):
        cv = state.views[index]
        view = gltf["bufferViews"][index]
        start, end = int(view.get("byteOffset", 0)), int(view.get("byteOffset", 0)) + int(
            view["byteLength"]
        )
        old, new = before[view["buffer"]][start:end], after[view["buffer"]][start:end]
        if bytes(old) == bytes(new):
            continue
        ext = view["extensions"][cv.name]
        stream = bytes(_slice(stored[ext["buffer"]], ext))
        encoded, decoded = _reencode(cv, stream, old, new)
        after[view["buffer"]][start:end] = decoded
        _splice(gltf, stored, ext, encoded)
        target = view["buffer"]
        if target not in state.placeholders and len(stored[target]) >= end:
            _patch(stored[target], start, old, decoded)
    return stored


def _slice(buffer: bytearray, ext: dict) -> bytearray:
    offset = int(ext.get("byteOffset", 0))
    return buffer[offset : offset + int(ext["byteLength"])]


def _reencode(cv: CompressedView, stream: bytes, old: bytes, new: bytes) -> tuple[bytes, bytes]:
    """(new stream, what it decodes to) for a view whose decoded bytes went from old to new."""
    where = f"bufferView {cv.index} ({cv.name})"
    if cv.mode != "ATTRIBUTES" or cv.filter not in ("NONE", "EXPONENTIAL"):
        raise UnsupportedFormatError(
            f"{where}: positions in mode {cv.mode} with filter {cv.filter} cannot be re-encoded"
        )
    rows = np.frombuffer(new, np.uint8).reshape(cv.count, cv.stride)
    if cv.filter == "EXPONENTIAL":
        raw = np.frombuffer(_decode_stream(stream, cv, None), "<i4").reshape(cv.count, -1)
        was = np.frombuffer(old, "<f4").reshape(cv.count, -1)
        rows = exponential_rows(raw, was, np.frombuffer(new, "<f4").reshape(cv.count, -1))
    encoded = meshopt.encode_gltf_buffer(np.ascontiguousarray(rows), "ATTRIBUTES", cv.version)
    decoded = _decode_stream(encoded, cv, cv.filter)
    if cv.filter == "NONE" and decoded != bytes(new):
        raise UnsupportedFormatError(f"{where}: re-encoding did not decode back exactly")
    changed = np.any(
        np.frombuffer(old, np.uint8).reshape(cv.count, -1)
        != np.frombuffer(new, np.uint8).reshape(cv.count, -1),
        axis=1,
    )
    kept = np.frombuffer(decoded, np.uint8).reshape(cv.count, -1)[~changed]
    if not np.array_equal(kept, np.frombuffer(old, np.uint8).reshape(cv.count, -1)[~changed]):
        raise UnsupportedFormatError(f"{where}: re-encoding changed elements it should keep")
    return encoded, decoded


def exponential_rows(raw: np.ndarray, old: np.ndarray, new: np.ndarray) -> np.ndarray:
    """EXPONENTIAL filter input (int32 exponent << 24 | 24-bit mantissa) for ``new`` values.

    Components that did not change keep their stored word; a changed one keeps its exponent
    (the input's quantisation step) with a new mantissa, the exponent raised only if the
    mantissa would overflow 24 bits.
    """
    out = raw.copy()
    changed = old.view(np.uint32) != new.view(np.uint32)
    if not changed.any():
        return out
    exponent = (raw[changed] >> 24).astype(np.int64)
    value = new[changed].astype(np.float64)
    mantissa = np.rint(np.ldexp(value, -exponent))
    while (big := np.abs(mantissa) > 2**23 - 1).any():
        exponent[big] += 1
        mantissa[big] = np.rint(np.ldexp(value[big], -exponent[big]))
    words = (exponent << 24) | (mantissa.astype(np.int64) & 0xFFFFFF)
    out[changed] = words.astype(np.uint32).view(np.int32)
    return out


def _patch(buffer: bytearray, start: int, old: bytes, new: bytes) -> None:
    """Copy the bytes that changed (old -> new) into a fallback buffer holding data."""
    region = np.frombuffer(buffer, np.uint8, count=len(new), offset=start).copy()
    differ = np.frombuffer(old, np.uint8) != np.frombuffer(new, np.uint8)
    region[differ] = np.frombuffer(new, np.uint8)[differ]
    buffer[start : start + len(new)] = region.tobytes()


def _splice(gltf: dict, stored: list[bytearray], ext: dict, encoded: bytes) -> None:
    """Put a new stream where the old one was, moving later data of that buffer along.

    The move is a multiple of 8 so later views keep their alignment; both plain bufferViews and
    compressed extensions reading that buffer after the stream are moved.
    """
    source = int(ext["buffer"])
    start = int(ext.get("byteOffset", 0))
    old_end = start + int(ext["byteLength"])
    padded = encoded + b"\0" * (-(len(encoded) - int(ext["byteLength"])) % 8)
    shift = len(padded) - int(ext["byteLength"])
    buf = stored[source]
    stored[source] = bytearray(buf[:start] + padded + buf[old_end:])
    ext["byteLength"] = len(encoded)
    for view in gltf["bufferViews"]:
        if view.get("buffer") == source and int(view.get("byteOffset", 0)) >= old_end:
            view["byteOffset"] = int(view.get("byteOffset", 0)) + shift
        for name in NAMES:
            other = view.get("extensions", {}).get(name)
            later = other is not None and int(other.get("byteOffset", 0)) >= old_end
            if later and other is not ext and other.get("buffer") == source:
                other["byteOffset"] = int(other.get("byteOffset", 0)) + shift
    gltf["buffers"][source]["byteLength"] = len(stored[source])
