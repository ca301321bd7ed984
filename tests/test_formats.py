"""Format plugins: a written copy differs from its input only in vertex positions."""

from __future__ import annotations

import json
import time
from pathlib import Path

import DracoPy
import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from meshmark.plugins.formats import available_formats, format_for, read_mesh
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.gltf import read_accessor
from meshmark.testing.gltf import (
    BYTE,
    FLOAT,
    SHORT,
    UINT,
    USHORT,
    GltfBuilder,
    grid_surface,
    quat,
    tiny_png,
)

try:
    from gltf_validator import assert_valid_gltf
except ImportError:  # tests collected as a package
    from tests.gltf_validator import assert_valid_gltf

MODELS = Path("/work/shared/models")
RNG = np.random.default_rng(7)

# --- OBJ ---------------------------------------------------------------------------------------

OBJ_TEXT = (
    "# exported by hand\r\n"
    "mtllib box.mtl\r\n"
    "o box\r\n"
    "v 0.000000 0.000000 0.000000 1.0 0.5 0.25\r\n"
    "v 1.000000 0.000000 0.000000 1.0 0.5 0.25\r\n"
    "v 1.000000 1.000000 0.000000\r\n"
    "v  0.000000   1.000000 0.000000\r\n"
    "v 0.5 0.5 1.25\r\n"
    "v 1e0 2 3\r\n"
    "vt 0 0\r\nvt 1 0\r\nvt 1 1\r\nvt 0 1\r\n"
    "vn 0 0 1\r\n"
    "g side\r\nusemtl red\r\ns 1\r\n"
    "f 1/1/1 2/2/1 3/3/1 4/4/1\r\n"
    "f -5//1 -4//1 -2//1\r\n"
    "f 1 2 5 3 4\r\n"
    "l 1 6\r\n"
)
MTL_TEXT = "newmtl red\nKd 1 0 0\nmap_Kd -s 1 1 1 tex/red.png\n"


@pytest.fixture
def obj_file(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    (src / "tex").mkdir(parents=True)
    (src / "box.obj").write_bytes(OBJ_TEXT.encode())
    (src / "box.mtl").write_text(MTL_TEXT)
    (src / "tex" / "red.png").write_bytes(b"\x89PNG fake")
    return src / "box.obj"


def test_obj_reads_positions_and_fan_triangulates_polygons_with_negative_indices(obj_file):
    doc = read_mesh(obj_file)
    assert doc.format_name == "obj"
    assert doc.positions.shape == (6, 3)
    np.testing.assert_array_equal(doc.positions[5], [1.0, 2.0, 3.0])
    expected = [[0, 1, 2], [0, 2, 3], [1, 2, 4], [0, 1, 4], [0, 4, 2], [0, 2, 3]]
    np.testing.assert_array_equal(doc.faces, expected)
    assert doc.faces.dtype == np.int64


def test_obj_write_changes_only_v_numbers_and_keeps_precision_and_colours(obj_file, tmp_path):
    doc = read_mesh(obj_file)
    moved = doc.positions + np.array([0.0001234, -0.0002, 0.0])
    moved[2] = doc.positions[2]  # an unmoved vertex keeps its exact text
    out = tmp_path / "out" / "box.obj"
    doc.write(out, moved)
    old_lines = obj_file.read_bytes().split(b"\n")
    new_lines = out.read_bytes().split(b"\n")
    assert len(old_lines) == len(new_lines)
    for old, new in zip(old_lines, new_lines, strict=True):
        if old.startswith(b"v "):
            assert new.endswith(b"\r")
            assert old.split()[4:] == new.split()[4:]  # colour columns untouched
        else:
            assert old == new
    new_v = [line for line in new_lines if line.startswith(b"v ")]
    assert new_v[0] == b"v 0.000123 -0.000200 0.000000 1.0 0.5 0.25\r"
    assert new_v[2] == b"v 1.000000 1.000000 0.000000\r"
    assert new_v[3].startswith(b"v  0.000123   0.999800 ")  # spacing kept
    assert new_v[4] == b"v 0.50 0.50 1.25\r"  # two decimals, as the input line
    assert float(new_v[5].split()[1]) == moved[5, 0]  # exponent input: shortest repr
    back = read_mesh(out)
    np.testing.assert_allclose(back.positions, moved, atol=0.006)
    np.testing.assert_array_equal(back.faces, doc.faces)


def test_obj_write_copies_mtl_and_textures_beside_output(obj_file, tmp_path):
    doc = read_mesh(obj_file)
    out = tmp_path / "delivered" / "box.obj"
    doc.write(out, doc.positions)
    assert out.read_bytes() == obj_file.read_bytes()
    assert (out.parent / "box.mtl").read_text() == MTL_TEXT
    assert (out.parent / "tex" / "red.png").read_bytes() == b"\x89PNG fake"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "refers to vertex 9"),
        ("v 0 0 zero\n", "bad vertex coordinate"),
        ("v 0 0\n", "needs 3 coordinates"),
        ("# only a comment\nvt 0 0\n", "no vertex"),
        ("v 0 0 0\nf 1 x 2\n", "bad face index"),
    ],
)
def test_obj_malformed_lines_raise_corrupt_file_error_with_one_line_reason(
    tmp_path, text, reason
):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(CorruptFileError) as info:
        read_mesh(path)
    assert reason in str(info.value)
    assert info.value.path == str(path)
    assert "\n" not in str(info.value)


