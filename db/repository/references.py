"""Registration references: each asset's compact description of its original's geometry, sealed
under the master key like its key, and what the partial-match shortlist is built from.

A reference row seals two blobs, each under its own associated data (so neither can be swapped
for the other, nor for a key): the reference itself (opened only for the few assets a scan
registers against) and the asset's compact descriptor set (opened for every asset when a process
first builds the shortlist's index, :mod:`meshmark.pipeline.shortlist`). Neither is ever stored
or logged in clear. The db layer sees only bytes: what they hold is the pipeline's business.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import delete, func, select

from meshmark.db import crypto
from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import Asset, AssetReferenceRow, DescriptorIndexRow, utcnow

log = logging.getLogger(__name__)

MAX_REFERENCE_BYTES = 256 * 1024  # what one asset's reference may weigh, whatever its size
INDEX_NAME = "partial-match"  # the descriptor_index row the shortlist keeps
_IN_CHUNK = 500  # asset ids per IN (...) query (SQLite caps bound parameters)


def reference_label(asset_id: str) -> str:
    """Associated data sealing an asset's reference."""
    return f"{asset_id}#reference"


def index_label(asset_id: str) -> str:
    """Associated data sealing an asset's shortlist descriptors."""
    return f"{asset_id}#descriptors"


def descriptor_index_label(name: str = INDEX_NAME) -> str:
    """Associated data sealing the persisted descriptor index (no asset id has a ``/``)."""
    return f"descriptor-index/{name}"


@dataclass(frozen=True)
class SealedReference:
    """An asset's reference as stored (nothing opened)."""

    asset_id: str
    master_key_id: str
    nonce: bytes
    ciphertext: bytes

    def __repr__(self) -> str:
        return f"SealedReference(asset_id={self.asset_id!r})"


