"""Issue 12, finding 3: declared counts and offsets are checked against the bytes present before
anything is allocated, and a configurable ceiling on vertices and faces gives a clear error.

Each hostile file is read in a child process under ``RLIMIT_AS`` = 1.5 GB: today's 2-billion
count GLB asked for 16 GB of index arrays (23.7 GB observed without a limit).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, glb_bytes, gltf_document, ply_bytes, run_limited, write_obj

from meshmark.plugins.formats import read_mesh
from meshmark.plugins.formats.errors import CorruptFileError
from meshmark.plugins.formats.safety import read_limits

CEILING = 1536 * 1024 * 1024
READER = """
import sys
from meshmark.core.errors import MeshmarkError
from meshmark.plugins.formats import read_mesh
try:
    read_mesh(sys.argv[1] if len(sys.argv) > 1 else {path!r})
except MeshmarkError as err:
    print("refused:", err)
else:
    print("read")
"""


def read_under_ceiling(path: Path) -> str:
    done = run_limited(READER.format(path=str(path)), CEILING)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip()


def huge_count_glb(path: Path, count: int = 2_000_000_000) -> Path:
    V, F = bumpy_sphere(2)
    document, blob = gltf_document(V, F)
    for accessor in document["accessors"]:
        accessor["count"] = count
    path.write_bytes(glb_bytes(document, blob))
    return path


@pytest.mark.parametrize(("count", "reason"), [(2_000_000_000, "accessor 0"),
                                               (10_000_000, "accessor 0")])
def test_glb_with_huge_counts_is_refused_within_the_ceiling(tmp_path, count, reason):
    out = read_under_ceiling(huge_count_glb(tmp_path / "duck.glb", count))
    assert out.startswith("refused:") and reason in out, out


def test_glb_count_one_past_the_buffer_is_refused(tmp_path):
    V, F = bumpy_sphere(2)
    document, blob = gltf_document(V, F)
    document["accessors"][0]["count"] = len(V) + len(F) + 1  # one VEC3 past the whole buffer
    document["bufferViews"][0]["byteLength"] = len(blob)
    path = tmp_path / "over.glb"
    path.write_bytes(glb_bytes(document, blob))
    with pytest.raises(CorruptFileError, match="accessor 0"):
        read_mesh(path)


def test_glb_buffer_view_past_its_buffer_is_refused(tmp_path):
    V, F = bumpy_sphere(2)
    document, blob = gltf_document(V, F)
    document["bufferViews"][1]["byteOffset"] = 2**40
    path = tmp_path / "view.glb"
    path.write_bytes(glb_bytes(document, blob))
    with pytest.raises(CorruptFileError, match="bufferView 1|accessor 1"):
        read_mesh(path)


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
@pytest.mark.parametrize("which", ["vertex", "face"])
@pytest.mark.parametrize(("count", "reason"),
                         [(2_000_000_000, "declares"), (10_000_000, "declares")])
def test_ply_header_counts_larger_than_the_file_are_refused(tmp_path, binary, which, count,
                                                            reason):
    V, F = bumpy_sphere(2)
    lie = {"vertex_count" if which == "vertex" else "face_count": count}
    path = tmp_path / f"{which}.ply"
    path.write_bytes(ply_bytes(V, F, binary=binary, **lie))
    out = read_under_ceiling(path)
    assert out.startswith("refused:") and reason in out, out


def test_vertex_and_face_ceilings_are_configurable(tmp_path):
    V, F = bumpy_sphere(2)  # 162 vertices, 320 faces
    ply = tmp_path / "m.ply"
    ply.write_bytes(ply_bytes(V, F))
    obj = write_obj(tmp_path / "m.obj", V, F)
    glb = tmp_path / "m.glb"
    glb.write_bytes(glb_bytes(*gltf_document(V, F)))
    for path in (ply, obj, glb):
        read_mesh(path)
        with read_limits(max_vertices=100), pytest.raises(CorruptFileError, match="100 vertices"):
            read_mesh(path)
        with read_limits(max_faces=300), pytest.raises(CorruptFileError, match="300 faces"):
            read_mesh(path)


def test_the_settings_carry_the_ceilings(tmp_path):
    from meshmark.pipeline.config import load_settings

    (tmp_path / "meshmark.toml").write_text("max_vertices = 5000\nmax_faces = 7000\n")
    settings = load_settings(home=tmp_path, environ={})
    assert (settings.max_vertices, settings.max_faces) == (5000, 7000)
    assert load_settings(home=tmp_path / "none", environ={}).max_vertices == 20_000_000


def test_glb_json_chunk_length_lies_are_refused(tmp_path):
    V, F = bumpy_sphere(2)
    data = bytearray(glb_bytes(*gltf_document(V, F)))
    struct.pack_into("<I", data, 12, 2**31)
    path = tmp_path / "chunk.glb"
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptFileError):
        read_mesh(path)
    assert json.loads  # the module is used above
