"""The vectorised readers and writers: same results as a plain line-by-line reading, in every
layout they take a shortcut for, and a clear error (never a huge allocation) for lying headers."""

from __future__ import annotations

import io
import re
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from meshmark.plugins.formats import read_mesh, write_obj_mesh, write_ply_mesh
from meshmark.plugins.formats.errors import CorruptFileError
from meshmark.testing.gltf import FLOAT, UINT, GltfBuilder, grid_surface
from meshmark.testing.shapes import icosphere

RNG = np.random.default_rng(11)


def fan(polygons) -> list[list[int]]:
    return [[p[0], p[i], p[i + 1]] for p in polygons for i in range(1, len(p) - 1)]


# --- PLY -----------------------------------------------------------------------------------


def mixed_ply(path: Path, text: bool, polygons, n_vertices: int = 8) -> Path:
    vertex = np.zeros(n_vertices, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("q", "u1")])
    for c in "xyz":
        vertex[c] = RNG.random(n_vertices)
    vertex["q"] = np.arange(n_vertices)
    face = np.empty(len(polygons), dtype=[("vertex_indices", "O"), ("flags", "i2")])
    face["vertex_indices"] = [np.array(p, "i4") for p in polygons]
    face["flags"] = np.arange(len(polygons)) - 3
    PlyData(
        [PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")], text=text
    ).write(str(path))
    return path


@pytest.mark.parametrize("text", [False, True], ids=["binary", "ascii"])
@pytest.mark.parametrize(
    "polygons",
    [
        [[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 7, 0]],  # all triangles: the one-view path
        [[0, 1, 2], [0, 2, 3, 4], [4, 5, 6], [1, 3, 5, 7, 6]],  # mixed
        [[0, 1, 2], [0, 2, 3, 4], [5, 6], [4, 5, 6]],  # a quad and a 2-gon: same bytes as 2 tris
        [[0, 1, 2, 3], [4, 5, 6]],  # first record not a triangle
    ],
    ids=["triangles", "mixed", "same-size-as-triangles", "quad-first"],
)
def test_ply_faces_and_other_properties_match_plyfile(tmp_path, text, polygons):
    path = mixed_ply(tmp_path / "m.ply", text, polygons)
    doc = read_mesh(path)
    np.testing.assert_array_equal(doc.faces, fan(polygons))
    reference = PlyData.read(str(path))
    for element in reference.elements:
        ours = doc.ply[element.name].data
        for name in element.data.dtype.names:
            for a, b in zip(element.data[name], ours[name], strict=True):
                np.testing.assert_array_equal(a, b)
    moved = doc.positions + 0.25
    doc.write(tmp_path / "out.ply", moved)
    back = read_mesh(tmp_path / "out.ply")
    np.testing.assert_array_equal(back.positions, moved.astype(np.float32))
    np.testing.assert_array_equal(back.faces, doc.faces)


def test_ascii_ply_write_changes_only_the_moved_xyz_tokens(tmp_path):
    path = mixed_ply(tmp_path / "m.ply", True, [[0, 1, 2], [0, 2, 3, 4]])
    header, body = path.read_bytes().split(b"end_header\n")
    body = body.replace(b" ", b"  ", 3).replace(b"\n", b"\r\n")  # odd spacing, CRLF survive
    path.write_bytes(header + b"end_header\n" + body)
    doc = read_mesh(path)
    moved = doc.positions.copy()
    moved[3] += [0.5, 0.0, -0.5]
    doc.write(tmp_path / "out.ply", moved)
    before = path.read_bytes().split(b"\n")
    after = (tmp_path / "out.ply").read_bytes().split(b"\n")
    changed = [i for i, (a, b) in enumerate(zip(before, after, strict=True)) if a != b]
    header_lines = before.index(b"end_header") + 1
    assert changed == [header_lines + 3]
    old, new = before[changed[0]].split(), after[changed[0]].split()
    assert old[1] == new[1] and old[3:] == new[3:]  # y (unmoved) and the extra column kept
    np.testing.assert_array_equal(read_mesh(tmp_path / "out.ply").positions[3],
                                  moved[3].astype(np.float32))  # fmt: skip


def lying(path: Path, header: bytes, body: bytes) -> Path:
    path.write_bytes(header + body)
    return path


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
@pytest.mark.parametrize("element", ["vertex", "face"])
def test_ply_header_claiming_more_records_than_bytes_is_a_clear_error(tmp_path, fmt, element):
    counts = {"vertex": 3, "face": 1}
    counts[element] = 10**12
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {counts['vertex']}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {counts['face']}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    if fmt == "ascii":
        body = b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    else:
        body = np.eye(3, dtype="<f4").tobytes() + b"\x03" + np.arange(3, dtype="<i4").tobytes()
    path = lying(tmp_path / "lying.ply", header, body)
    start = time.perf_counter()
    with pytest.raises(CorruptFileError, match="declares") as info:
        read_mesh(path)
    assert time.perf_counter() - start < 2.0
    assert info.value.path == str(path) and "\n" not in str(info.value)


def test_truncated_triangle_ply_is_a_corrupt_file(tmp_path):
    mesh = icosphere(2)
    write_ply_mesh(tmp_path / "m.ply", mesh.vertices, mesh.faces)
    data = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])
    with pytest.raises(CorruptFileError):
        read_mesh(tmp_path / "cut.ply")


