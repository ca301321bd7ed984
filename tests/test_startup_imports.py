"""What a command imports before it starts working: only what it uses (whole-process speed)."""

from __future__ import annotations

import json
import subprocess
import sys

from meshmark.db.database import _alembic_head, head_revision

PROBE = """
import json, sys
from meshmark.pipeline import cli, scan  # noqa: F401  (what `meshmark scan` imports)
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
repo = open_repository(load_settings())
repo.close()
roots = ("alembic", "scipy", "pymeshlab", "pygltflib", "DracoPy")
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in roots)))
"""


def test_head_revision_read_from_the_files_is_alembics():
    head_revision.cache_clear()
    assert head_revision() == _alembic_head()


def test_opening_a_registry_for_scan_imports_no_alembic_scipy_sparse_pymeshlab_or_gltf(
    run_cli, cli_env
):
    assert run_cli("init").returncode == 0
    out = subprocess.run([sys.executable, "-c", PROBE], env=cli_env, capture_output=True,
                         text=True, timeout=120, check=True)  # fmt: skip
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    unused = ("alembic", "scipy.sparse", "pymeshlab", "pygltflib", "DracoPy")
    assert not [m for m in loaded if m.startswith(unused)]
