"""meshopt-compressed glTF (EXT_/KHR_meshopt_compression): read, and written back in the same
encoding with only the position data changed.

Real fixtures come from gltfpack and gltf-transform (npm, see ``npm_tools``); hand-built ones
from the Python ``meshopt`` encoder cover every mode and filter and the malformed cases.
"""

from __future__ import annotations

import json
from pathlib import Path

import DracoPy
import meshopt
import numpy as np
import pytest
from meshfiles import bumpy_sphere, glb_bytes, meshopt_gltf_document
from npm_tools import gltf_json, js_decode, run

from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.scan import scan_file
from meshmark.plugins.formats import read_mesh
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.gltf import read_accessor
from meshmark.plugins.formats.gltf.meshopt_views import exponential_rows
from meshmark.testing.gltf import FLOAT, UINT, GltfBuilder, tiny_png

try:
    from gltf_validator import assert_valid_gltf
except ImportError:  # tests collected as a package
    from tests.gltf_validator import assert_valid_gltf

NAMES = ("EXT_meshopt_compression", "KHR_meshopt_compression")


def plain_glb(path: Path, seed: int = 7) -> Path:
    """An uncompressed textured GLB (positions, normals, UVs, material) for the npm tools."""
    V, F = bumpy_sphere(4, seed=seed)
    N = V / np.linalg.norm(V, axis=1, keepdims=True)
    b = GltfBuilder()
    attrs = {
        "POSITION": b.accessor(V.astype(np.float32), "VEC3", FLOAT, bounds=True),
        "NORMAL": b.accessor(N.astype(np.float32), "VEC3", FLOAT),
        "TEXCOORD_0": b.accessor((V[:, :2] * 0.3 + 0.5).astype(np.float32), "VEC2", FLOAT),
    }
    image = b.view(tiny_png(), **{})
    b.json["images"] = [{"bufferView": image, "mimeType": "image/png"}]
    b.json["textures"] = [{"source": 0}]
    b.json["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    prim = {"attributes": attrs, "indices": b.accessor(F.astype(np.uint32).ravel(), "SCALAR", UINT),
            "material": 0}  # fmt: skip
    b.node(mesh=b.mesh([prim]), translation=[1.0, 2.0, 3.0])
    return b.glb(path)


# name -> (tool, output file name, options)
TOOLS = {
    "gltfpack-cc": ("gltfpack", "m.glb", ["-cc"]),
    "gltfpack-float-exponential": ("gltfpack", "m.gltf", ["-cc", "-vpf"]),
    "gltfpack-interleaved-normalized": ("gltfpack", "m.glb", ["-c", "-vi", "-vpn"]),
    "gltfpack-fallback": ("gltfpack", "m.glb", ["-cf"]),
    "gltfpack-khr": ("gltfpack", "m.glb", ["-cc", "-ce", "khr"]),
    "gltf-transform": ("gltf-transform", "m.glb", []),
}


def compressed(tmp: Path, name: str) -> Path:
    tool, out_name, options = TOOLS[name]
    source = plain_glb(tmp / "plain.glb")
    out = tmp / "packed" / out_name
    out.parent.mkdir()
    if tool == "gltfpack":
        run("gltfpack", "-i", source, "-o", out, *options)
    else:
        run("gltf-transform", "meshopt", source, out)
    return out


def position_views(doc) -> set[int]:
    return {
        doc.gltf["accessors"][p["attributes"]["POSITION"]]["bufferView"]
        for m in doc.gltf["meshes"] for p in m["primitives"]
    }  # fmt: skip


def extension(view: dict) -> tuple[str, dict] | None:
    """(name, extension object) of a compressed view, None for a plain one."""
    found = [(n, view["extensions"][n]) for n in NAMES if n in view.get("extensions", {})]
    return found[0] if found else None


def stream(doc, view: dict) -> bytes:
    """A compressed view's stream, from the buffers as stored on disk."""
    _, ext = extension(view)
    start = ext.get("byteOffset", 0)
    return bytes(doc.meshopt.stored[ext["buffer"]][start : start + ext["byteLength"]])