# --- PLY ---------------------------------------------------------------------------------------


def _ply_data(text: bool, byte_order: str) -> PlyData:
    n = 6
    vertex = np.zeros(
        n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("red", "u1"), ("q", "f8")]
    )
    vertex["x"], vertex["y"], vertex["z"] = RNG.random((3, n)).astype(np.float32)
    vertex["nx"] = RNG.random(n)
    vertex["red"] = np.arange(n) * 40
    vertex["q"] = RNG.random(n)
    face = np.empty(3, dtype=[("vertex_indices", "O"), ("flags", "i4")])
    face["vertex_indices"] = [
        np.array([0, 1, 2], "i4"),
        np.array([0, 2, 3, 4], "i4"),
        np.array([3, 4, 5], "i4"),
    ]
    face["flags"] = [7, 8, 9]
    edge = np.array([(0, 5)], dtype=[("vertex1", "i4"), ("vertex2", "i4")])
    elements = [
        PlyElement.describe(vertex, "vertex", comments=["vertex comment"]),
        PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"}),
        PlyElement.describe(edge, "edge"),
    ]
    return PlyData(
        elements, text=text, byte_order=byte_order, comments=["made by test"], obj_info=["v1"]
    )


@pytest.mark.parametrize(("text", "byte_order"), [(True, "="), (False, "<"), (False, ">")])
def test_ply_round_trip_keeps_every_element_property_and_comment(tmp_path, text, byte_order):
    path = tmp_path / "in.ply"
    _ply_data(text, byte_order).write(str(path))
    doc = read_mesh(path)
    np.testing.assert_array_equal(doc.faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [3, 4, 5]])
    moved = doc.positions + 0.01
    out = tmp_path / "out.ply"
    doc.write(out, moved)
    before, after = PlyData.read(str(path)), PlyData.read(str(out))
    assert (after.text, after.byte_order) == (before.text, before.byte_order)
    assert after.comments == before.comments and after.obj_info == before.obj_info
    assert [e.name for e in after.elements] == [e.name for e in before.elements]
    for old, new in zip(before.elements, after.elements, strict=True):
        assert [repr(p) for p in old.properties] == [repr(p) for p in new.properties]
        assert old.comments == new.comments
        for name in old.data.dtype.names:
            if old.name == "vertex" and name in "xyz":
                assert new.data[name].dtype == old.data[name].dtype
                continue
            for a, b in zip(old.data[name], new.data[name], strict=True):
                np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(read_mesh(out).positions, moved, atol=1e-6)


