"""Wavefront OBJ: only the numbers of ``v`` lines change; every other byte is copied.

The file is kept as its raw lines (LF or CRLF preserved); a ``v`` line is rewritten by replacing
the spans of its x, y, z tokens, so extra columns (``v x y z r g b``) and spacing survive.
Line continuations (a trailing backslash) are not supported on ``v`` and ``f`` lines.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from meshmark.plugins.formats.base import (
    atomic_write_bytes,
    check_new_positions,
    copy_sidecar,
    triangulate_fan,
)
from meshmark.plugins.formats.errors import CorruptFileError

_TOKEN = re.compile(rb"\S+")
_PLAIN_DECIMAL = re.compile(rb"^[+-]?\d*\.(\d+)$")
_PLAIN_INTEGER = re.compile(rb"^[+-]?\d+$")
# mtl statements whose last token is a file name (texture options such as ``-s 1 1 1`` precede it)
_MTL_MAPS = (b"map_", b"bump", b"disp", b"decal", b"refl", b"norm")


@dataclass
class _VertexLine:
    line_index: int
    spans: list[tuple[int, int]]  # byte spans of the x, y, z tokens within the line
    decimals: int | None  # decimals to print, None: shortest repr


@dataclass
class ObjDocument:
    """A loaded OBJ file (see :class:`~meshmark.plugins.formats.base.MeshDocument`)."""

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    lines: list[bytes]
    vertex_lines: list[_VertexLine]
    material_libraries: list[str] = field(default_factory=list)
    format_name: str = "obj"

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write the file with new ``v`` coordinates, then copy .mtl files and textures.

        Parameters
        ----------
        out_path : Path
            Destination; written atomically.
        new_positions : (n, 3) float64
            New position of every ``v`` line, in file order.
        """
        out_path = Path(out_path)
        P = check_new_positions(new_positions, len(self.positions))
        lines = list(self.lines)
        for k, vline in enumerate(self.vertex_lines):
            if np.array_equal(P[k], self.positions[k]):
                continue  # unchanged vertices keep their exact original text
            lines[vline.line_index] = _rewrite_vertex_line(
                self.lines[vline.line_index], vline, P[k]
            )
        atomic_write_bytes(out_path, b"".join(lines))
        self._copy_materials(out_path.parent)

    def _copy_materials(self, out_dir: Path) -> None:
        src_dir = self.path.parent
        if out_dir.resolve() == src_dir.resolve():
            return
        for name in self.material_libraries:
            mtl = src_dir / name
            copy_sidecar(mtl, out_dir / name)
            for texture in _mtl_textures(mtl):
                if not Path(texture).is_absolute():
                    copy_sidecar(mtl.parent / texture, out_dir / Path(name).parent / texture)


class ObjFormat:
    """Wavefront OBJ reader (``.obj``)."""

    name = "obj"
    suffixes = (".obj",)

    def read(self, path: Path) -> ObjDocument:
        """Parse ``path``; raises :class:`CorruptFileError` on malformed ``v`` or ``f`` lines."""
        path = Path(path)
        data = path.read_bytes()
        lines = _split_lines(data)
        positions: list[tuple[float, float, float]] = []
        vertex_lines: list[_VertexLine] = []
        faces: list[tuple[int, int, int]] = []
        libraries: list[str] = []
        for i, line in enumerate(lines):
            tokens = list(_TOKEN.finditer(line))
            if not tokens:
                continue
            keyword = tokens[0].group()
            if keyword == b"v":
                vline, xyz = _parse_vertex(i, tokens)
                vertex_lines.append(vline)
                positions.append(xyz)
            elif keyword == b"f":
                corners = [_face_index(t.group(), len(positions), i) for t in tokens[1:]]
                faces.extend(triangulate_fan(corners))
            elif keyword == b"mtllib":
                libraries.extend(t.group().decode("utf-8", "replace") for t in tokens[1:])
        if not positions:
            raise CorruptFileError("no vertex ('v') lines found", str(path))
        F = np.array(faces, dtype=np.int64).reshape(-1, 3)
        if len(F) and F.max() >= len(positions):
            raise CorruptFileError(
                f"a face refers to vertex {F.max() + 1} but the file has {len(positions)}",
                str(path),
            )
        return ObjDocument(
            path=path,
            positions=np.array(positions, dtype=np.float64),
            faces=F,
            lines=lines,
            vertex_lines=vertex_lines,
            material_libraries=libraries,
        )


def _split_lines(data: bytes) -> list[bytes]:
    """Lines with their terminators (``\\n`` or ``\\r\\n``); joining them gives ``data`` back."""
    parts = data.split(b"\n")
    lines = [p + b"\n" for p in parts[:-1]]
    if parts[-1]:
        lines.append(parts[-1])
    return lines


def _parse_vertex(i: int, tokens: list[re.Match[bytes]]) -> tuple[_VertexLine, tuple]:
    if len(tokens) < 4:
        raise CorruptFileError(f"line {i + 1}: a 'v' line needs 3 coordinates")
    coords = [t.group() for t in tokens[1:4]]
    try:
        xyz = tuple(float(c) for c in coords)
    except ValueError:
        raise CorruptFileError(f"line {i + 1}: bad vertex coordinate in 'v' line") from None
    spans = [t.span() for t in tokens[1:4]]
    return _VertexLine(i, spans, _decimals(coords)), xyz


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


def _format_coordinate(value: float, decimals: int | None) -> bytes:
    if decimals is None:
        return repr(float(value)).encode()
    return f"{value:.{decimals}f}".encode()


def _rewrite_vertex_line(line: bytes, vline: _VertexLine, xyz: np.ndarray) -> bytes:
    out = []
    cursor = 0
    for (start, end), value in zip(vline.spans, xyz, strict=True):
        out.append(line[cursor:start])
        out.append(_format_coordinate(float(value), vline.decimals))
        cursor = end
    out.append(line[cursor:])
    return b"".join(out)


def _mtl_textures(mtl: Path) -> list[str]:
    """File names referenced by texture statements of an .mtl file (empty if unreadable)."""
    try:
        lines = mtl.read_bytes().splitlines()
    except OSError:
        return []
    names = []
    for line in lines:
        tokens = line.split()
        if len(tokens) >= 2 and tokens[0].lower().startswith(_MTL_MAPS):
            names.append(tokens[-1].decode("utf-8", "replace"))
    return names