def plain_view(doc, index: int) -> bytes:
    """An uncompressed view's bytes as stored on disk."""
    view = doc.gltf["bufferViews"][index]
    start = view.get("byteOffset", 0)
    return bytes(doc.meshopt.stored[view["buffer"]][start : start + view["byteLength"]])


def decoded_view(doc, index: int) -> bytes:
    view = doc.gltf["bufferViews"][index]
    start = view.get("byteOffset", 0)
    return bytes(doc.buffers[view["buffer"]][start : start + view["byteLength"]])


def comparable_json(path: Path) -> dict:
    """The JSON without what a position write may change: position bounds, the streams'
    offsets and lengths, buffer lengths and external buffer names."""
    j = gltf_json(path)
    for m in j["meshes"]:
        for p in m["primitives"]:
            j["accessors"][p["attributes"]["POSITION"]].pop("min", None)
            j["accessors"][p["attributes"]["POSITION"]].pop("max", None)
    for view in j["bufferViews"]:
        for name in NAMES:
            view.get("extensions", {}).get(name, {}).pop("byteOffset", None)
            view.get("extensions", {}).get(name, {}).pop("byteLength", None)
    for buf in j["buffers"]:
        buf.pop("byteLength", None)
        buf.pop("uri", None)
    return j


def interior_rows(stored: np.ndarray, margin: int = 64) -> np.ndarray:
    """Rows whose quantised values are far from their integer type's limits (no clamping)."""
    if stored.dtype.kind == "f":
        return np.ones(len(stored), bool)
    info = np.iinfo(stored.dtype)
    s = stored.astype(np.int64)
    return np.all((s >= info.min + margin) & (s <= info.max - margin), axis=1)