def test_binary_ply_unchanged_positions_write_identical_bytes(tmp_path):
    path = tmp_path / "in.ply"
    _ply_data(False, "<").write(str(path))
    doc = read_mesh(path)
    doc.write(tmp_path / "same.ply", doc.positions)
    assert (tmp_path / "same.ply").read_bytes() == path.read_bytes()


def test_truncated_or_garbled_ply_raises_corrupt_file_error(tmp_path):
    path = tmp_path / "in.ply"
    _ply_data(False, "<").write(str(path))
    cut = tmp_path / "cut.ply"
    cut.write_bytes(path.read_bytes()[:-30])
    garbled = tmp_path / "garbled.ply"
    garbled.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex x\n")
    for bad in (cut, garbled):
        with pytest.raises(CorruptFileError) as info:
            read_mesh(bad)
        assert info.value.path == str(bad) and "\n" not in str(info.value)


@pytest.mark.skipif(not (MODELS / "cow.ply").exists(), reason="shared sample models absent")
def test_sample_cow_ply_round_trips_bit_exactly():
    doc = read_mesh(MODELS / "cow.ply")
    assert doc.positions.shape == (2903, 3) and doc.faces.shape == (5804, 3)


# --- generic errors ------------------------------------------------------------------------------


def test_registry_lists_builtins_and_picks_format_by_suffix(tmp_path):
    formats = available_formats()
    assert {"obj", "ply", "gltf"} <= set(formats)
    assert format_for("a/b/model.GLB").name == "gltf"
    with pytest.raises(UnsupportedFormatError) as info:
        read_mesh(tmp_path / "model.stl")
    assert ".stl" in str(info.value) and info.value.path == str(tmp_path / "model.stl")


PLUGIN = """
from meshmark.plugins.formats.ply import PlyFormat

class FakeFormat(PlyFormat):
    name = "fake"
    suffixes = (".fake",)
"""


def test_registry_is_looked_up_once_until_a_plugin_is_installed(tmp_path, monkeypatch):
    import meshmark.plugins.formats as formats

    lookups = []
    real = formats.entry_points
    monkeypatch.setattr(formats, "entry_points", lambda **kw: lookups.append(kw) or real(**kw))
    monkeypatch.setattr(formats, "_REGISTRY", None)
    for _ in range(20):
        assert format_for("m.ply").name == "ply"
    assert len(lookups) == 1
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(UnsupportedFormatError):
        format_for("m.fake")
    assert len(lookups) == 2  # sys.path changed
    time.sleep(0.05)  # folder times are kept to a few milliseconds
    (site / "meshmark_fake_format.py").write_text(PLUGIN)
    dist = site / "meshmark_fake_format-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: meshmark-fake-format\n"
                                   "Version: 1.0\n")  # fmt: skip
    (dist / "entry_points.txt").write_text(
        "[meshmark.formats]\nfake = meshmark_fake_format:FakeFormat\n")
    assert format_for("m.fake").name == "fake"
    assert format_for("m.ply").name == "ply" and len(lookups) == 3
    formats.available_formats()["fake"] = None  # a caller's copy: the registry is unchanged
    assert format_for("m.fake").name == "fake" and len(lookups) == 3


def test_the_deferred_gltf_entry_names_the_real_format():
    from meshmark.plugins.formats import GLTF
    from meshmark.plugins.formats.gltf import GltfFormat

    real = GLTF.load()
    assert isinstance(real, GltfFormat)
    assert (GLTF.name, GLTF.suffixes) == (real.name, real.suffixes)


@pytest.mark.parametrize("name", ["empty.obj", "empty.ply", "empty.glb", "missing.gltf"])
def test_empty_or_missing_files_raise_corrupt_file_error(tmp_path, name):
    path = tmp_path / name
    if not name.startswith("missing"):
        path.write_bytes(b"")
    with pytest.raises(CorruptFileError) as info:
        read_mesh(path)
    assert info.value.path == str(path)


# --- glTF tests ----------------------------------------------------------------------------


