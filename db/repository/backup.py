"""Backups and master key rotation: the registry as a whole."""

from __future__ import annotations

import base64
import contextlib
import hashlib
import hmac
import json
import logging
import os
import tempfile
from collections.abc import Iterable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import LargeBinary, select

from meshmark.db import crypto
from meshmark.db.database import MASTER_KEY_CHECK, Database, head_revision
from meshmark.db.errors import RegistryError
from meshmark.db.journal import Journal
from meshmark.db.models import (
    Asset,
    AssetKeyRow,
    AssetReferenceRow,
    IssuedCopy,
    Job,
    Owner,
    RegistrySetting,
    Scan,
    UTCDateTime,
    utcnow,
)
from meshmark.db.repository.copies import CopyRecords
from meshmark.db.repository.references import reseal_row

log = logging.getLogger(__name__)

EXPORT_FORMAT = "meshmark-registry"
EXPORT_VERSION = 1


_EXPORT_LABEL = b"meshmark/export-signature/v1"


def export_signature(master: bytes, document: Mapping[str, Any]) -> str:
    """HMAC-SHA256 of the export's canonical JSON (everything but ``signature``) under a key
    derived from the master key."""
    key = hmac.new(bytes(master), _EXPORT_LABEL, hashlib.sha256).digest()
    body = {k: v for k, v in document.items() if k != "signature"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hmac.new(key, canonical.encode("ascii"), hashlib.sha256).hexdigest()



def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically, owner-only (0600) from its first byte.

    A fresh temporary name beside it (never a file of the user's), removed if the write fails,
    so a failure leaves neither a partial export nor a stray file; a RegistryError naming
    ``path`` otherwise.
    """
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise RegistryError(f"cannot write the export: {exc.strerror or exc}", str(path)) from None

class BackupRecords:
    """Export, import and rotation (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

    def export_registry(self, path: Path) -> dict[str, int]:
        """Write the whole registry as JSON (keys stay encrypted); returns rows per table."""
        with self.database.read() as session:
            tables = {
                "owners": [_row(o) for o in session.scalars(select(Owner).order_by(Owner.id))],
                "assets": [_row(a) for a in session.scalars(select(Asset).order_by(Asset.id))],
                "asset_keys": [
                    _row(k)
                    for k in session.scalars(select(AssetKeyRow).order_by(AssetKeyRow.asset_id))
                ],
                "asset_references": [
                    _row(r) for r in session.scalars(
                        select(AssetReferenceRow).order_by(AssetReferenceRow.asset_id)
                    )
                ],
                "issued_copies": [
                    _row(i, skip=("id",))
                    for i in session.scalars(select(IssuedCopy).order_by(IssuedCopy.id))
                ],
                "scans": [
                    _row(s, skip=("id",)) for s in session.scalars(select(Scan).order_by(Scan.id))
                ],
                "jobs": [
                    _row(j, skip=("id",)) for j in session.scalars(select(Job).order_by(Job.id))
                ],
            }
        document = {
            "format": EXPORT_FORMAT,
            "version": EXPORT_VERSION,
            "schema_revision": head_revision(),
            "exported_at": utcnow().isoformat(),
            "master_key_id": self.database.master_key_id,
            "tables": tables,
        }
        document["signature"] = export_signature(self.database.master_key, document)
        _write_private(Path(path), json.dumps(document, indent=1, sort_keys=True))
        return {name: len(rows) for name, rows in tables.items()}

    def import_registry(
        self,
        path: Path,
        *,
        allow_foreign_master_key: bool = False,
        source_master_key: bytes | None = None,
    ) -> dict[str, int]:
        """Merge an export into this registry; rows already present are skipped (idempotent).

        Keys sealed under another master key are refused, unless ``source_master_key`` (that key)
        is given, which re-seals them under ours, or ``allow_foreign_master_key``, which stores
        them as they are (they will open only with that other key). Returns rows added per table.
        """
        path = Path(path)
        try:
            document = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:
            raise RegistryError(f"cannot read registry export: {exc}", path=str(path)) from None
        if not isinstance(document, dict) or document.get("format") != EXPORT_FORMAT:
            raise RegistryError("not a meshmark registry export", path=str(path))
        if document.get("version") != EXPORT_VERSION:
            raise RegistryError(
                f"registry export version {document.get('version')} is not supported",
                path=str(path),
            )
        ours = self.database.master_key_id
        theirs = document.get("master_key_id")
        reseal_from: bytes | None = None
        if theirs != ours:
            if source_master_key is not None:
                if crypto.master_key_id(source_master_key) != theirs:
                    raise RegistryError(
                        f"the given source master key is not {theirs}, the export's",
                        path=str(path),
                    )
                reseal_from = source_master_key
            elif not allow_foreign_master_key:
                raise RegistryError(
                    f"export is sealed under master key {theirs}, this registry uses {ours}; "
                    "pass the exporting home's key (--source-key-file FILE) or store the keys "
                    "as sealed (--allow-foreign-master-key)",
                    path=str(path),
                )
        # Issue 12 #8: nothing is merged unless the whole document carries the signature of the
        # master key it was exported under (so an issued copy's owner cannot be changed).
        signer = reseal_from if reseal_from is not None else (
            self.database.master_key if theirs == ours else None
        )
        if signer is None:
            raise RegistryError(
                f"export is signed under master key {theirs}: give that key (--source-key-file) "
                "to verify it, even to store its keys as they are", path=str(path),
            )
        claimed = document.pop("signature", None)
        if not isinstance(claimed, str) or not hmac.compare_digest(
            claimed, export_signature(signer, document)
        ):
            raise RegistryError(
                "export signature does not verify: the file was changed after it was exported "
                "(or was written by a meshmark without signed exports); nothing imported",
                path=str(path),
            )
        if allow_foreign_master_key and reseal_from is not None:
            reseal_from = None  # verified with the source key; its keys are stored as they are
        tables = document.get("tables", {})
        added = dict.fromkeys(
            ("owners", "assets", "asset_keys", "asset_references", "issued_copies", "scans",
             "jobs"), 0
        )
        try:
            with self.database.write() as session:
                for row in tables.get("owners", []):
                    if session.get(Owner, row["id"]) is None:
                        session.add(Owner(**_unrow(Owner, row)))
                        added["owners"] += 1
                for row in tables.get("assets", []):
                    if session.get(Asset, row["id"]) is None:
                        session.add(Asset(**_unrow(Asset, row)))
                        added["assets"] += 1
                session.flush()
                for row in tables.get("asset_keys", []):
                    if session.get(AssetKeyRow, row["asset_id"]) is not None:
                        continue
                    key = AssetKeyRow(**_unrow(AssetKeyRow, row))
                    if reseal_from is not None and key.master_key_id == theirs:
                        blob = crypto.decrypt_key_blob(
                            reseal_from, key.nonce, key.ciphertext, key.asset_id
                        )
                        key.nonce, key.ciphertext = crypto.encrypt_key_blob(
                            self.database.master_key, blob, key.asset_id
                        )
                        key.master_key_id = ours
                    session.add(key)
                    added["asset_keys"] += 1
                for row in tables.get("asset_references", []):  # sealed like the keys
                    if session.get(AssetReferenceRow, row["asset_id"]) is not None:
                        continue
                    reference = AssetReferenceRow(**_unrow(AssetReferenceRow, row))
                    if reseal_from is not None and reference.master_key_id == theirs:
                        reseal_row(reference, reseal_from, self.database.master_key)
                    session.add(reference)
                    added["asset_references"] += 1
                session.flush()
                for row in tables.get("issued_copies", []):
                    values = _unrow(IssuedCopy, row)
                    if (
                        CopyRecords.find_issue(
                            session, values["asset_id"], values["owner_id"], values["output_sha256"]
                        )
                        is None
                    ):
                        session.add(IssuedCopy(**values))
                        added["issued_copies"] += 1
                for row in tables.get("scans", []):
                    values = _unrow(Scan, row)
                    duplicate = session.scalars(
                        select(Scan.id).where(
                            Scan.file_sha256 == values["file_sha256"],
                            Scan.scanned_at == values["scanned_at"],
                        )
                    ).first()
                    if duplicate is None:
                        session.add(Scan(**values))
                        added["scans"] += 1
                for row in tables.get("jobs", []):
                    values = _unrow(Job, row)
                    if (
                        Journal.find(
                            session,
                            values["input_sha256"],
                            values["owner_id"],
                            values["output_path"],
                        )
                        is None
                    ):
                        session.add(Job(**values))
                        added["jobs"] += 1
        except (KeyError, TypeError, ValueError) as exc:
            raise RegistryError(f"malformed registry export: {exc!r}", path=str(path)) from None
        finally:
            self.database.invalidate_signatures()
        return added

    def rotate_master_key(
        self, old: bytes, new: bytes | None = None, *, write_key_file: bool = True
    ) -> str:
        """Re-seal every asset key and reference from ``old`` to ``new`` (fresh if None) in one
        transaction.

        The new key file is written next to the old one first and moved over it only after the
        database commits, so a failure at any step leaves a key that opens every row. Returns the
        new key's id. With the key in ``MESHMARK_MASTER_KEY``, pass ``write_key_file=False`` and
        update the environment yourself.
        """
        new = crypto.generate_master_key() if new is None else bytes(new)
        old_id, new_id = crypto.master_key_id(old), crypto.master_key_id(new)
        if old_id == new_id:
            raise RegistryError("the new master key is the old one")
        if write_key_file and self.database.master_key_from_env:
            raise RegistryError(
                f"the master key comes from {crypto.MASTER_KEY_ENV}: rotate with "
                "write_key_file=False and update the environment"
            )
        key_path = self.database.master_key_path
        with crypto.rotation_lock(key_path) if write_key_file else contextlib.nullcontext():
            return self._rotate(old, new, key_path, write_key_file)

    def _rotate(self, old: bytes, new: bytes, key_path: Path, write_key_file: bool) -> str:
        old_id, new_id = crypto.master_key_id(old), crypto.master_key_id(new)
        pending = key_path.with_name(key_path.name + ".new")
        if write_key_file:
            if key_path.exists() and crypto.read_master_key_file(key_path) != old:
                raise RegistryError("the old key is not the one in the key file", str(key_path))
            crypto.write_master_key_file(pending, new)
        try:
            with self.database.write() as session:
                rows = list(session.scalars(select(AssetKeyRow).order_by(AssetKeyRow.asset_id)))
                foreign = [r.asset_id for r in rows if r.master_key_id not in (old_id, new_id)]
                if foreign:
                    raise RegistryError(
                        f"{len(foreign)} asset key(s) (first: {foreign[0]}) are sealed under "
                        "neither the old nor the new master key"
                    )
                check = session.get(RegistrySetting, MASTER_KEY_CHECK)
                if check is None:
                    session.add(RegistrySetting(name=MASTER_KEY_CHECK,
                                                value=crypto.master_key_check(new)))
                else:
                    check.value = crypto.master_key_check(new)
                for row in rows:
                    if row.master_key_id == new_id:
                        continue
                    blob = crypto.decrypt_key_blob(old, row.nonce, row.ciphertext, row.asset_id)
                    row.nonce, row.ciphertext = crypto.encrypt_key_blob(new, blob, row.asset_id)
                    row.master_key_id = new_id
                references = self.reseal_references(session, old, new)  # type: ignore[attr-defined]
        except BaseException:
            pending.unlink(missing_ok=True)
            raise
        if write_key_file:
            pending.replace(key_path)
        self.database.set_master_key(new)
        log.info("rotated master key %s -> %s (%d asset keys, %d references)", old_id, new_id,
                 len(rows), references)
        return new_id


# -------------------------------------------------------------------- JSON rows


def _row(obj: Any, skip: Iterable[str] = ()) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for column in obj.__table__.columns:
        if column.key in skip:
            continue
        value = getattr(obj, column.key)
        if isinstance(value, bytes):
            value = {"b64": base64.b64encode(value).decode("ascii")}
        elif isinstance(value, datetime):
            value = value.isoformat()
        out[column.key] = value
    return out


def _unrow(model: type[Any], row: Mapping[str, Any]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for column in model.__table__.columns:
        if column.key not in row:
            continue
        value = row[column.key]
        if value is not None and isinstance(column.type, LargeBinary):
            value = base64.b64decode(value["b64"])
        elif value is not None and isinstance(column.type, UTCDateTime):
            value = datetime.fromisoformat(value)
        values[column.key] = value
    return values
