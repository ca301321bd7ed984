"""``meshmark assets reindex``: give assets registered before references existed (or whose
reference is damaged) a registration reference, from their original file.

The original is the file the asset was registered from, byte for byte (its SHA-256 is the
asset's ``source_sha256``): read from the path recorded at registration if it is still there
unchanged, or from a path given (checked the same way). It is read, welded and cleaned as ingest
does, so the reference is the one ingest would have made; rebuilding it is idempotent.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.models import Asset
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.errors import ReindexError
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.registered import reference_blobs
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.plugins.formats import read_mesh
from meshmark.plugins.formats.safety import read_limits, side_policy

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Reindexed:
    """One asset's outcome: ``error`` None when its reference was stored."""

    asset_id: str
    source: str | None
    reference_bytes: int = 0
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """As ``--json`` prints it."""
        return {"asset_id": self.asset_id, "source": self.source,
                "reference_bytes": self.reference_bytes, "error": self.error}


def _original(asset: Asset, given: Path | None, given_sha256: str | None) -> Path:
    """The asset's original file, checked against its recorded hash."""
    if given is not None:
        if given_sha256 != asset.source_sha256:
            raise ReindexError(
                f"{given} is not the file asset {asset.id} was registered from (SHA-256 differs)"
            )
        return given
    if not asset.source_path:
        raise ReindexError(
            f"asset {asset.id} has no recorded source path: give its original with --path"
        )
    path = Path(asset.source_path)
    if not path.is_file():
        raise ReindexError(
            f"the original of asset {asset.id} is no longer at {path}: give it with --path"
        )
    if sha256_file(path) != asset.source_sha256:
        raise ReindexError(
            f"the file at {path} changed since asset {asset.id} was registered: give the "
            "original with --path"
        )
    return path


def reindex_asset(
    repo: Repository, asset: Asset, *, settings: Settings, path: Path | None = None,
    path_sha256: str | None = None,
) -> Reindexed:
    """Rebuild and store one asset's reference (errors come back in the result)."""
    source: Path | None = None
    try:
        source = _original(asset, path, path_sha256)
        with side_policy(asset_roots=settings.asset_roots, protected=(settings.home,)), \
                read_limits(max_vertices=settings.max_vertices, max_faces=settings.max_faces):
            document = read_mesh(source)
        mesh = weld_and_clean(document.positions, document.faces).mesh
        reference, index = reference_blobs(mesh)
        repo.store_reference(asset.id, reference, index)
    except MeshmarkError as exc:
        return Reindexed(asset.id, str(source) if source else None, error=str(exc))
    log.info("reindexed asset %s from %s", asset.id, source)
    return Reindexed(asset.id, str(source), len(reference))


def reindex(
    repo: Repository, asset_ids: list[str], *, settings: Settings, path: Path | None = None
) -> list[Reindexed]:
    """Reindex ``asset_ids`` (none given: every asset without a reference, or with ``path`` the
    assets registered from that file)."""
    path_sha256 = sha256_file(path) if path is not None else None
    if asset_ids:
        assets = [repo.get_asset(a) for a in dict.fromkeys(asset_ids)]
    elif path is not None:
        assets = [a for a in repo.list_assets() if a.source_sha256 == path_sha256]
        if not assets:
            raise ReindexError("no asset was registered from this file", str(path))
    else:
        assets = [a for a in repo.list_assets() if not repo.has_reference(a.id)]
    return [
        reindex_asset(repo, a, settings=settings, path=path, path_sha256=path_sha256)
        for a in assets
    ]