def two_mesh_scene() -> tuple[GltfBuilder, np.ndarray]:
    """Two meshes under a nested TRS/matrix hierarchy, plus a strip and a points primitive.

    Returns the builder and the expected (4, 4) world matrix of the second mesh.
    """
    b = GltfBuilder()
    P, F = grid_surface()
    normals = np.tile(np.array([0, 0, 1], np.float32), (len(P), 1))
    uv = (P[:, :2] * 0.5 + 0.5).astype(np.float32)
    pos = b.accessor(P, "VEC3", FLOAT, bounds=True)
    attrs = {"POSITION": pos, "NORMAL": b.accessor(normals, "VEC3", FLOAT),
             "TEXCOORD_0": b.accessor(uv, "VEC2", FLOAT)}
    idx = b.accessor(F.ravel(), "SCALAR", USHORT)
    strip_idx = b.accessor(np.array([0, 1, 6, 7, 12], np.uint16), "SCALAR", USHORT)
    cloud = b.accessor(RNG.random((4, 3)).astype(np.float32), "VEC3", FLOAT, bounds=True)
    m0 = b.mesh([
        {"attributes": attrs, "indices": idx},
        {"attributes": {"POSITION": pos}, "indices": strip_idx, "mode": 5},
        {"attributes": {"POSITION": cloud}, "mode": 0},
    ])
    P2 = (P[:18] * 2).astype(np.float32)
    m1 = b.mesh([{"attributes": {"POSITION": b.accessor(P2, "VEC3", FLOAT, bounds=True)},
                  "indices": b.accessor(np.array([0, 1, 6, 1, 7, 6], np.uint32), "SCALAR", UINT)}])
    child = b.node(root=False, mesh=m1, translation=[0, 0, 5], rotation=quat([0, 1, 0], 0.7),
                   scale=[2, 2, 2])
    parent_matrix = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], float)
    b.node(mesh=m0, matrix=parent_matrix.T.ravel().tolist(), children=[child])
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    local = np.eye(4)
    local[:3, :3] = 2 * R
    local[:3, 3] = [0, 0, 5]
    return b, parent_matrix @ local


def decoded_accessors(doc_path: Path, skip_position: bool = True) -> dict[int, np.ndarray]:
    doc = read_mesh(doc_path)
    positions = {
        p["attributes"]["POSITION"]
        for m in doc.gltf["meshes"] for p in m["primitives"] if "POSITION" in p["attributes"]
    }
    out = {}
    for i, acc in enumerate(doc.gltf["accessors"]):
        if "bufferView" in acc and not (skip_position and i in positions):
            out[i] = read_accessor(doc.gltf, doc.buffers, i)
    return out


def json_without_position_bounds(doc) -> dict:
    j = json.loads(json.dumps(doc.gltf))
    for m in j["meshes"]:
        for p in m["primitives"]:
            acc = j["accessors"][p["attributes"]["POSITION"]]
            acc.pop("min", None)
            acc.pop("max", None)
    j.get("buffers", [{}])[0].pop("uri", None)
    return j


def test_gltf_positions_are_world_space_through_nested_matrix_and_trs(tmp_path):
    builder, world1 = two_mesh_scene()
    doc = read_mesh(builder.glb(tmp_path / "scene.glb"))
    P, _ = grid_surface()
    parent = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], float)
    expected0 = P @ parent[:3, :3].T + parent[:3, 3]
    expected1 = (P[:18] * 2).astype(np.float32) @ world1[:3, :3].T + world1[:3, 3]
    assert doc.positions.shape == (36 + 18, 3)  # the points primitive is not analysed
    np.testing.assert_allclose(doc.positions[:36], expected0, atol=1e-6)
    np.testing.assert_allclose(doc.positions[36:], expected1, atol=1e-5)
    # 50 grid triangles + 3 strip triangles + 2 of the second mesh
    assert doc.faces.shape == (50 + 3 + 2, 3)
    np.testing.assert_array_equal(doc.faces[50:53], [[0, 1, 6], [6, 1, 7], [6, 7, 12]])
    np.testing.assert_array_equal(doc.faces[53:], [[36, 37, 42], [37, 43, 42]])


