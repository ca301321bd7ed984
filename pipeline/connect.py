"""Connecting the pipeline to its registry: the one place settings become a
:class:`~meshmark.db.repository.Repository`."""

from __future__ import annotations

from meshmark.db.database import open_database
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings


def open_repository(settings: Settings, *, create: bool = False) -> Repository:
    """The repository of ``settings.db_url``; ``create`` initialises it (``meshmark init``).

    Without ``create`` a registry that does not exist yet is a RegistryError telling the user
    to run ``meshmark init``. Close it with ``repo.close()``.
    """
    return Repository(open_database(settings.db_url, settings.home, create=create))
