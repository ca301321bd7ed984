"""Wavefront OBJ: only the numbers of ``v`` lines change; every other byte is copied.

The file is kept as its bytes; a written copy replaces the x, y, z text of the ``v`` lines whose
vertex moved, so line endings (LF or CRLF), extra columns (``v x y z r g b``), spacing and
comments survive. A ``#`` token comments out the rest of its line. Line continuations (a trailing
backslash) are not supported on ``v`` and ``f`` lines.
"""

from __future__ import annotations

import posixpath
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from meshmark.plugins.formats.base import (
    atomic_write,
    atomic_write_bytes,
    changed_rows,
    check_new_positions,
    check_sidecars,
    copy_sidecar,
    triangulate_fan,
)
from meshmark.plugins.formats.errors import CorruptFileError
from meshmark.plugins.formats.safety import (
    check_counts,
    read_regular,
    side_file_source,
    side_file_target,
)
from meshmark.plugins.formats.text import (
    NotPlain,
    as_array,
    fan_triangles,
    first_slash_or_end,
    format_numbers,
    parse_ints,
    parse_numbers,
    ramp,
    splice_array,
    tokenize,
)

_TOKEN = re.compile(rb"\S+")
_PLAIN_DECIMAL = re.compile(rb"^[+-]?\d*\.(\d+)$")
_PLAIN_INTEGER = re.compile(rb"^[+-]?\d+$")
# mtl statements whose last token is a file name (texture options such as ``-s 1 1 1`` precede it)
_MTL_MAPS = (b"map_", b"bump", b"disp", b"decal", b"refl", b"norm")