@pytest.mark.parametrize("name", list(TOOLS))
def test_marked_copy_keeps_its_meshopt_encoding_and_changes_only_positions(tmp_path, name):
    src = compressed(tmp_path, name)
    doc = read_mesh(src)
    assert doc.meshopt is not None
    (pos_view,) = position_views(doc)
    accessor = doc.gltf["accessors"][doc.blocks[0].accessor]
    stored_before = read_accessor(doc.gltf, doc.buffers, doc.blocks[0].accessor)
    rng = np.random.default_rng(3)
    extent = float(np.ptp(doc.positions, axis=0).max())
    delta = np.zeros_like(doc.positions)
    movable = np.flatnonzero(interior_rows(stored_before))
    assert len(movable) > len(doc.positions) // 2
    chosen = rng.choice(movable, size=len(movable) // 2, replace=False)
    delta[chosen] = rng.normal(0, 1e-3 * extent, (len(chosen), 3))
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    doc.write(out, doc.positions + delta)
    back = read_mesh(out)

    assert_valid_gltf(out)
    assert comparable_json(out) == comparable_json(src)  # extensions, nodes, modes, filters...
    # every other compressed view: the very same stream bytes; plain views (the image) too
    for i, view in enumerate(doc.gltf["bufferViews"]):
        if extension(view) and i != pos_view:
            assert stream(back, back.gltf["bufferViews"][i]) == stream(doc, view), i
        elif not extension(view):
            assert plain_view(back, i) == plain_view(doc, i), i
    assert any(not extension(v) for v in doc.gltf["bufferViews"])  # the PNG's view
    assert stream(back, back.gltf["bufferViews"][pos_view]) != stream(
        doc, doc.gltf["bufferViews"][pos_view])  # fmt: skip
    # every other accessor decodes to the input's values (interleaved neighbours included)
    for i, acc in enumerate(doc.gltf["accessors"]):
        if i != doc.blocks[0].accessor and "bufferView" in acc:
            before = read_accessor(doc.gltf, doc.buffers, i)
            np.testing.assert_array_equal(read_accessor(back.gltf, back.buffers, i), before)
    np.testing.assert_array_equal(back.faces, doc.faces)
    # positions: same type and transform, moved by the displacement up to the input's grid
    new_acc = back.gltf["accessors"][back.blocks[0].accessor]
    for key in ("componentType", "normalized", "type", "byteOffset"):
        assert new_acc.get(key) == accessor.get(key)
    stored = read_accessor(back.gltf, back.buffers, back.blocks[0].accessor)
    assert stored.dtype == stored_before.dtype
    np.testing.assert_array_equal(np.delete(stored, chosen, 0), np.delete(stored_before, chosen, 0))
    step = grid_step(doc, stored_before)
    error = np.abs(back.positions - (doc.positions + delta))
    assert error.max() <= step, (error.max(), step)
    assert np.abs(back.positions[chosen] - doc.positions[chosen]).max() > 5 * step
    # min/max are those of the stored values, as the spec asks
    assert new_acc["min"] == stored.min(axis=0).tolist()
    assert new_acc["max"] == stored.max(axis=0).tolist()
    # meshoptimizer's own JavaScript decoder reads the new stream as meshmark does
    _, ext = extension(back.gltf["bufferViews"][pos_view])
    js = js_decode(stream(back, back.gltf["bufferViews"][pos_view]), ext["count"],
                   ext["byteStride"], ext["mode"], ext.get("filter", "NONE"), tmp_path)  # fmt: skip
    assert js == decoded_view(back, pos_view)


def grid_step(doc, stored: np.ndarray) -> float:
    """World-space length of one quantisation step of the positions (x1.01 for rounding)."""
    world = doc.blocks[0].world[:3, :3]
    scale = float(np.abs(np.linalg.svd(world, compute_uv=False)).max())
    if stored.dtype.kind == "f":  # EXPONENTIAL: the coarsest mantissa step in use
        _, ext = extension(doc.gltf["bufferViews"][next(iter(position_views(doc)))])
        view = doc.gltf["bufferViews"][next(iter(position_views(doc)))]
        raw = np.frombuffer(meshopt.decode_gltf_buffer(
            stream(doc, view), ext["count"], ext["byteStride"], "ATTRIBUTES"), "<i4")
        return 1.01 * scale * 2.0 ** float((raw >> 24).max())  # fmt: skip
    accessor = doc.gltf["accessors"][doc.blocks[0].accessor]
    unit = np.iinfo(stored.dtype).max if accessor.get("normalized") else 1
    return 1.01 * scale / unit * np.sqrt(3) / 2


def test_fallback_buffer_with_data_carries_the_new_positions(tmp_path):
    src = compressed(tmp_path, "gltfpack-fallback")
    doc = read_mesh(src)
    out = tmp_path / "out" / "m.glb"
    out.parent.mkdir()
    doc.write(out, doc.positions * 1.001)
    back = read_mesh(out)
    fallback = next(i for i, b in enumerate(back.gltf["buffers"]) if "uri" in b)
    raw = (out.parent / back.gltf["buffers"][fallback]["uri"]).read_bytes()
    raw_before = (src.parent / doc.gltf["buffers"][fallback]["uri"]).read_bytes()
    (pos_view,) = position_views(doc)
    for i, view in enumerate(back.gltf["bufferViews"]):
        if view["buffer"] != fallback:
            continue
        start = view.get("byteOffset", 0)
        part = raw[start : start + view["byteLength"]]
        if i == pos_view:  # an extension-unaware loader sees the marked positions
            assert part == decoded_view(back, i)
            assert part != raw_before[start : start + view["byteLength"]]
        else:  # the rest as the input had it (gltfpack's index fallback is not rotated)
            assert part == raw_before[start : start + view["byteLength"]], i


def test_unchanged_positions_give_identical_streams(tmp_path):
    src = compressed(tmp_path, "gltfpack-cc")
    doc = read_mesh(src)
    doc.write(tmp_path / "same.glb", doc.positions)
    same = read_mesh(tmp_path / "same.glb")
    assert same.meshopt.stored == doc.meshopt.stored
    assert gltf_json(tmp_path / "same.glb") == gltf_json(src)


# --- hand-built files: every mode and filter, and malformed streams --------------------------


def every_filter_glb(path: Path) -> tuple[Path, dict]:
    """A GLB whose views use ATTRIBUTES with each filter, TRIANGLES and INDICES."""
    V, F = bumpy_sphere(3)
    rng = np.random.default_rng(5)
    normals = V / np.linalg.norm(V, axis=1, keepdims=True)
    quats = rng.normal(size=(len(V), 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    scalars = rng.normal(size=(len(V), 1)).astype(np.float32)
    document, blob = meshopt_gltf_document(V, F)
    ext = "EXT_meshopt_compression"
    n4 = np.column_stack([normals, np.ones(len(V))])
    extra = [  # (rows, accessor fields, filter)
        (meshopt.encode_filter_oct(n4, 4, 8), ("VEC3", 5120, True), "OCTAHEDRAL"),
        (meshopt.encode_filter_quat(quats, 8, 12), ("VEC4", 5122, True), "QUATERNION"),
        (meshopt.encode_filter_exp(scalars, 20, "Separate"), ("SCALAR", FLOAT, False),
         "EXPONENTIAL"),
    ]  # fmt: skip
    start = document["buffers"][1]["byteLength"]
    for rows, (kind, component, normalized), filt in extra:
        encoded = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
        offset = len(blob)
        blob += encoded + b"\0" * (-len(encoded) % 4)
        stride = rows.shape[1]
        document["bufferViews"].append({
            "buffer": 1, "byteOffset": start, "byteLength": len(rows) * stride,
            "byteStride": stride, "target": 34962, "extensions": {ext: {
                "buffer": 0, "byteOffset": offset, "byteLength": len(encoded),
                "byteStride": stride, "mode": "ATTRIBUTES", "filter": filt, "count": len(rows)}},
        })  # fmt: skip
        start += len(rows) * stride
        document["accessors"].append({"bufferView": len(document["bufferViews"]) - 1,
                                      "componentType": component, "count": len(rows),
                                      "type": kind, "normalized": normalized})  # fmt: skip
        if not normalized:
            document["accessors"][-1].pop("normalized")
    attributes = document["meshes"][0]["primitives"][0]["attributes"]
    attributes["NORMAL"], attributes["_ROTATION"], attributes["_SCALAR"] = 2, 3, 4
    loop = np.arange(len(V), dtype="<u2")  # a line loop over every vertex: INDICES mode
    encoded = meshopt.encode_gltf_buffer(loop, "INDICES")
    offset = len(blob)
    blob += encoded + b"\0" * (-len(encoded) % 4)
    document["bufferViews"].append({
        "buffer": 1, "byteOffset": start, "byteLength": 2 * len(loop), "target": 34963,
        "extensions": {ext: {"buffer": 0, "byteOffset": offset, "byteLength": len(encoded),
                             "byteStride": 2, "mode": "INDICES", "count": len(loop)}},
    })  # fmt: skip
    start += 2 * len(loop)
    start += -start % 4
    document["accessors"].append({"bufferView": len(document["bufferViews"]) - 1,
                                  "componentType": 5123, "count": len(loop), "type": "SCALAR"})
    document["meshes"][0]["primitives"].append(
        {"attributes": {"POSITION": 0}, "indices": len(document["accessors"]) - 1, "mode": 2})
    document["buffers"] = [{"byteLength": len(blob)}, {**document["buffers"][1],
                                                      "byteLength": start}]  # fmt: skip
    path.write_bytes(glb_bytes(document, blob))
    return path, {"V": V, "F": F, "normals": normals, "quats": quats, "scalars": scalars,
                  "loop": loop}  # fmt: skip


def test_every_mode_and_filter_decodes_to_the_encoded_values(tmp_path):
    src, want = every_filter_glb(tmp_path / "filters.glb")
    doc = read_mesh(src)
    step = float(np.ptp(want["V"], axis=0).max()) / (2**14 - 1)
    np.testing.assert_allclose(doc.positions, want["V"], atol=step)
    assert doc.faces.shape == want["F"].shape  # the line loop is not surface
    normals = read_accessor(doc.gltf, doc.buffers, 2)[:, :3] / 127.0
    np.testing.assert_allclose(normals, want["normals"], atol=0.03)
    quats = read_accessor(doc.gltf, doc.buffers, 3) / 32767.0
    same_sign = np.sign(np.sum(quats * want["quats"], axis=1))[:, None]
    np.testing.assert_allclose(quats * same_sign, want["quats"], atol=2e-3)
    np.testing.assert_allclose(read_accessor(doc.gltf, doc.buffers, 4), want["scalars"],
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_array_equal(read_accessor(doc.gltf, doc.buffers, 5).ravel(), want["loop"])
    out = tmp_path / "filters_out.glb"
    doc.write(out, doc.positions + 0.01)
    back = read_mesh(out)
    for i in (2, 3, 4, 5):
        np.testing.assert_array_equal(
            read_accessor(back.gltf, back.buffers, i), read_accessor(doc.gltf, doc.buffers, i))
    assert_valid_gltf(out)


def hand_built(mutate=None, blob_edit=None) -> bytes:
    V, F = bumpy_sphere(2)
    document, blob = meshopt_gltf_document(V, F)
    if mutate:
        mutate(document)
    if blob_edit:
        blob = blob_edit(document, blob)
    return glb_bytes(document, blob)


def _garble_positions(document: dict, blob: bytes) -> bytes:
    ext = document["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]
    start = ext["byteOffset"]
    junk = bytes((b * 37 + 11) % 256 for b in blob[start : start + ext["byteLength"]])
    return blob[:start] + junk + blob[start + ext["byteLength"] :]


CORRUPT = {
    "garbled stream": (None, _garble_positions),
    "truncated stream": (lambda d: d["bufferViews"][0]["extensions"][
        "EXT_meshopt_compression"].update(byteLength=20), None),
    "count lies": (lambda d: (d["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]
                              .update(count=2_000_000_000),
                              d["bufferViews"][0].update(byteLength=16_000_000_000)), None),
    "unknown mode": (lambda d: d["bufferViews"][1]["extensions"][
        "EXT_meshopt_compression"].update(mode="ZIP"), None),
    "stride not in fours": (lambda d: d["bufferViews"][0]["extensions"][
        "EXT_meshopt_compression"].update(byteStride=6), None),
    "stream past its buffer": (lambda d: d["bufferViews"][1]["extensions"][
        "EXT_meshopt_compression"].update(byteOffset=10**9), None),
    "plain view on placeholder": (lambda d: d["bufferViews"][1].pop("extensions"), None),
    "quaternion filter on indices": (lambda d: d["bufferViews"][1]["extensions"][
        "EXT_meshopt_compression"].update(filter="QUATERNION"), None),
}


@pytest.mark.parametrize("case", list(CORRUPT))
def test_corrupt_meshopt_data_is_a_one_line_corrupt_file_error(tmp_path, case):
    mutate, blob_edit = CORRUPT[case]
    path = tmp_path / "bad.glb"
    path.write_bytes(hand_built(mutate, blob_edit))
    with pytest.raises(CorruptFileError) as info:
        read_mesh(path)
    assert "\n" not in str(info.value) and info.value.path == str(path)


def test_khr_variant_and_its_codec_version_are_kept(tmp_path):
    V, F = bumpy_sphere(3)
    src = tmp_path / "khr.glb"
    src.write_bytes(glb_bytes(*meshopt_gltf_document(V, F, ext=NAMES[1], version=1)))
    doc = read_mesh(src)
    assert stream(doc, doc.gltf["bufferViews"][0])[0] == 0xA1
    out = tmp_path / "khr_out.glb"
    doc.write(out, doc.positions + 0.003)
    back = read_mesh(out)
    assert stream(back, back.gltf["bufferViews"][0])[0] == 0xA1  # still the version-1 codec
    assert stream(back, back.gltf["bufferViews"][1]) == stream(doc, doc.gltf["bufferViews"][1])
    assert back.gltf["extensionsRequired"] == ["KHR_mesh_quantization", NAMES[1]]
    step = float(np.ptp(V, axis=0).max()) / (2**14 - 1)
    np.testing.assert_allclose(back.positions, doc.positions + 0.003, atol=step)


def test_positions_under_an_octahedral_filter_are_read_but_not_rewritten(tmp_path):
    V, F = bumpy_sphere(2)
    document, blob = meshopt_gltf_document(V, F)
    src = tmp_path / "oct.glb"
    ext = document["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]
    n4 = np.column_stack([V / np.linalg.norm(V, axis=1, keepdims=True), np.ones(len(V))])
    rows = meshopt.encode_filter_oct(n4, 8, 16)
    encoded = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
    blob = blob + encoded
    ext.update(byteOffset=len(blob) - len(encoded), byteLength=len(encoded), filter="OCTAHEDRAL")
    document["accessors"][0].update(componentType=5122, normalized=True,
                                    min=[-32767] * 3, max=[32767] * 3)  # fmt: skip
    document["buffers"][0]["byteLength"] = len(blob)
    src.write_bytes(glb_bytes(document, blob))
    doc = read_mesh(src)  # a scan can read it
    radius = np.linalg.norm(doc.positions - doc.blocks[0].world[:3, 3], axis=1)
    np.testing.assert_allclose(radius / doc.blocks[0].world[0, 0], 1.0, rtol=1e-3)
    with pytest.raises(UnsupportedFormatError, match="OCTAHEDRAL"):
        doc.write(tmp_path / "oct_out.glb", doc.positions * 1.01)
    assert not (tmp_path / "oct_out.glb").exists()


# --- end to end: the owner is named from a meshopt-compressed copy ---------------------------


def test_embedded_meshopt_copy_stays_meshopt_and_scans_to_its_owner(tmp_path, registry):
    settings, repo = registry
    src = compressed(tmp_path, "gltfpack-cc")
    out = tmp_path / "marked" / "m.glb"
    (issue,) = embed_file(src, ["alice"], out, settings=settings, repo=repo)
    copy = Path(issue.output)
    assert copy.suffix == ".glb"
    assert gltf_json(copy)["extensionsRequired"] == gltf_json(src)["extensionsRequired"]
    assert all(extension(v) for v in gltf_json(copy)["bufferViews"] if v["buffer"] == 1)
    assert_valid_gltf(copy)
    result = scan_file(copy, settings=settings, repo=repo)
    assert result.verdict == "match"
    assert (result.best.asset_id, result.best.owner_id) == (issue.asset_id, "alice")


@pytest.mark.slow
def test_marked_copy_compressed_by_gltfpack_after_delivery_scans_to_its_owner(tmp_path, registry):
    settings, repo = registry
    src = plain_glb(tmp_path / "model.glb", seed=11)
    issued = embed_file(src, ["alice", "bob"], tmp_path / "marked", settings=settings, repo=repo)
    bob = next(i for i in issued if i.owner_id == "bob")
    leak = tmp_path / "leak.glb"
    run("gltfpack", "-i", bob.output, "-o", leak, "-cc")  # reordered, quantised to 14 bits
    assert read_mesh(leak).meshopt is not None
    result = scan_file(leak, settings=settings, repo=repo)
    assert result.verdict == "match"
    assert (result.best.asset_id, result.best.owner_id) == (bob.asset_id, "bob")


def test_draco_and_meshopt_in_one_buffer_are_both_rewritten(tmp_path):
    """A Draco stream before meshopt streams in buffer 0: re-encoding the Draco data moves the
    meshopt streams after it, which must still be found and kept."""
    V, F = bumpy_sphere(2)
    document, blob = meshopt_gltf_document(V, F)
    P, T = bumpy_sphere(1, seed=3)
    encoded = DracoPy.encode(P + 3, T.astype(np.uint32), quantization_bits=12, preserve_order=True)
    pid = next(a["unique_id"] for a in DracoPy.decode(encoded).attributes
               if a["attribute_type"] == 0)  # fmt: skip
    head = encoded + b"\0" * (-len(encoded) % 8)
    for view in document["bufferViews"]:
        view["extensions"]["EXT_meshopt_compression"]["byteOffset"] += len(head)
    blob = head + blob
    document["buffers"][0]["byteLength"] = len(blob)
    document["bufferViews"].append({"buffer": 0, "byteOffset": 0, "byteLength": len(encoded)})
    document["accessors"] += [
        {"componentType": FLOAT, "count": len(P), "type": "VEC3",
         "min": (P + 3).min(0).tolist(), "max": (P + 3).max(0).tolist()},
        {"componentType": UINT, "count": T.size, "type": "SCALAR"},
    ]  # fmt: skip
    draco_ext = {"bufferView": 2, "attributes": {"POSITION": pid}}
    document["meshes"].append({"primitives": [{"attributes": {"POSITION": 2}, "indices": 3,
                               "extensions": {"KHR_draco_mesh_compression": draco_ext}}]})
    document["nodes"].append({"mesh": 1})
    document["scenes"][0]["nodes"].append(1)
    for key in ("extensionsUsed", "extensionsRequired"):
        document[key].append("KHR_draco_mesh_compression")
    src = tmp_path / "both.glb"
    src.write_bytes(glb_bytes(document, blob))
    doc = read_mesh(src)
    assert len(doc.blocks) == 2
    out = tmp_path / "both_out.glb"
    noise = np.random.default_rng(2).normal(0, 0.002, doc.positions.shape)
    moved = doc.positions * 0.98 + noise  # inward: unsigned positions are not clamped at 0
    doc.write(out, moved)
    back = read_mesh(out)
    offset = back.gltf["bufferViews"][1]["extensions"]["EXT_meshopt_compression"]["byteOffset"]
    assert offset != document["bufferViews"][1]["extensions"]["EXT_meshopt_compression"][
        "byteOffset"]  # the Draco data changed length and moved the streams after it
    np.testing.assert_allclose(back.positions, moved, atol=2e-3)
    np.testing.assert_array_equal(back.faces, doc.faces)
    assert stream(back, back.gltf["bufferViews"][1]) == stream(doc, doc.gltf["bufferViews"][1])
    assert_valid_gltf(out)


def test_glb_with_placeholder_first_and_streams_in_an_external_buffer(tmp_path):
    """Buffer 0 is the placeholder (so the GLB has no BIN chunk) and the streams live in a
    side file: the copy writes its own side file and still has no BIN chunk."""
    V, F = bumpy_sphere(2)
    document, blob = meshopt_gltf_document(V, F)
    document["buffers"] = [document["buffers"][1], {"byteLength": len(blob), "uri": "m.bin"}]
    for view in document["bufferViews"]:
        view["buffer"] = 0
        view["extensions"]["EXT_meshopt_compression"]["buffer"] = 1
    (tmp_path / "m.bin").write_bytes(blob)
    src = tmp_path / "m.glb"
    src.write_bytes(glb_bytes(document, None))
    doc = read_mesh(src)
    out = tmp_path / "out" / "m.glb"
    out.parent.mkdir()
    doc.write(out, doc.positions * 0.99)
    assert (out.parent / "m.bin").read_bytes() != blob
    assert gltf_json(out)["buffers"][0] == document["buffers"][0]
    assert len(out.read_bytes()) == 20 + int.from_bytes(out.read_bytes()[12:16], "little")
    step = float(np.ptp(V, axis=0).max()) / (2**14 - 1)
    np.testing.assert_allclose(read_mesh(out).positions, doc.positions * 0.99, atol=step)
    # (the Khronos validator flags buffer 0 without a BIN chunk, in the input as in the copy:
    # the extension says a GLB's placeholder "should" be buffer 1 or above)


def test_exponential_requantisation_keeps_each_exponent_unless_the_mantissa_overflows():
    values = np.array([[1.5, -0.25, 1000.0], [3.0, 0.0, -7.0]], np.float32)
    raw = meshopt.encode_filter_exp(values, 12, "Separate").view("<i4")
    decode = lambda words: meshopt.decode_gltf_buffer(  # noqa: E731
        meshopt.encode_gltf_buffer(words, "ATTRIBUTES"), 2, 12, "ATTRIBUTES", "EXPONENTIAL"
    ).view("<f4")
    old = decode(raw)
    new = old.copy()
    new[0, 0] += 0.001  # small move: same exponent
    new[1, 2] = -7.0 * 2**30  # far beyond 24 bits at the old exponent: exponent raised
    words = exponential_rows(raw, old, new)
    assert (words[0, 0] >> 24) == (raw[0, 0] >> 24)
    assert (words[1, 2] >> 24) > (raw[1, 2] >> 24)
    np.testing.assert_array_equal(np.delete(words.ravel(), [0, 5]), np.delete(raw.ravel(), [0, 5]))
    got = decode(words)
    step = 2.0 ** float(raw[0, 0] >> 24)
    assert abs(got[0, 0] - new[0, 0]) <= step / 2
    np.testing.assert_allclose(got[1, 2], new[1, 2], rtol=2**-22)


def test_plain_positions_beside_fallback_data_in_one_buffer_are_written(tmp_path):
    """The fallback buffer holds data, and also a second, uncompressed mesh: both meshes'
    positions change, the fallback copy of the compressed one included."""
    V, F = bumpy_sphere(2)
    document, blob = meshopt_gltf_document(V, F)
    probe = tmp_path / "probe.glb"
    probe.write_bytes(glb_bytes(document, blob))
    decoded = read_mesh(probe).buffers[1]  # what the fallback buffer must hold
    P, T = bumpy_sphere(1, seed=4)
    plain = (P + 4).astype("<f4").tobytes() + T.astype("<u4").tobytes()
    fallback = bytes(decoded) + plain
    start = len(decoded)
    document["bufferViews"] += [
        {"buffer": 1, "byteOffset": start, "byteLength": P.size * 4},
        {"buffer": 1, "byteOffset": start + P.size * 4, "byteLength": T.size * 4},
    ]
    document["accessors"] += [
        {"bufferView": 2, "componentType": FLOAT, "count": len(P), "type": "VEC3",
         "min": (P + 4).min(0).tolist(), "max": (P + 4).max(0).tolist()},
        {"bufferView": 3, "componentType": UINT, "count": T.size, "type": "SCALAR"},
    ]  # fmt: skip
    document["meshes"].append({"primitives": [{"attributes": {"POSITION": 2}, "indices": 3}]})
    document["nodes"].append({"mesh": 1})
    document["scenes"][0]["nodes"].append(1)
    document["buffers"][0]["uri"] = "m.bin"
    document["buffers"][1].update(uri="m.fallback.bin", byteLength=len(fallback))
    (tmp_path / "m.bin").write_bytes(blob)
    (tmp_path / "m.fallback.bin").write_bytes(fallback)
    src = tmp_path / "m.gltf"
    src.write_text(json.dumps(document))
    doc = read_mesh(src)
    out = tmp_path / "out" / "m.gltf"
    out.parent.mkdir()
    moved = doc.positions * 0.99
    doc.write(out, moved)
    back = read_mesh(out)
    step = float(np.ptp(V, axis=0).max()) / (2**14 - 1)
    np.testing.assert_allclose(back.positions, moved, atol=step)
    written = (out.parent / "m.fallback.bin").read_bytes()
    for i in (0, 2):  # a loader ignoring meshopt sees marked positions in both meshes
        view = back.gltf["bufferViews"][i]
        region = written[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
        assert region == decoded_view(back, i)
        assert region != fallback[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
    assert_valid_gltf(out)