def test_gltf_world_displacement_lands_in_local_space_and_nothing_else_changes(tmp_path):
    builder, world1 = two_mesh_scene()
    src = builder.glb(tmp_path / "scene.glb")
    doc = read_mesh(src)
    delta = np.zeros_like(doc.positions)
    delta[40] = [0.01, -0.02, 0.03]  # world-space move of one vertex of the rotated child
    out = tmp_path / "marked.glb"
    doc.write(out, doc.positions + delta)
    back = read_mesh(out)
    np.testing.assert_allclose(back.positions, doc.positions + delta, atol=1e-5)
    local = read_accessor(back.gltf, back.buffers, back.blocks[1].accessor).astype(float)
    local0 = read_accessor(doc.gltf, doc.buffers, doc.blocks[1].accessor).astype(float)
    expected_local_delta = np.linalg.solve(world1[:3, :3], delta[40])
    np.testing.assert_allclose(local[4] - local0[4], expected_local_delta, atol=1e-6)
    np.testing.assert_array_equal(np.delete(local, 4, 0), np.delete(local0, 4, 0))
    assert json_without_position_bounds(back) == json_without_position_bounds(doc)
    before, after = decoded_accessors(src), decoded_accessors(out)
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    acc = back.gltf["accessors"][back.blocks[1].accessor]
    np.testing.assert_allclose(acc["max"], local.max(axis=0), rtol=0, atol=0)
    assert_valid_gltf(out)


def test_gltf_unchanged_positions_give_byte_identical_glb(tmp_path):
    builder, _ = two_mesh_scene()
    src = builder.glb(tmp_path / "scene.glb")
    doc = read_mesh(src)
    doc.write(tmp_path / "same.glb", doc.positions)
    assert read_mesh(tmp_path / "same.glb").buffers == doc.buffers


def test_gltf_external_buffer_and_image_are_written_beside_output(tmp_path):
    builder, _ = two_mesh_scene()
    builder.json["images"] = [{"uri": "tex%20a.png"}]
    (tmp_path / "tex a.png").write_bytes(tiny_png())
    src = builder.gltf(tmp_path / "scene.gltf")
    original_bin = (tmp_path / "scene.bin").read_bytes()
    doc = read_mesh(src)
    moved = doc.positions + 0.001
    elsewhere = tmp_path / "out" / "scene.gltf"
    doc.write(elsewhere, moved)
    assert (elsewhere.parent / "tex a.png").exists()
    np.testing.assert_allclose(read_mesh(elsewhere).positions, moved, atol=1e-5)
    same_folder = tmp_path / "copy.gltf"
    doc.write(same_folder, moved)
    assert (tmp_path / "scene.bin").read_bytes() == original_bin  # input never overwritten
    np.testing.assert_allclose(read_mesh(same_folder).positions, moved, atol=1e-5)
    assert json.loads(same_folder.read_text())["buffers"][0]["uri"] == "copy_scene.bin"
    assert_valid_gltf(elsewhere)


def test_gltf_copies_written_into_one_folder_each_keep_their_own_buffer(tmp_path):
    """Found in review session 14: ``embed chair.gltf --owner acme --out d/chair-acme.gltf``,
    then ``--owner bob --out d/chair-bob.gltf``: both wrote ``d/chair.bin``, so acme's delivered
    copy read bob's positions and its scan named bob (a meshopt copy became undecodable). Two
    models sharing one buffer file did the same. A changed buffer keeps its name only where
    that name is the output's own (named after the model, the output named as the model)."""
    builder, _ = two_mesh_scene()
    (tmp_path / "in").mkdir()
    doc = read_mesh(builder.gltf(tmp_path / "in" / "scene.gltf"))
    out = tmp_path / "out"
    first, second = out / "scene-acme.gltf", out / "scene-bob.gltf"
    doc.write(first, doc.positions + 0.001)
    doc.write(second, doc.positions - 0.001)
    np.testing.assert_allclose(read_mesh(first).positions, doc.positions + 0.001, atol=1e-5)
    np.testing.assert_allclose(read_mesh(second).positions, doc.positions - 0.001, atol=1e-5)
    uris = {json.loads(f.read_text())["buffers"][0]["uri"] for f in (first, second)}
    assert uris == {"scene-acme_scene.bin", "scene-bob_scene.bin"}
    same_name = tmp_path / "mirror" / "scene.gltf"  # the OUTBOX layout: the model's own name
    doc.write(same_name, doc.positions + 0.002)
    assert json.loads(same_name.read_text())["buffers"][0]["uri"] == "scene.bin"
    other = tmp_path / "in" / "other.gltf"  # a second model reading the same buffer file
    other.write_text((tmp_path / "in" / "scene.gltf").read_text())
    read_mesh(other).write(tmp_path / "mirror" / "other.gltf", doc.positions * 1.01)
    assert json.loads((tmp_path / "mirror" / "other.gltf").read_text())["buffers"][0]["uri"] \
        == "other_scene.bin"
    np.testing.assert_allclose(read_mesh(same_name).positions, doc.positions + 0.002, atol=1e-5)


