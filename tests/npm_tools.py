"""Run the npm glTF tools that make meshopt-compressed fixtures (``gltfpack``, a wasm build, and
``@gltf-transform/cli``), and meshoptimizer's own JavaScript decoder, from tests.

Install once: ``npm install --prefix .cache/npm gltfpack @gltf-transform/cli`` (from the
repository root; .ci/run does). Without node or the packages the tests that need them are
skipped with the reason, unless ``MESHMARK_REQUIRE_SERVICES=1``, in which case they fail.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PREFIX = REPO / ".cache" / "npm"
INSTALL_HINT = "npm install --prefix .cache/npm gltfpack @gltf-transform/cli"
PACKAGES = {"gltfpack": "gltfpack", "gltf-transform": "@gltf-transform/cli"}

# Decodes one meshopt bufferView with the meshoptimizer npm package (a dependency of
# @gltf-transform/cli): argv = stream file, count, stride, mode, filter; prints the bytes as hex.
DECODE_JS = """
import { MeshoptDecoder } from '%s';
import fs from 'fs';
const [file, count, stride, mode, filter] = process.argv.slice(2);
await MeshoptDecoder.ready;
const out = new Uint8Array(Number(count) * Number(stride));
MeshoptDecoder.decodeGltfBuffer(out, Number(count), Number(stride), fs.readFileSync(file),
                                mode, filter);
process.stdout.write(Buffer.from(out).toString('hex'));
"""


def _unavailable_reason(tool: str) -> str | None:
    if shutil.which("node") is None:
        return "node is not installed"
    if not (PREFIX / "node_modules" / PACKAGES[tool]).is_dir():
        return f"npm package {PACKAGES[tool]} missing ({INSTALL_HINT})"
    return None


def require(tool: str) -> None:
    """Skip (fail under ``MESHMARK_REQUIRE_SERVICES=1``) unless ``tool`` can run."""
    reason = _unavailable_reason(tool)
    if reason is not None:
        if os.environ.get("MESHMARK_REQUIRE_SERVICES") == "1":
            pytest.fail(f"{tool} unavailable: {reason}")
        pytest.skip(f"{tool} unavailable: {reason}")


def run(tool: str, *args: str | Path) -> str:
    """Run ``tool`` (``gltfpack`` or ``gltf-transform``) with ``args``; its stdout."""
    require(tool)
    command = [shutil.which("node") or "node", str(PREFIX / "node_modules" / ".bin" / tool)]
    done = subprocess.run(
        [*command, *map(str, args)], capture_output=True, text=True, timeout=300
    )
    if done.returncode != 0:
        raise AssertionError(f"{tool} {args} failed: {done.stderr.strip()[-2000:]}")
    return done.stdout


def js_decode(stream: bytes, count: int, stride: int, mode: str, filt: str, tmp: Path) -> bytes:
    """``stream`` decoded by meshoptimizer's JavaScript decoder (independent of meshmark's)."""
    require("gltf-transform")
    (tmp / "stream.bin").write_bytes(stream)
    module = (PREFIX / "node_modules" / "meshoptimizer" / "index.js").as_uri()
    (tmp / "decode.mjs").write_text(DECODE_JS % module)
    done = subprocess.run(
        [shutil.which("node") or "node", str(tmp / "decode.mjs"), str(tmp / "stream.bin"),
         str(count), str(stride), mode, filt],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    if done.returncode != 0:
        raise AssertionError(f"meshoptimizer's JS decoder failed: {done.stderr.strip()[-2000:]}")
    return bytes.fromhex(done.stdout)


def gltf_json(path: Path) -> dict:
    """The JSON of a .gltf or .glb file."""
    data = path.read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data)
    length = int(np.frombuffer(data, "<u4", count=1, offset=12)[0])
    return json.loads(data[20 : 20 + length])