@dataclass
class ObjDocument:
    """A loaded OBJ file (see :class:`~meshmark.plugins.formats.base.MeshDocument`).

    ``spans`` holds the byte offsets [start, end) of each ``v`` line's x, y, z text, in file
    order; ``decimals`` the decimals each line was written with (-1: none, shortest repr).
    """

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    data: bytes
    spans: np.ndarray  # (n, 3, 2) int64
    decimals: np.ndarray  # (n,) int64
    material_libraries: list[str] = field(default_factory=list)
    format_name: str = "obj"
    # (name relative to the input's folder, checked real path) of every mtl file and texture
    side_files: list[tuple[str, Path]] = field(default_factory=list)

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write the file with new ``v`` coordinates, then copy .mtl files and textures.

        Only the x, y, z text of vertices that moved is replaced (with as many decimals as
        their line had, or the shortest repr); every other byte is copied.

        Parameters
        ----------
        out_path : Path
            Destination; written atomically.
        new_positions : (n, 3) float64
            New position of every ``v`` line, in file order.
        """
        out_path = Path(out_path)
        P = check_new_positions(new_positions, len(self.positions))
        moved = np.flatnonzero(changed_rows(self.positions, P))
        spans = self.spans[moved].reshape(-1, 2)
        texts = format_numbers(P[moved], np.repeat(self.decimals[moved], 3))
        copies = self._material_copies(out_path.parent)  # refused before anything is written
        check_sidecars(copies)
        atomic_write_bytes(out_path, splice_array(self.data, spans[:, 0], spans[:, 1], texts))
        for source, target in copies:
            copy_sidecar(source, target)

    def _material_copies(self, out_dir: Path) -> list[tuple[Path, Path]]:
        src_dir = self.path.parent
        if out_dir.resolve() == src_dir.resolve():
            return []
        return [(source, side_file_target(out_dir, name)) for name, source in self.side_files]


class ObjFormat:
    """Wavefront OBJ reader (``.obj``)."""

    name: str = "obj"
    suffixes: tuple[str, ...] = (".obj",)

    def read(self, path: Path) -> ObjDocument:
        """Parse ``path``; raises :class:`CorruptFileError` on malformed ``v`` or ``f`` lines.

        The whole buffer is parsed with numpy (:func:`_parse_fast`); a file it does not accept
        (``nan`` coordinates, a malformed line...) is parsed again line by line
        (:func:`_parse_exact`), which gives the same result or the error with its line number.
        """
        path = Path(path)
        data = path.read_bytes()
        newlines = np.flatnonzero(as_array(data) == 10)
        check_counts(*_count_statements(data, newlines, (b"v", b"f")))
        try:
            parsed = _parse_fast(data, newlines)
        except NotPlain:
            parsed = _parse_exact(data)
        positions, faces, spans, decimals, libraries = parsed
        if len(positions) == 0:
            raise CorruptFileError("no vertex ('v') lines found", str(path))
        if len(faces) and faces.max() >= len(positions):
            raise CorruptFileError(
                f"a face refers to vertex {faces.max() + 1} but the file has {len(positions)}",
                str(path),
            )
        check_counts(len(positions), len(faces))
        return ObjDocument(path, positions, faces, data, spans, decimals, libraries,
                           side_files=_side_files(path.parent, libraries))


_Parsed = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]


def _parse_fast(data: bytes, newlines: np.ndarray) -> _Parsed:
    """Positions, faces, ``v`` spans, decimals and mtllib names, vectorised over the buffer.

    Works line by line on arrays: each line's first token and token count, so only the ``v``
    coordinates and ``f`` corners are looked at token by token. Raises :class:`NotPlain` for
    anything :func:`_parse_exact` must look at. A token starting with ``#`` comments out the
    rest of its line.
    """
    buf = as_array(data)
    starts, ends = tokenize(buf)
    n = len(starts)
    empty = np.zeros((0, 3), dtype=np.int64)
    if n == 0:
        return np.zeros((0, 3)), empty, np.zeros((0, 3, 2), np.int64), np.zeros(0, np.int64), []
    first = np.searchsorted(starts, np.concatenate([[0], newlines + 1]))  # per line
    count = np.diff(first, append=n)  # tokens on each line
    hashes = np.flatnonzero(buf == ord("#"))
    if len(hashes):  # a token starting with '#' ends its line's tokens
        token = np.searchsorted(starts, hashes)
        token = token[(token < n) & (starts[np.minimum(token, n - 1)] == hashes)]
        line = np.searchsorted(first, token, side="right") - 1
        np.minimum.at(count, line, token - first[line])
    head = np.minimum(first, n - 1)
    head_start = starts[head]
    head_length = ends[head] - head_start
    head_byte = buf[head_start]
    is_v = (count > 0) & (head_length == 1) & (head_byte == ord("v"))
    is_f = (count > 0) & (head_length == 1) & (head_byte == ord("f"))
    libraries = [
        data[starts[t] : ends[t]].decode("utf-8", "replace")
        for i in np.flatnonzero((count > 0) & (head_length == 6) & (head_byte == ord("m")))
        if data[head_start[i] : head_start[i] + 6] == b"mtllib"
        for t in range(int(first[i]) + 1, int(first[i] + count[i]))
    ]

    v = np.flatnonzero(is_v)
    if np.any(count[v] < 4):
        raise NotPlain("a 'v' line with fewer than 3 coordinates")
    coord = (first[v][:, None] + np.arange(1, 4)).ravel()
    positions, code = parse_numbers(data, starts[coord], ends[coord])
    positions, code = positions.reshape(-1, 3), code.reshape(-1, 3)
    decimals = np.where(np.any(code == -2, axis=1), -1, code.max(axis=1, initial=-1))
    spans = np.stack([starts[coord], ends[coord]], axis=1).reshape(-1, 3, 2)

    f = np.flatnonzero(is_f)
    corners = count[f] - 1
    corner_tokens = np.repeat(first[f] + 1, corners) + ramp(corners)
    corner_starts, corner_ends = starts[corner_tokens], ends[corner_tokens]
    if b"/" in data:  # v/vt/vn corners: the vertex index ends at the first slash
        corner_ends = first_slash_or_end(buf, corner_starts, corner_ends)
    k = parse_ints(buf, corner_starts, corner_ends)
    defined = np.repeat(np.cumsum(is_v)[f], corners)  # 'v' lines before each corner's line
    index = np.where(k < 0, defined + k, k - 1)
    if np.any(index < 0):
        raise NotPlain("an invalid face index")
    faces = fan_triangles(index, corners).reshape(-1, 3).astype(np.int64)
    return positions, faces, spans, decimals.astype(np.int64), libraries


def _parse_exact(data: bytes) -> _Parsed:
    """The line-by-line parser: handles every token Python's ``float`` and ``int`` accept and
    words each error with its line number."""
    lines = _split_lines(data)
    offsets = np.cumsum([0] + [len(line) for line in lines])
    positions: list[tuple[float, ...]] = []
    spans: list[list[tuple[int, int]]] = []
    decimals: list[int] = []
    faces: list[tuple[int, int, int]] = []
    libraries: list[str] = []
    for i, line in enumerate(lines):
        tokens = list(_TOKEN.finditer(line))
        if not tokens:
            continue
        keyword = tokens[0].group()
        if keyword == b"v":
            xyz, line_spans, places = _parse_vertex(i, tokens)
            positions.append(xyz)
            spans.append([(offsets[i] + a, offsets[i] + b) for a, b in line_spans])
            decimals.append(-1 if places is None else places)
        elif keyword == b"f":
            corners = []
            for t in tokens[1:]:
                if t.group().startswith(b"#"):
                    break
                corners.append(_face_index(t.group(), len(positions), i))
            faces.extend(triangulate_fan(corners))
        elif keyword == b"mtllib":
            libraries.extend(t.group().decode("utf-8", "replace") for t in tokens[1:])
    return (
        np.array(positions, dtype=np.float64).reshape(-1, 3),
        np.array(faces, dtype=np.int64).reshape(-1, 3),
        np.array(spans, dtype=np.int64).reshape(-1, 3, 2),
        np.array(decimals, dtype=np.int64),
        libraries,
    )


def _split_lines(data: bytes) -> list[bytes]:
    """Lines with their terminators (``\\n`` or ``\\r\\n``); joining them gives ``data`` back."""
    parts = data.split(b"\n")
    lines = [p + b"\n" for p in parts[:-1]]
    if parts[-1]:
        lines.append(parts[-1])
    return lines


def _parse_vertex(
    i: int, tokens: list[re.Match[bytes]]
) -> tuple[tuple[float, ...], list[tuple[int, int]], int | None]:
    if len(tokens) < 4 or any(t.group().startswith(b"#") for t in tokens[1:4]):
        raise CorruptFileError(f"line {i + 1}: a 'v' line needs 3 coordinates")
    coords = [t.group() for t in tokens[1:4]]
    try:
        xyz = tuple(float(c) for c in coords)
    except ValueError:
        raise CorruptFileError(f"line {i + 1}: bad vertex coordinate in 'v' line") from None
    return xyz, [t.span() for t in tokens[1:4]], _decimals(coords)


def _decimals(coords: list[bytes]) -> int | None:
    """Decimals the line was written with (the most of its coordinates); None if unclear."""
    counts = []
    for c in coords:
        m = _PLAIN_DECIMAL.match(c)
        if m:
            counts.append(len(m.group(1)))
        elif not _PLAIN_INTEGER.match(c):
            return None  # exponent notation, nan...: no fixed-decimal policy to copy
    return max(counts) if counts else None


def _face_index(token: bytes, n_vertices: int, i: int) -> int:
    """0-based vertex index of one ``f`` corner (``v``, ``v/t``, ``v//n``, ``v/t/n``, negative)."""
    try:
        k = int(token.split(b"/")[0])
    except ValueError:
        raise CorruptFileError(f"line {i + 1}: bad face index {token[:20]!r}") from None
    if k < 0:
        k = n_vertices + k  # relative: -1 is the last vertex defined so far
    else:
        k -= 1
    if k < 0:
        raise CorruptFileError(f"line {i + 1}: face index {int(token.split(b'/')[0])} is invalid")
    return k


def _count_statements(data: bytes, newlines: np.ndarray, keywords: tuple[bytes, ...]) -> list[int]:
    """Per one-letter keyword: how many lines start with it and a blank (a cheap bound checked
    before parsing), from two bytes at each line start."""
    buf = as_array(data)
    heads = newlines[newlines < len(buf) - 2] + 1  # lines after the first with >= 2 bytes
    if len(buf) >= 2:
        heads = np.concatenate([[0], heads])
    keyword, blank = buf[heads], buf[heads + 1]
    blank = (blank == 32) | (blank == 9)
    return [int(np.count_nonzero(blank & (keyword == k[0]))) for k in keywords]


def _side_files(src_dir: Path, libraries: list[str]) -> list[tuple[str, Path]]:
    """Every existing mtl file and texture the OBJ names, each checked (see ``safety``)."""
    found: list[tuple[str, Path]] = []
    for name in libraries:
        mtl = side_file_source(src_dir, name)
        if mtl is None:
            continue
        found.append((name, mtl))
        for texture in _mtl_textures(read_regular(mtl, "side file")):
            if Path(texture).is_absolute():
                continue
            relative = posixpath.normpath(posixpath.join(posixpath.dirname(name), texture))
            source = side_file_source(src_dir, relative)
            if source is not None:
                found.append((relative, source))
    return found


def _mtl_textures(data: bytes) -> list[str]:
    """File names referenced by texture statements of an .mtl file's bytes."""
    names = []
    for line in data.splitlines():
        tokens = line.split()
        if len(tokens) >= 2 and tokens[0].lower().startswith(_MTL_MAPS):
            names.append(tokens[-1].decode("utf-8", "replace"))
    return names


def write_obj_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a bare triangle mesh as OBJ: ``v`` lines (shortest round-trip repr), then ``f``.

    The counterpart of :func:`~meshmark.plugins.formats.ply.write_ply_mesh` for generated
    meshes; written atomically.
    """
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3) + 1
    text = ("v %r %r %r\n" * len(V)) % tuple(V.ravel().tolist())
    text += ("f %d %d %d\n" * len(F)) % tuple(F.ravel().tolist())
    atomic_write(Path(path), lambda handle: handle.write(text.encode("ascii")))