class ReferenceRecords:
    """Reference use cases (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

    def _seal_reference(self, asset_id: str, reference: bytes, index: bytes) -> AssetReferenceRow:
        if len(reference) > MAX_REFERENCE_BYTES:
            raise RegistryError(
                f"reference of asset {asset_id} is {len(reference)} bytes, "
                f"more than {MAX_REFERENCE_BYTES}"
            )
        master = self.database.current_master_key()
        nonce, ciphertext = crypto.encrypt_key_blob(master, reference, reference_label(asset_id))
        index_nonce, index_ciphertext = crypto.encrypt_key_blob(
            master, index, index_label(asset_id)
        )
        return AssetReferenceRow(
            asset_id=asset_id,
            nonce=nonce,
            ciphertext=ciphertext,
            index_nonce=index_nonce,
            index_ciphertext=index_ciphertext,
            master_key_id=crypto.master_key_id(master),
            created_at=utcnow(),
        )

    def store_reference(self, asset_id: str, reference: bytes, index: bytes) -> None:
        """Seal and store (or replace) an asset's reference and its shortlist descriptors."""
        sealed = self._seal_reference(asset_id, reference, index)
        with self.database.write() as session:
            if session.get(Asset, asset_id) is None:
                raise RegistryError(f"no asset {asset_id}")
            session.merge(sealed)
        log.info("stored the reference of asset %s (%d bytes)", asset_id, len(reference))

    def has_reference(self, asset_id: str) -> bool:
        """Whether the asset has a stored reference."""
        with self.database.read() as session:
            return session.get(AssetReferenceRow, asset_id) is not None

    def sealed_references(self, asset_ids: Iterable[str]) -> dict[str, SealedReference]:
        """The sealed references of several assets in one query (absent: none stored)."""
        ids = list(dict.fromkeys(asset_ids))
        if not ids:
            return {}
        with self.database.read() as session:
            rows = session.execute(
                select(AssetReferenceRow.asset_id, AssetReferenceRow.master_key_id,
                       AssetReferenceRow.nonce, AssetReferenceRow.ciphertext)
                .where(AssetReferenceRow.asset_id.in_(ids))
            ).all()
        return {r[0]: SealedReference(r[0], r[1], r[2], r[3]) for r in rows}

    def open_reference(self, sealed: SealedReference) -> bytes:
        """Decrypt one reference of :meth:`sealed_references`."""
        self._same_master(sealed.asset_id, sealed.master_key_id)
        return _open(self.database.master_key, sealed.nonce, sealed.ciphertext,
                     reference_label(sealed.asset_id), sealed.asset_id)

    def load_reference(self, asset_id: str) -> bytes | None:
        """Decrypt an asset's reference (None: it has none)."""
        sealed = self.sealed_references([asset_id]).get(asset_id)
        return None if sealed is None else self.open_reference(sealed)

    def reference_stamp(self) -> tuple[int, datetime | None]:
        """(rows, newest created_at) of the references: what the shortlist's cache checks."""
        with self.database.read() as session:
            count, newest = session.execute(
                select(func.count(AssetReferenceRow.asset_id),
                       func.max(AssetReferenceRow.created_at))
            ).one()
        return int(count), newest

    def reference_listing(self) -> dict[str, datetime]:
        """Every reference row as asset id -> stored at, nothing opened (what the persisted
        descriptor index is checked against)."""
        with self.database.read() as session:
            rows = session.execute(
                select(AssetReferenceRow.asset_id, AssetReferenceRow.created_at)
                .order_by(AssetReferenceRow.asset_id)
            ).all()
        return {a: when for a, when in rows}

    def reference_indexes(
        self, since: datetime | None = None, *, ids: Iterable[str] | None = None
    ) -> list[tuple[str, datetime, bytes | None]]:
        """Every asset's opened shortlist descriptors (``since``: only rows stored at or after
        it; ``ids``: only those assets' rows), as (asset id, stored at, blob); a row that does
        not open gives None as its blob and a logged reason, so one corrupt row cannot stop a
        scan."""
        query = select(
            AssetReferenceRow.asset_id, AssetReferenceRow.created_at,
            AssetReferenceRow.master_key_id, AssetReferenceRow.index_nonce,
            AssetReferenceRow.index_ciphertext,
        ).order_by(AssetReferenceRow.asset_id)
        if since is not None:
            query = query.where(AssetReferenceRow.created_at >= since)
        rows: list[Any] = []
        with self.database.read() as session:
            if ids is None:
                rows = list(session.execute(query).all())
            else:
                wanted = list(dict.fromkeys(ids))
                for start in range(0, len(wanted), _IN_CHUNK):
                    chunk = wanted[start : start + _IN_CHUNK]
                    rows += session.execute(
                        query.where(AssetReferenceRow.asset_id.in_(chunk))
                    ).all()
        master, ours = self.database.master_key, self.database.master_key_id
        if any(row[2] != ours for row in rows):  # rotated by another process since?
            master = self.database.current_master_key()
            ours = crypto.master_key_id(master)
        out: list[tuple[str, datetime, bytes | None]] = []
        for asset_id, created_at, key_id, nonce, ciphertext in rows:
            blob: bytes | None = None
            try:
                if key_id != ours:
                    raise RegistryError(f"sealed under master key {key_id}, not {ours}")
                blob = _open(master, nonce, ciphertext, index_label(asset_id), asset_id)
            except RegistryError as exc:
                log.warning("skipped the reference of asset %s: %s", asset_id, exc)
            out.append((asset_id, created_at, blob))
        return out

    def store_descriptor_index(self, blob: bytes, name: str = INDEX_NAME) -> None:
        """Seal and store (or replace) the partial-match shortlist's persisted index."""
        master = self.database.current_master_key()
        nonce, ciphertext = crypto.encrypt_key_blob(master, blob, descriptor_index_label(name))
        with self.database.write() as session:
            session.merge(DescriptorIndexRow(
                name=name, nonce=nonce, ciphertext=ciphertext,
                master_key_id=crypto.master_key_id(master), created_at=utcnow(),
            ))
        log.debug("stored the descriptor index (%d bytes)", len(blob))

    def load_descriptor_index(self, name: str = INDEX_NAME) -> bytes | None:
        """The persisted index, opened (None: none stored); RegistryError if it is sealed under
        another master key or does not open (tampered)."""
        with self.database.read() as session:
            row = session.get(DescriptorIndexRow, name)
        if row is None:
            return None
        ours = self.database.master_key_id
        if row.master_key_id != ours:
            raise RegistryError(
                f"the descriptor index is sealed under master key {row.master_key_id}, "
                f"this registry's is {ours}"
            )
        try:
            return crypto.decrypt_key_blob(self.database.master_key, row.nonce, row.ciphertext,
                                           descriptor_index_label(name))  # fmt: skip
        except RegistryError:
            raise RegistryError(
                "cannot decrypt the descriptor index: wrong master key or tampered registry"
            ) from None

    def _same_master(self, asset_id: str, key_id: str) -> None:
        ours = self.database.master_key_id
        if key_id != ours:  # rotated by another process since this one read it?
            ours = crypto.master_key_id(self.database.current_master_key())
        if key_id != ours:
            raise RegistryError(
                f"the reference of asset {asset_id} is encrypted under master key {key_id}, "
                f"this registry's master key is {ours}"
            )

    def reseal_references(self, session: Any, old: bytes, new: bytes) -> int:
        """Re-seal every reference row from ``old`` to ``new`` inside the caller's transaction
        (the master key rotation's); returns how many were re-sealed."""
        old_id, new_id = crypto.master_key_id(old), crypto.master_key_id(new)
        rows = list(session.scalars(
            select(AssetReferenceRow).order_by(AssetReferenceRow.asset_id)
        ))
        foreign = [r.asset_id for r in rows if r.master_key_id not in (old_id, new_id)]
        if foreign:
            raise RegistryError(
                f"{len(foreign)} asset reference(s) (first: {foreign[0]}) are sealed under "
                "neither the old nor the new master key"
            )
        done = 0
        for row in rows:
            if row.master_key_id == new_id:
                continue
            reseal_row(row, old, new)
            done += 1
        # The persisted descriptor index is derived from these rows: dropped, not re-sealed
        # (the next scan rebuilds it under the new key).
        session.execute(delete(DescriptorIndexRow))
        return done


def reseal_row(row: AssetReferenceRow, old: bytes, new: bytes) -> None:
    """Move one reference row from master key ``old`` to ``new`` (both of its blobs)."""
    aid = row.asset_id
    blob = _open(old, row.nonce, row.ciphertext, reference_label(aid), aid)
    index = _open(old, row.index_nonce, row.index_ciphertext, index_label(aid), aid)
    row.nonce, row.ciphertext = crypto.encrypt_key_blob(new, blob, reference_label(aid))
    row.index_nonce, row.index_ciphertext = crypto.encrypt_key_blob(new, index, index_label(aid))
    row.master_key_id = crypto.master_key_id(new)


def _open(master: bytes, nonce: bytes, ciphertext: bytes, label: str, asset_id: str) -> bytes:
    try:
        return crypto.decrypt_key_blob(master, nonce, ciphertext, label)
    except RegistryError:
        raise RegistryError(
            f"cannot decrypt the reference of asset {asset_id}: wrong master key or tampered "
            "registry"
        ) from None