def test_an_ascii_list_length_beyond_its_line_is_refused_before_allocating(tmp_path):
    """A face line claiming 149,517,030 indices (the fuzzer's out-of-memory find: 3.5 GB for a
    3 KB file) is refused with a one-line error, allocating about what the file holds."""
    import tracemalloc

    mesh = icosphere(1)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(mesh.vertices)}",
             "property float x", "property float y", "property float z",
             f"element face {len(mesh.faces)}", "property list uchar int vertex_indices",
             "end_header"]  # fmt: skip
    lines += [" ".join(repr(float(c)) for c in v) for v in mesh.vertices]
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    lines[len(lines) - len(mesh.faces) + 5] = "149517030 0 1 2"
    (tmp_path / "long.ply").write_text("\n".join(lines) + "\n")
    tracemalloc.start()
    try:
        with pytest.raises(CorruptFileError) as err:
            read_mesh(tmp_path / "long.ply")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "\n" not in str(err.value)
    assert peak < 64 << 20, peak


def test_write_ply_mesh_writes_plyfiles_bytes_and_reads_back(tmp_path):
    mesh = icosphere(2)
    write_ply_mesh(tmp_path / "m.ply", mesh.vertices, mesh.faces)
    vertex = np.empty(mesh.n_vertices, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for axis, c in enumerate("xyz"):
        vertex[c] = mesh.vertices[:, axis]
    face = np.empty(mesh.n_faces, dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = mesh.faces
    expected = io.BytesIO()
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")],
            text=False).write(expected)  # fmt: skip
    assert (tmp_path / "m.ply").read_bytes() == expected.getvalue()
    np.testing.assert_array_equal(read_mesh(tmp_path / "m.ply").faces, mesh.faces)


# --- OBJ -----------------------------------------------------------------------------------


def reference_obj(text: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Positions and fan triangles the plain way: line by line, '#' ending a line."""
    positions, faces = [], []
    for line in text.split(b"\n"):
        tokens = line.split(b"#")[0].split()
        if tokens[:1] == [b"v"]:
            positions.append([float(t) for t in tokens[1:4]])
        elif tokens[:1] == [b"f"]:
            corners = []
            for t in tokens[1:]:
                k = int(t.split(b"/")[0])
                corners.append(len(positions) + k if k < 0 else k - 1)
            faces += fan([corners])
    return np.array(positions), np.array(faces, dtype=np.int64).reshape(-1, 3)


def random_obj(seed: int, crlf: bool) -> bytes:
    rng = np.random.default_rng(seed)
    spaces = [b" ", b"  ", b"\t", b" \t "]
    lines = [b"# header comment", b"mtllib  a.mtl", b"o thing"]
    n = 0
    for _ in range(60):
        kind = rng.integers(6)
        sep = spaces[rng.integers(len(spaces))]
        if kind <= 2 or n < 3:
            coords = [
                [b"%.6f", b"%.2f", b"%r", b"%.3e", b"%d"][rng.integers(5)]
                % (v if rng.integers(5) else round(v))
                for v in rng.normal(0, 10, 3).tolist()
            ]
            extra = [b"", b" 0.5 0.25 1", b" # trailing comment", b" 1.0"][rng.integers(4)]
            lead = [b"", b"  ", b"\t"][rng.integers(3)]
            lines.append(lead + b"v" + sep + sep.join(coords) + extra)
            n += 1
        elif kind == 3:
            k = min(int(rng.integers(3, 6)), n)
            ids = rng.choice(n, size=k, replace=False) + 1
            forms = [b"%d", b"%d/1", b"%d//2", b"%d/1/2"]
            corners = []
            for i in ids.tolist():
                value = i - n - 1 if rng.integers(3) == 0 else i  # negative: relative
                corners.append(forms[rng.integers(4)] % value)
            tail = b" # a face" if rng.integers(4) == 0 else b""
            lines.append(b"f" + sep + sep.join(corners) + tail)
        elif kind == 4:
            lines.append([b"vt 0.5 0.5", b"vn 0 0 1", b"s off", b"", b"   ", b"g part"][
                rng.integers(6)])  # fmt: skip
        else:
            lines.append(b"#v 1 2 3 (commented out)")
    end = b"\r\n" if crlf else b"\n"
    return end.join(lines) + (end if seed % 2 else b"")


@pytest.mark.parametrize("seed", range(12))
def test_obj_with_comments_odd_whitespace_extras_and_crlf_reads_as_line_by_line(tmp_path, seed):
    data = random_obj(seed, crlf=seed % 3 == 0)
    path = tmp_path / "m.obj"
    path.write_bytes(data)
    doc = read_mesh(path)
    positions, faces = reference_obj(data)
    np.testing.assert_array_equal(doc.positions, positions)
    np.testing.assert_array_equal(doc.faces, faces)
    moved = doc.positions + RNG.normal(0, 0.01, doc.positions.shape)
    moved[::4] = doc.positions[::4]
    doc.write(tmp_path / "out.obj", moved)
    out = (tmp_path / "out.obj").read_bytes()
    number = re.compile(rb"[^\s]+")
    # every byte but the v numbers: the same once each v line's first three numbers are masked
    def masked(blob: bytes) -> list[bytes]:
        lines = []
        for line in blob.split(b"\n"):
            if line.split(b"#")[0].split()[:1] == [b"v"]:
                spans = [m.span() for m in number.finditer(line)][1:4]
                for a, b in reversed(spans):
                    line = line[:a] + b"N" + line[b:]
            lines.append(line)
        return lines

    assert masked(out) == masked(data)
    back = read_mesh(tmp_path / "out.obj")
    np.testing.assert_array_equal(back.faces, doc.faces)
    np.testing.assert_array_equal(back.positions[::4], doc.positions[::4])
    np.testing.assert_allclose(back.positions, moved, atol=0.006)


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"v 1-2 0 0", "bad vertex coordinate"),
        (b"v 1.2.3 0 0", "bad vertex coordinate"),
        (b"v 0 0 # 0", "needs 3 coordinates"),
        (b"f 1 2 0", "is invalid"),
        (b"f 1 -9 2", "is invalid"),
        (b"f 1 2/ /3", "bad face index"),
    ],
)
def test_obj_errors_name_their_line(tmp_path, line, reason):
    path = tmp_path / "bad.obj"
    path.write_bytes(b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\n" + line + b"\r\n")
    with pytest.raises(CorruptFileError, match=f"line 4: .*{reason}"):
        read_mesh(path)


def test_obj_with_tokens_only_python_parses_still_reads(tmp_path):
    path = tmp_path / "odd.obj"
    path.write_bytes(b"v 1_0 +.5 -0.\nv 1e-3 2E+2 3\nv 4 5 6\nf 1 2 3\n")
    doc = read_mesh(path)
    np.testing.assert_array_equal(doc.positions, [[10.0, 0.5, -0.0], [1e-3, 200.0, 3], [4, 5, 6]])


def test_write_obj_mesh_round_trips_exactly(tmp_path):
    mesh = icosphere(2)
    V = mesh.vertices * np.pi
    write_obj_mesh(tmp_path / "m.obj", V, mesh.faces)
    doc = read_mesh(tmp_path / "m.obj")
    np.testing.assert_array_equal(doc.positions, V)
    np.testing.assert_array_equal(doc.faces, mesh.faces)


# --- glTF ----------------------------------------------------------------------------------


def test_gltf_accessor_claiming_a_huge_count_is_a_clear_error(tmp_path):
    P, F = grid_surface()
    b = GltfBuilder()
    pos = b.accessor(P, "VEC3", FLOAT, bounds=True)
    idx = b.accessor(F.astype(np.uint32).ravel(), "SCALAR", UINT)
    b.node(mesh=b.mesh([{"attributes": {"POSITION": pos}, "indices": idx}]))
    b.json["accessors"][idx]["count"] = 2**40
    start = time.perf_counter()
    with pytest.raises(CorruptFileError, match="past the end"):
        read_mesh(b.glb(tmp_path / "lying.glb"))
    assert time.perf_counter() - start < 2.0


def test_glb_container_length_field_is_checked(tmp_path):
    P, F = grid_surface()
    b = GltfBuilder()
    pos = b.accessor(P, "VEC3", FLOAT, bounds=True)
    b.node(mesh=b.mesh([{"attributes": {"POSITION": pos}}]))
    path = b.glb(tmp_path / "m.glb")
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, 8, 2**31)
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptFileError, match="truncated"):
        read_mesh(path)


@pytest.mark.parametrize("text", [False, True], ids=["binary", "ascii"])
def test_ply_with_an_empty_face_element_reads_as_a_point_set(tmp_path, text):
    path = mixed_ply(tmp_path / "m.ply", text, [])
    doc = read_mesh(path)
    assert doc.positions.shape == (8, 3) and doc.faces.shape == (0, 3)


# --- the vectorised number parser and splice ------------------------------------------------


def number_texts(seed: int) -> list[str]:
    """Number texts of every shape a mesh file holds, and some it should not."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**63, 400, dtype=np.uint64).view(np.float64)
    finite = bits[np.isfinite(bits)].tolist()
    scaled = (rng.normal(0, 1, 600) * 10.0 ** rng.integers(-12, 12, 600)).tolist()
    texts = [repr(x) for x in finite + scaled]
    for x in scaled[:300]:
        pattern = ["%.6f", "%.16f", "%.3e", "%.17g", "%.20f", "%.12E", "%d", "%g", "%+.9g"]
        texts.append(pattern[rng.integers(len(pattern))] % x)
    for _ in range(300):  # digit strings: leading zeros, 19 and 20 digits, a dot anywhere
        digits = "".join(rng.choice(list("0123456789"), int(rng.integers(1, 24))))
        cut = int(rng.integers(0, len(digits) + 1))
        dot = "." * int(rng.integers(2))
        text = ["", "-", "+"][rng.integers(3)] + digits[:cut] + dot + digits[cut:]
        if rng.integers(3) == 0:
            text += ["e", "E"][rng.integers(2)] + ["", "+", "-"][rng.integers(3)] + str(
                rng.integers(0, 400))
        texts.append(text)
    texts += ["0", "-0", "-0.0", "5.", ".5", "+.5", "1e5", "1.e5", "1e0005", "1e-00005", "1_0",
              "inf", "-nan", "Infinity", "9007199254740993", "9" * 19, "1" * 20, "0." + "9" * 18,
              "1e", "e5", ".", "-", "1-2", "1.2.3", "--1", "0x10", "1e+", ".e5", "1e5.0"]
    return texts


def halfway_texts(seed: int) -> list[str]:
    """17-19 digit texts next to the exact midpoint between two doubles: where rounding twice
    (to 64 bits, then to 53) can go the wrong way."""
    from decimal import Decimal, localcontext

    rng = np.random.default_rng(seed)
    texts = []
    with localcontext() as context:
        context.prec = 1000
        for x in rng.uniform(-1000, 1000, 800).tolist():
            middle = (Decimal(x) + Decimal(float(np.nextafter(x, np.inf)))) / 2
            texts += [format(middle, f".{k}g") for k in (17, 18, 19)]
    return texts


def python_floats(texts: list[bytes]) -> list[float | None]:
    out = []
    for text in texts:
        try:
            out.append(float(text))
        except ValueError:
            out.append(None)
    return out


@pytest.mark.parametrize("long_double", [True, False], ids=["long-double", "clinger-only"])
@pytest.mark.parametrize("seed", range(4))
def test_vectorised_floats_are_pythons_float_bit_for_bit(monkeypatch, seed, long_double):
    from meshmark.plugins.formats import text as T

    if not long_double:
        monkeypatch.setattr(T, "_LONG_DOUBLE", False)
    elif not T._LONG_DOUBLE:
        pytest.skip("no 64-bit long double here")
    monkeypatch.setattr(T, "_CHUNK", 257)  # several chunks
    tokens = [t.encode() for t in number_texts(seed) + halfway_texts(seed)]
    expected = python_floats(tokens)
    good = [t for t, x in zip(tokens, expected, strict=True) if x is not None]
    data = b" \n".join(good)
    starts, ends = T.tokenize(T.as_array(data))
    values, code = T.parse_numbers(data, starts, ends)
    reference = np.array([x for x in expected if x is not None])
    assert values.tobytes() == reference.tobytes()  # bit for bit: -0.0, last digits
    assert code.tolist() == [T._decimal_code(t) for t in good]
    for bad in [t for t, x in zip(tokens, expected, strict=True) if x is None]:
        s, e = T.tokenize(T.as_array(bad))
        with pytest.raises(T.NotPlain):
            T.parse_numbers(bad, s, e)


def test_the_long_double_path_flags_exactly_the_spans_it_could_round_wrongly():
    from meshmark.plugins.formats import text as T

    if not T._LONG_DOUBLE:
        pytest.skip("no 64-bit long double here")
    tokens = [t.encode() for t in halfway_texts(5)]
    data = b" ".join(tokens)
    buf = T.as_array(data)
    starts, ends = T.tokenize(buf)
    digits, _, after, _, plain, neg = T._decimal_digits(buf, starts, ends)
    values, exact = T._scaled(digits, -after, neg)
    reference = np.array([float(t) for t in tokens])
    assert plain.all()
    assert np.array_equal(values[exact], reference[exact])
    assert np.any(values[~exact] != reference[~exact])  # the check is needed, not decoration


@pytest.mark.parametrize("seed", range(3))
def test_splice_equals_joining_the_pieces(seed):
    from meshmark.plugins.formats import text as T

    rng = np.random.default_rng(seed)
    data = rng.integers(32, 127, 5000, dtype=np.uint8).tobytes()
    cuts = np.sort(rng.choice(len(data) + 1, 2 * 300, replace=False))
    cuts[-40:] = np.sort(rng.choice(np.arange(cuts[-41] + 1, len(data) + 1), 40, replace=False))
    starts, ends = cuts[0::2], cuts[1::2]
    ends[::7] = starts[::7]  # empty spans: pure insertions
    values = rng.normal(0, 1e3, len(starts))
    texts = T.format_numbers(values, rng.integers(-1, 4, len(starts)))
    pieces, at = [], 0
    for a, b, new in zip(starts.tolist(), ends.tolist(), texts.tolist(), strict=True):
        pieces += [data[at:a], new]
        at = b
    assert T.splice(data, starts, ends, texts) == b"".join(pieces) + data[at:]


@pytest.mark.parametrize("seed", range(3))
def test_fixed_decimals_are_pythons_text_and_the_rest_is_left_to_it(seed):
    from meshmark.plugins.formats import text as T
    from meshmark.plugins.formats import text_kernels as K

    rng = np.random.default_rng(seed)
    n = 3000
    values = np.concatenate([
        rng.normal(0, 1, n),
        rng.normal(0, 1, n) * 10.0 ** rng.integers(-22, 18, n),
        rng.integers(0, 2**64 - 1, n, dtype=np.uint64).view(np.float64),  # nan, inf, subnormal
        rng.integers(-(10**6), 10**6, n) / 2.0 ** rng.integers(0, 40, n),  # exact ties
        [0.0, -0.0, 0.5, 1.5, 2.5, -0.5, 2.675, 1e-320, 5e-324, 2.0**52 - 0.5, 2.0**52, 1e300,
         np.inf, -np.inf, np.nan, -1e-17, 999999.9999995],
    ])  # fmt: skip
    decimals = rng.integers(-1, 22, len(values))
    texts = T.format_numbers(values, decimals)
    expected = [(b"%r" % x if d < 0 else b"%.*f" % (d, x)) for x, d in
                zip(values.tolist(), decimals.tolist(), strict=True)]  # fmt: skip
    assert texts.tolist() == expected
    _, _, ok = K.fixed_texts(values, decimals, K.POW10)
    assert ok.sum() > len(values) // 2  # the compiled loop prints most of them
    assert not ok[(decimals < 0) | (decimals > K.MAX_DECIMALS) | ~np.isfinite(values)].any()


@pytest.mark.parametrize("seed", range(3))
def test_vectorised_ints_are_pythons_int_and_refuse_the_rest(monkeypatch, seed):
    from meshmark.plugins.formats import text as T

    monkeypatch.setattr(T, "_CHUNK", 101)
    rng = np.random.default_rng(seed)
    good = [str(x) for x in rng.integers(-(10**9), 10**9, 300)]
    good += ["+" * int(rng.integers(2)) + "".join(rng.choice(list("0123456789"), int(k)))
             for k in rng.integers(1, 19, 300)]  # fmt: skip
    good += ["0", "-0", "+7", "00000000", "99999999", "-99999999", "123456789", "9" * 18]
    order = rng.permutation(len(good))
    data = " ".join(good[i] for i in order).encode()  # the first span starts the buffer
    starts, ends = T.tokenize(T.as_array(data))
    assert T.parse_ints(T.as_array(data), starts, ends).tolist() == [int(good[i]) for i in order]
    for text in [b"7", b"-3", b"12 4"]:  # buffers shorter than one eight-byte word
        s, e = T.tokenize(T.as_array(text))
        assert T.parse_ints(T.as_array(text), s, e).tolist() == [int(t) for t in text.split()]
    for bad in ["1.5", "1e3", "12a", "--1", "+", "1_0", "1" * 19, "12345678:", "/12", "\xff1"]:
        data = ("1 22 333 " + bad + " 4").encode("latin-1")
        starts, ends = T.tokenize(T.as_array(data))
        with pytest.raises(T.NotPlain):
            T.parse_ints(T.as_array(data), starts, ends)


def test_tokens_are_the_runs_bytes_split_finds():
    from meshmark.plugins.formats import text as T

    rng = np.random.default_rng(4)
    for _ in range(500):  # edges blank or not, every whitespace byte, bytes that are not
        data = rng.choice([32, 9, 10, 11, 12, 13, 97, 35, 0, 255], int(rng.integers(0, 30)))
        data = data.astype(np.uint8).tobytes()
        starts, ends = T.tokenize(T.as_array(data))
        spans = list(zip(starts.tolist(), ends.tolist(), strict=True))
        assert [data[a:b] for a, b in spans] == data.split()
        assert spans == [m.span() for m in re.finditer(rb"\S+", data)]
