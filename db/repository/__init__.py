"""The registry's use cases, one facade over the modules that hold them.

:class:`Repository` is what the pipeline holds: owners (:mod:`.owners`), assets and their sealed
keys with the scan's shortlist (:mod:`.assets`), their sealed registration references
(:mod:`.references`), issued copies and the scans' audit log
(:mod:`.copies`), backups and master key rotation (:mod:`.backup`), and the job journal as
``repo.journal`` (:class:`~meshmark.db.journal.Journal`). Every method runs in its own short
transaction (read or write, see :class:`~meshmark.db.database.Database`), so the daemon and an
admin command can work on one database at once. Errors are
:class:`~meshmark.db.errors.RegistryError` naming the record; key material never appears in one.
"""

from __future__ import annotations

from meshmark.db.database import Database
from meshmark.db.journal import Journal
from meshmark.db.repository.assets import AssetRecords, SealedKey, new_asset_id, signature_bytes
from meshmark.db.repository.backup import EXPORT_FORMAT, EXPORT_VERSION, BackupRecords
from meshmark.db.repository.copies import CopyRecords
from meshmark.db.repository.owners import OwnerRecords
from meshmark.db.repository.references import ReferenceRecords, SealedReference

__all__ = [
    "EXPORT_FORMAT",
    "EXPORT_VERSION",
    "Repository",
    "SealedKey",
    "SealedReference",
    "new_asset_id",
    "signature_bytes",
]


class Repository(OwnerRecords, AssetRecords, ReferenceRecords, CopyRecords, BackupRecords):
    """Use cases over one open :class:`~meshmark.db.database.Database`."""

    def __init__(self, database: Database) -> None:
        self.database = database
        self.journal = Journal(database)

    def __repr__(self) -> str:
        return f"Repository({self.database!r})"

    def close(self) -> None:
        """Release the database's connections (the repository is unusable afterwards)."""
        self.database.close()
