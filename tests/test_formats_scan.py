"""End to end in every supported encoding: a marked copy keeps its format and scans to its owner."""

from __future__ import annotations

from pathlib import Path

import DracoPy
import numpy as np
import pytest
from meshfiles import glb_bytes, meshopt_gltf_document
from plyfile import PlyData, PlyElement

from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.scan import scan_file
from meshmark.plugins.formats import read_mesh
from meshmark.testing.gltf import FLOAT, SHORT, UINT, GltfBuilder, quat
from meshmark.testing.shapes import blob


@pytest.fixture(scope="module")
def surface():
    mesh = blob(5, seed=3)
    return mesh.vertices, mesh.faces


def write_obj(path: Path, V, F) -> Path:
    lines = ["# generated for meshmark tests", "o sculpture"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += ["vt 0.5 0.5", "s 1"]
    lines += [f"f {a + 1}/1 {b + 1}/1 {c + 1}/1" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply(path: Path, V, F, text: bool) -> Path:
    vertex = np.array([tuple(v) for v in V], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    face = np.array([(list(f),) for f in F], dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")],
            text=text, comments=["meshmark test"]).write(str(path))  # fmt: skip
    return path


def write_gltf(path: Path, V, F, encoding: str) -> Path:
    b = GltfBuilder()
    indices = F.astype(np.uint32).ravel()
    if encoding == "quantized":
        b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_mesh_quantization"]
        extent = np.abs(V).max()
        q = np.rint(V / extent * 32767).astype(np.int16)
        q4 = np.zeros((len(q), 4), np.int16)
        q4[:, :3] = q
        view = b.view(q4.tobytes(), byteStride=8, target=34962)
        b.json["accessors"].append({
            "bufferView": view, "componentType": SHORT, "count": len(q), "type": "VEC3",
            "normalized": True, "min": q.min(0).tolist(), "max": q.max(0).tolist(),
        })  # fmt: skip
        prim = {"attributes": {"POSITION": 0}, "indices": b.accessor(indices, "SCALAR", UINT)}
        b.node(mesh=b.mesh([prim]), scale=[float(extent)] * 3, rotation=quat([0, 1, 0], 0.3))
    elif encoding == "draco":
        b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_draco_mesh_compression"]
        encoded = DracoPy.encode(V, F.astype(np.uint32), quantization_bits=16, preserve_order=True)
        decoded = DracoPy.decode(encoded)
        pid = next(a["unique_id"] for a in decoded.attributes if a["attribute_type"] == 0)
        view = b.view(encoded)
        pts = decoded.points
        b.json["accessors"] += [
            {"componentType": FLOAT, "count": len(pts), "type": "VEC3",
             "min": pts.min(0).tolist(), "max": pts.max(0).tolist()},
            {"componentType": UINT, "count": 3 * len(F), "type": "SCALAR"},
        ]  # fmt: skip
        prim = {
            "attributes": {"POSITION": 0},
            "indices": 1,
            "extensions": {
                "KHR_draco_mesh_compression": {"bufferView": view, "attributes": {"POSITION": pid}}
            },
        }
        b.node(mesh=b.mesh([prim]))
    else:
        pos = b.accessor(V.astype(np.float32), "VEC3", FLOAT, bounds=True)
        prim = {"attributes": {"POSITION": pos}, "indices": b.accessor(indices, "SCALAR", UINT)}
        b.node(mesh=b.mesh([prim]), rotation=quat([1, 0, 0], 0.7), translation=[3.0, 0, 1])
    if path.suffix == ".glb":
        return b.glb(path)
    return b.gltf(path, data_uri=True)


ENCODINGS = {
    "obj": lambda p, V, F: write_obj(p / "m.obj", V, F),
    "ply-ascii": lambda p, V, F: write_ply(p / "m.ply", V, F, text=True),
    "ply-binary": lambda p, V, F: write_ply(p / "m.ply", V, F, text=False),
    "glb": lambda p, V, F: write_gltf(p / "m.glb", V, F, "float"),
    "gltf-embedded": lambda p, V, F: write_gltf(p / "m.gltf", V, F, "float"),
    "glb-quantized": lambda p, V, F: write_gltf(p / "m.glb", V, F, "quantized"),
    "glb-draco": lambda p, V, F: write_gltf(p / "m.glb", V, F, "draco"),
    "glb-meshopt": lambda p, V, F: write_meshopt(p / "m.glb", V, F),
}


def write_meshopt(path: Path, V, F) -> Path:
    """EXT_meshopt_compression as gltfpack lays it out (16-bit positions here)."""
    path.write_bytes(glb_bytes(*meshopt_gltf_document(V, F, bits=16)))
    return path


@pytest.mark.parametrize("encoding", list(ENCODINGS))
@pytest.mark.slow
def test_marked_copy_keeps_its_encoding_and_scans_to_its_owner(
    encoding, surface, tmp_path, registry
):
    settings, repo = registry
    source = ENCODINGS[encoding](tmp_path, *surface)
    issued = embed_file(source, ["alice", "bob"], tmp_path / "out", settings=settings, repo=repo)
    assert [i.owner_id for i in issued] == ["alice", "bob"]
    for issue in issued:
        copy = Path(issue.output)
        assert copy.suffix == source.suffix
        original, marked = read_mesh(source), read_mesh(copy)
        np.testing.assert_array_equal(original.faces, marked.faces)
        assert not np.allclose(original.positions, marked.positions, rtol=0, atol=0)
        result = scan_file(copy, settings=settings, repo=repo)
        assert result.verdict == "match"
        assert (result.best.asset_id, result.best.owner_id) == (issue.asset_id, issue.owner_id)
        assert result.best.score.false_alarm_probability <= 1e-6