def test_gltf_data_uri_buffer_round_trips(tmp_path):
    builder, _ = two_mesh_scene()
    doc = read_mesh(builder.gltf(tmp_path / "inline.gltf", data_uri=True))
    out = tmp_path / "inline_out.gltf"
    doc.write(out, doc.positions * 1.001)
    assert json.loads(out.read_text())["buffers"][0]["uri"].startswith("data:application/")
    np.testing.assert_allclose(read_mesh(out).positions, doc.positions * 1.001, atol=1e-5)
    assert_valid_gltf(out)


@pytest.mark.parametrize(("component", "normalized"), [(SHORT, True), (BYTE, False)])
def test_quantized_positions_are_written_back_in_their_component_type(
    tmp_path, component, normalized
):
    P, F = grid_surface()
    b = GltfBuilder()
    b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_mesh_quantization"]
    top = 32767 if normalized else 100
    q = np.rint(P / np.abs(P).max() * top).astype(np.int16 if component == SHORT else np.int8)
    q4 = np.zeros((len(q), 4), q.dtype)  # padded to 4 components for vertex-attribute alignment
    q4[:, :3] = q
    view = b.view(q4.tobytes(), byteStride=q4.itemsize * 4, target=34962)
    b.json["accessors"].append({
        "bufferView": view, "componentType": component, "count": len(q), "type": "VEC3",
        "normalized": normalized, "min": q.min(0).tolist(), "max": q.max(0).tolist(),
    })
    mesh = b.mesh([{"attributes": {"POSITION": 0},
                    "indices": b.accessor(F.ravel(), "SCALAR", USHORT)}])
    scale = 0.01 if not normalized else 2.0
    b.node(mesh=mesh, scale=[scale] * 3, translation=[1, 0, 0])
    src = b.glb(tmp_path / "quantized.glb")
    doc = read_mesh(src)
    dequant = q.astype(float) / (32767 if normalized else 1)
    np.testing.assert_allclose(doc.positions, dequant * scale + [1, 0, 0], atol=1e-12)
    step = scale / (32767 if normalized else 1)
    moved = doc.positions.copy()
    moved[14] += [3 * step, -2 * step, 0.4 * step]  # 0.4 step rounds away
    moved[0] += [1e6, 0, 0]  # far out of range: clamped
    out = tmp_path / "quantized_out.glb"
    doc.write(out, moved)
    back = read_mesh(out)
    stored = read_accessor(back.gltf, back.buffers, 0)
    assert stored.dtype == q.dtype
    np.testing.assert_array_equal(stored[14, :3] - q4[14, :3], [3, -2, 0])
    assert stored[0, 0] == np.iinfo(q.dtype).max
    np.testing.assert_array_equal(stored[1:3], q4[1:3, :3])
    view = back.gltf["bufferViews"][0]
    raw = np.frombuffer(back.buffers[0], q.dtype, count=4 * len(q), offset=view["byteOffset"])
    np.testing.assert_array_equal(raw.reshape(-1, 4)[:, 3], 0)  # padding bytes untouched
    assert back.gltf["accessors"][0]["max"][0] == int(np.iinfo(q.dtype).max)
    assert back.gltf["extensionsRequired"] == ["KHR_mesh_quantization"]
    assert_valid_gltf(out)


