"""Owner ids that differ only in case name one folder on a case-insensitive file system."""

from __future__ import annotations

from pathlib import Path

import pytest

from meshmark.db.errors import RegistryError
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository


@pytest.mark.parametrize(("first", "second"), [("acme", "ACME"), ("Über-GmbH", "über-gmbh")])
def test_an_owner_id_differing_from_another_only_in_case_is_refused(
    meshmark_home: Path, first: str, second: str
) -> None:
    repo = open_repository(load_settings(home=meshmark_home, environ={}), create=True)
    try:
        repo.add_owner(first)
        repo.add_owner("acme-2")  # a different id is fine
        with pytest.raises(RegistryError, match="only in case"):
            repo.add_owner(second)
        assert [o.id for o in repo.list_owners()] == sorted([first, "acme-2"])
    finally:
        repo.close()
