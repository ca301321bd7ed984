"""Shared fixtures: an isolated meshmark home, generated meshes on disk, registries, a CLI runner.

Generated meshes come from :mod:`meshmark.testing.shapes`, hand-built glTF files from
:mod:`meshmark.testing.gltf`; test modules import those, never each other.

Nothing here touches the user's ``~/.meshmark`` or ``/work/shared``: every test that uses
``meshmark_home`` gets a fresh home and an environment without ``MESHMARK_*`` variables.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from meshmark.core.mesh import Mesh
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import blob

MESHMARK_ENV = ("MESHMARK_HOME", "MESHMARK_DB", "MESHMARK_MASTER_KEY", "MESHMARK_CONFIG")


OWNERS = ("alice", "bob", "carol")


def write_ply(path: Path, mesh: Mesh) -> Path:
    """Write ``mesh`` as a binary PLY file and return its path."""
    write_ply_mesh(path, mesh.vertices, mesh.faces)
    return path


def open_registry(home: Path, owners: tuple[str, ...] = OWNERS, **overrides: Any):
    """(settings, repository) of a new registry under ``home`` holding ``owners``.

    ``overrides`` go to :func:`load_settings` (``n_bits=32``...); the caller closes the
    repository (``repo.close()``), or uses the ``registry`` fixture that does.
    """
    settings = load_settings(home=home, environ={}, **overrides)
    repo = open_repository(settings, create=True)
    for owner in owners:
        repo.add_owner(owner)
    return settings, repo


@pytest.fixture
def registry(meshmark_home: Path) -> Iterator[tuple[Any, Any]]:
    """(settings, repository) in this test's home, with owners alice, bob and carol."""
    settings, repo = open_registry(meshmark_home)
    yield settings, repo
    repo.close()


@pytest.fixture
def settings(meshmark_home: Path) -> Any:
    """Settings of this test's home, the environment ignored (a module may override it)."""
    return load_settings(home=meshmark_home, environ={})


@pytest.fixture
def repo(settings: Any) -> Iterator[Any]:
    """A new registry under ``settings`` with one owner, alice (a module may override it)."""
    repository = open_repository(settings, create=True)
    repository.add_owner("alice")
    yield repository
    repository.close()


@pytest.fixture(name="write_ply")
def write_ply_fixture() -> Callable[[Path, Mesh], Path]:
    """``write_ply(path, mesh) -> path``: a generated mesh as a binary PLY file."""
    return write_ply


@pytest.fixture(scope="session")
def blob_mesh() -> Mesh:
    """The demo's generated asset: 10,242 vertices, 20,480 faces (seed 7)."""
    return blob()


@pytest.fixture(scope="session")
def small_blob_mesh() -> Mesh:
    """A 2,562-vertex blob (seed 7), for tests that only need some surface."""
    return blob(subdivisions=4)


@pytest.fixture
def meshmark_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh home directory, set as ``MESHMARK_HOME``; other ``MESHMARK_*`` variables unset."""
    for name in MESHMARK_ENV:
        monkeypatch.delenv(name, raising=False)
    home = tmp_path / "home"
    monkeypatch.setenv("MESHMARK_HOME", str(home))
    return home


@pytest.fixture
def blob_ply(tmp_path: Path, blob_mesh: Mesh) -> Path:
    """``blob_mesh`` written to ``<tmp>/models/blob.ply``."""
    return write_ply(tmp_path / "models" / "blob.ply", blob_mesh)


@pytest.fixture
def cli_env(meshmark_home: Path) -> dict[str, str]:
    """Environment for a CLI subprocess: this test's home, no other ``MESHMARK_*`` variable."""
    env = {k: v for k, v in os.environ.items() if k not in MESHMARK_ENV}
    env["MESHMARK_HOME"] = str(meshmark_home)
    return env


@pytest.fixture
def run_cli(cli_env: dict[str, str]) -> Iterator[Callable[..., subprocess.CompletedProcess[str]]]:
    """``run_cli("scan", path, "--json")``: ``python -m meshmark.pipeline.cli`` in a subprocess.

    Returns the completed process (``returncode``, ``stdout``, ``stderr`` as text); extra
    keyword ``env`` entries are added to the environment.
    """

    def run(*args: object, env: dict[str, str] | None = None, timeout: float = 120.0):
        return subprocess.run(
            [sys.executable, "-m", "meshmark.pipeline.cli", *map(str, args)],
            env={**cli_env, **(env or {})},
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    yield run
