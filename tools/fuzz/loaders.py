"""Coverage-guided fuzzing (atheris) of meshmark's file loaders: any input must either load or
raise a :class:`~meshmark.core.errors.MeshmarkError`; anything else (a crash, an exception of
another type, memory beyond libFuzzer's ``-rss_limit_mb``) is a finding.

    python tools/fuzz/loaders.py obj -max_total_time=25          # what CI runs, per format
    python tools/fuzz/loaders.py glb -max_total_time=3600 -jobs=2 corpus/glb   # longer

Formats: ``obj``, ``ply``, ``gltf`` (JSON with a data-URI buffer), ``glb``. Each run starts from
a small seed corpus generated here (valid files of that format; glTF and GLB also
meshopt-compressed, EXT_ and KHR_); give a corpus folder to keep
what it learns between runs. Crashing inputs are written as ``crash-*`` in the working folder.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["meshmark.plugins.formats"]):
    from meshmark.core.errors import MeshmarkError
    from meshmark.plugins.formats import read_mesh
    from meshmark.plugins.formats.safety import read_limits

SUFFIXES = {"obj": ".obj", "ply": ".ply", "gltf": ".gltf", "glb": ".glb"}


def seeds(fmt: str) -> list[bytes]:
    """Valid files of ``fmt`` (a small lumpy sphere) for the fuzzer to start from."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    import base64
    import json

    from meshfiles import (
        bumpy_sphere,
        glb_bytes,
        gltf_document,
        meshopt_gltf_document,
        obj_text,
        ply_bytes,
    )

    V, F = bumpy_sphere(1)
    if fmt == "obj":
        return [obj_text(V, F, "mtllib none.mtl").encode()]
    if fmt == "ply":
        return [ply_bytes(V, F), ply_bytes(V, F, binary=False)]
    # plain and meshopt-compressed (EXT_ with codec version 0, KHR_ with version 1)
    documents = [gltf_document(V, F), meshopt_gltf_document(V, F),
                 meshopt_gltf_document(V, F, ext="KHR_meshopt_compression", version=1)]
    if fmt == "glb":
        return [glb_bytes(document, blob) for document, blob in documents]
    out = []
    for document, blob in documents:
        uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        document["buffers"][0] = {"byteLength": len(blob), "uri": uri}
        out.append(json.dumps(document).encode())
    return out


def make_target(fmt: str, folder: Path):
    path = folder / f"input{SUFFIXES[fmt]}"

    def target(data: bytes) -> None:
        path.write_bytes(data)
        try:
            with read_limits(max_vertices=200_000, max_faces=200_000):
                read_mesh(path)
        except MeshmarkError:
            pass

    return target


def main(argv: list[str]) -> None:
    if len(argv) < 2 or argv[1] not in SUFFIXES:
        raise SystemExit(f"usage: {argv[0]} {{{','.join(SUFFIXES)}}} [libFuzzer options]")
    fmt = argv[1]
    with tempfile.TemporaryDirectory(prefix=f"meshmark-fuzz-{fmt}-") as tmp:
        folder = Path(tmp)
        corpora = [a for a in argv[2:] if not a.startswith("-")]
        if not corpora:
            seed_dir = folder / "seeds"
            seed_dir.mkdir()
            for i, data in enumerate(seeds(fmt)):
                (seed_dir / f"seed{i}").write_bytes(data)
            corpora = [str(seed_dir)]
        options = [a for a in argv[2:] if a.startswith("-")]
        if not any(o.startswith("-rss_limit_mb") for o in options):
            options.append("-rss_limit_mb=2048")
        if not any(o.startswith("-artifact_prefix") for o in options):
            artifacts = os.environ.get("MESHMARK_FUZZ_ARTIFACTS", os.getcwd())
            options.append(f"-artifact_prefix={artifacts}/")
        atheris.Setup([argv[0], *options, *corpora], make_target(fmt, folder))
        atheris.Fuzz()


if __name__ == "__main__":
    main(sys.argv)
