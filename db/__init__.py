"""The registry: owners, assets and their encrypted keys, issued copies, scans, the job journal.

``open_database(url, home, create=False)`` gives a :class:`Database` (engine, sessions, master
key); :class:`Repository` holds the use cases over it, the job journal as ``repo.journal``. SQLite
by default, PostgreSQL by URL; the schema is managed by the Alembic migrations shipped in
:mod:`meshmark.db.migrations`.
"""

from meshmark.db.crypto import (
    decrypt_key_blob,
    encrypt_key_blob,
    load_master_key,
    master_key_id,
)
from meshmark.db.database import Database, default_url, head_revision, open_database
from meshmark.db.errors import RegistryError
from meshmark.db.journal import Journal
from meshmark.db.models import (
    JOB_DONE,
    JOB_FAILED,
    JOB_PENDING,
    JOB_RUNNING,
    OWNER_ACTIVE,
    OWNER_DISABLED,
    Asset,
    AssetKeyRow,
    IssuedCopy,
    Job,
    Owner,
    Scan,
)
from meshmark.db.repository import Repository, new_asset_id

__all__ = [
    "JOB_DONE",
    "JOB_FAILED",
    "JOB_PENDING",
    "JOB_RUNNING",
    "OWNER_ACTIVE",
    "OWNER_DISABLED",
    "Asset",
    "AssetKeyRow",
    "Database",
    "IssuedCopy",
    "Job",
    "Journal",
    "Owner",
    "RegistryError",
    "Repository",
    "Scan",
    "decrypt_key_blob",
    "default_url",
    "encrypt_key_blob",
    "head_revision",
    "load_master_key",
    "master_key_id",
    "new_asset_id",
    "open_database",
]
