"""Opening the registry from the settings: the one place the pipeline turns settings into a
:class:`~meshmark.db.repository.Repository`."""

from __future__ import annotations

from meshmark.db.repository import Repository
from meshmark.db.session import open_registry
from meshmark.pipeline.config import Settings


def open_repository(settings: Settings, *, create: bool = False) -> Repository:
    """The repository of ``settings.db_url``; ``create`` initialises it (``meshmark init``).

    Without ``create`` a registry that does not exist yet is a RegistryError telling the user
    to run ``meshmark init``. Close it with ``repo.registry.close()``.
    """
    registry = open_registry(settings.db_url, settings.home, create=create)
    return Repository(registry)
