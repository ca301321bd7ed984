"""Issue 12, finding 12: the home, the registry and an export are private to their owner."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_init_creates_a_private_home_and_registry(meshmark_home: Path, tmp_path: Path):
    old = os.umask(0o022)
    try:
        settings = load_settings(home=meshmark_home, environ={})
        repo = open_repository(settings, create=True)
        repo.add_owner("alice")
        assert mode(meshmark_home) == 0o700
        database = meshmark_home / "registry.db"
        assert mode(database) == 0o600
        for side in (database.with_name("registry.db-wal"), database.with_name("registry.db-shm")):
            if side.exists():
                assert mode(side) == 0o600, side
        export = tmp_path / "export.json"
        repo.export_registry(export)
        assert mode(export) == 0o600
        repo.database.close()
    finally:
        os.umask(old)