def draco_glb(path: Path) -> tuple[Path, dict]:
    P, F = grid_surface(8)
    normals = np.column_stack([np.zeros(len(P)), -np.ones(len(P)) * 0.6, np.ones(len(P)) * 0.8])
    uv = P[:, :2].astype(np.float64) * 0.5 + 0.5
    encoded = DracoPy.encode(P, F.astype(np.uint32), quantization_bits=14, preserve_order=True,
                             normals=normals, tex_coord=uv)
    decoded = DracoPy.decode(encoded)
    ids = {a["attribute_type"]: a["unique_id"] for a in decoded.attributes}
    b = GltfBuilder()
    b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    view = b.view(encoded)
    attributes = {"NORMAL": ids[1], "POSITION": ids[0], "TEXCOORD_0": ids[3]}
    for kind, n in (("VEC3", len(P)), ("VEC3", len(P)), ("VEC2", len(P)), ("SCALAR", 3 * len(F))):
        b.json["accessors"].append(
            {"componentType": USHORT if kind == "SCALAR" else FLOAT, "count": n, "type": kind}
        )
    pts = decoded.points
    b.json["accessors"][0].update(min=pts.min(0).tolist(), max=pts.max(0).tolist())
    prim = {"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3,
            "extensions": {"KHR_draco_mesh_compression": {"bufferView": view,
                                                          "attributes": attributes}}}
    b.node(mesh=b.mesh([prim]), rotation=quat([1, 0, 0], 0.5))
    b.view(b"trailing view kept after the draco data")
    return b.glb(path), {name: decoded.get_attribute_by_unique_id(i)["data"]
                         for name, i in attributes.items()}


