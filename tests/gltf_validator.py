"""Run the Khronos glTF validator (node + npm ``gltf-validator``) from tests.

Install once: ``npm install --prefix .cache/npm gltf-validator`` (from the repository root).
Without node or the package the tests that need it are skipped with the reason, unless
``MESHMARK_REQUIRE_SERVICES=1``, in which case they fail.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tools" / "gltf_validate.js"
INSTALL_HINT = "npm install --prefix .cache/npm gltf-validator"


def _unavailable_reason() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed"
    prefixes = [REPO / ".cache" / "npm"]
    if os.environ.get("GLTF_VALIDATOR_PREFIX"):
        prefixes.append(Path(os.environ["GLTF_VALIDATOR_PREFIX"]))
    if not any((p / "node_modules" / "gltf-validator").is_dir() for p in prefixes):
        return f"gltf-validator npm package missing ({INSTALL_HINT})"
    return None


def require_validator() -> str:
    """Path of node, or skip (fail under ``MESHMARK_REQUIRE_SERVICES=1``) with the reason."""
    reason = _unavailable_reason()
    if reason is not None:
        if os.environ.get("MESHMARK_REQUIRE_SERVICES") == "1":
            pytest.fail(f"Khronos glTF validator unavailable: {reason}")
        pytest.skip(f"Khronos glTF validator unavailable: {reason}")
    return shutil.which("node") or "node"


def validate_gltf(path: Path) -> dict:
    """The validator's report for ``path`` (dict); skips if the validator is unavailable."""
    node = require_validator()
    run = subprocess.run(
        [node, str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120
    )
    if run.returncode not in (0, 1):
        raise AssertionError(f"validator could not run on {path}: {run.stderr.strip()}")
    return json.loads(run.stdout)


def assert_valid_gltf(path: Path) -> None:
    """Fail with the validator's error messages unless ``path`` has no errors."""
    report = validate_gltf(path)
    errors = [m for m in report["issues"]["messages"] if m["severity"] == 0]
    assert report["issues"]["numErrors"] == 0, f"{path}: {errors}"