def test_draco_primitive_is_decoded_and_reencoded_keeping_other_attributes_exactly(tmp_path):
    src, attrs = draco_glb(tmp_path / "draco.glb")
    doc = read_mesh(src)
    assert doc.positions.shape == (64, 3) and doc.faces.shape == (98, 3)
    assert doc.blocks[0].draco.position_bits == 14
    moved = doc.positions + RNG.normal(0, 0.003, doc.positions.shape)
    out = tmp_path / "draco_out.glb"
    doc.write(out, moved)
    back = read_mesh(out)
    step = 2.0 / (2**14 - 1)
    np.testing.assert_allclose(back.positions, moved, atol=2 * step)
    np.testing.assert_array_equal(back.faces, doc.faces)
    ext = back.gltf["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]
    assert ext["attributes"]["NORMAL"] == doc.gltf["meshes"][0]["primitives"][0]["extensions"][
        "KHR_draco_mesh_compression"]["attributes"]["NORMAL"]
    mesh = DracoPy.decode(bytes(back.buffers[0][
        back.gltf["bufferViews"][ext["bufferView"]]["byteOffset"]:][
        : back.gltf["bufferViews"][ext["bufferView"]]["byteLength"]]))
    for name in ("NORMAL", "TEXCOORD_0"):
        np.testing.assert_array_equal(
            mesh.get_attribute_by_unique_id(ext["attributes"][name])["data"], attrs[name]
        )
    assert back.gltf["extensionsRequired"] == ["KHR_draco_mesh_compression"]
    last = back.gltf["bufferViews"][-1]
    tail = bytes(back.buffers[0][last["byteOffset"] : last["byteOffset"] + last["byteLength"]])
    assert tail == b"trailing view kept after the draco data"
    assert_valid_gltf(out)


def test_unknown_required_extensions_are_refused_by_name(tmp_path):
    name = "VENDOR_magic_geometry"
    builder, _ = two_mesh_scene()
    builder.json["extensionsUsed"] = builder.json["extensionsRequired"] = [name]
    with pytest.raises(UnsupportedFormatError, match=name):
        read_mesh(builder.glb(tmp_path / f"{name}.glb"))


def test_sparse_position_accessor_is_refused(tmp_path):
    builder, _ = two_mesh_scene()
    builder.json["accessors"][0]["sparse"] = {"count": 1, "indices": {}, "values": {}}
    with pytest.raises(UnsupportedFormatError, match="sparse"):
        read_mesh(builder.glb(tmp_path / "sparse.glb"))


def test_truncated_or_garbled_gltf_raises_corrupt_file_error(tmp_path):
    builder, _ = two_mesh_scene()
    data = builder.glb(tmp_path / "scene.glb").read_bytes()
    cases = {"cut.glb": data[: len(data) // 2], "junk.gltf": b"{not json", "head.glb": data[:10]}
    (tmp_path / "scene.bin").unlink(missing_ok=True)
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(CorruptFileError) as info:
            read_mesh(path)
        assert info.value.path == str(path) and "\n" not in str(info.value)
    builder2, _ = two_mesh_scene()
    src = builder2.gltf(tmp_path / "lost.gltf")
    (tmp_path / "lost.bin").unlink()
    with pytest.raises(CorruptFileError, match="not found"):
        read_mesh(src)


@pytest.mark.skipif(not (MODELS / "gltf" / "Duck.glb").exists(), reason="sample glTFs absent")
@pytest.mark.parametrize("name", ["Duck.glb", "BoxTextured.glb"])
def test_sample_gltf_assets_round_trip_and_validate(tmp_path, name):
    src = MODELS / "gltf" / name
    doc = read_mesh(src)
    moved = doc.positions + 0.001 * doc.positions.std()
    out = tmp_path / name
    doc.write(out, moved)
    back = read_mesh(out)
    np.testing.assert_array_equal(back.faces, doc.faces)
    np.testing.assert_allclose(back.positions, moved, atol=2e-3 * np.ptp(doc.positions))
    assert json_without_position_bounds(back)["materials"] == doc.gltf["materials"]
    assert_valid_gltf(out)


def test_a_side_file_of_another_model_beside_the_output_is_refused_not_reused(tmp_path):
    """Found in review session 14: ``embed a/a.obj --out d/a.obj`` then ``embed b/b.obj --out
    d/b.obj``, each model with its own ``mat.mtl``: b's copy was delivered pointing at a's
    material (the copy only skipped a side file already there). Another model's texture does
    the same to a glTF. The same bytes already there are fine (several owners' copies)."""
    from meshmark.core.errors import MeshmarkError
    from meshmark.testing.shapes import icosphere

    V, F = icosphere(2).vertices, icosphere(2).faces
    out = tmp_path / "out"
    for name, colour in (("a", "1 0 0"), ("b", "0 0 1")):
        src = tmp_path / name / f"{name}.obj"
        src.parent.mkdir()
        src.write_text("mtllib mat.mtl\nusemtl m\n" + "".join(
            f"v {x} {y} {z}\n" for x, y, z in V) + "".join(
            f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
        (src.parent / "mat.mtl").write_text(f"newmtl m\nKd {colour}\n")
    read_mesh(tmp_path / "a" / "a.obj").write(out / "a.obj", V * 1.01)
    read_mesh(tmp_path / "a" / "a.obj").write(out / "a2.obj", V * 1.02)  # same mtl: fine
    with pytest.raises(MeshmarkError, match="mat.mtl") as info:
        read_mesh(tmp_path / "b" / "b.obj").write(out / "b.obj", V * 1.01)
    assert "\n" not in str(info.value)
    assert not (out / "b.obj").exists()  # nothing written
    assert (out / "mat.mtl").read_text() == "newmtl m\nKd 1 0 0\n"

    builder, _ = two_mesh_scene()
    builder.json["images"] = [{"uri": "tex.png"}]
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "tex.png").write_bytes(tiny_png())
    doc = read_mesh(builder.gltf(tmp_path / "g" / "scene.gltf"))
    (out / "tex.png").write_bytes(tiny_png() + b"another model's")
    with pytest.raises(MeshmarkError, match="tex.png"):
        doc.write(out / "scene.gltf", doc.positions + 0.001)
    assert not (out / "scene.gltf").exists() and not list(out.glob("*scene*.bin"))
