"""Assets and their keys: registering a source model, sealing its key, the scan's shortlist."""

from __future__ import annotations

import logging
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from meshmark.db import crypto
from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import Asset, AssetKeyRow, utcnow

log = logging.getLogger(__name__)


def new_asset_id() -> str:
    """A fresh asset id: ``a-`` and 12 random hex digits."""
    return "a-" + secrets.token_hex(6)


def signature_bytes(signature: np.ndarray | bytes) -> bytes:
    """The stored form of a shape signature: float32 bytes of a flat, finite vector."""
    if isinstance(signature, bytes | bytearray | memoryview):
        return bytes(signature)
    vector = np.asarray(signature, dtype=np.float32).ravel()
    if vector.size == 0 or not np.all(np.isfinite(vector)):
        raise RegistryError("asset signature must be a non-empty finite vector")
    return vector.tobytes()


@dataclass(frozen=True)
class SealedKey:
    """An asset's key as stored: encrypted under the master key ``master_key_id``."""

    asset_id: str
    master_key_id: str
    nonce: bytes
    ciphertext: bytes

    def __repr__(self) -> str:  # no ciphertext in logs either
        return f"SealedKey(asset_id={self.asset_id!r}, master_key_id={self.master_key_id!r})"


class AssetRecords:
    """Asset and key use cases (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

    def add_asset(
        self,
        *,
        source_sha256: str,
        name: str | None,
        n_vertices: int,
        n_faces: int,
        signature: np.ndarray | bytes,
        profile: str,
        n_bits: int,
        key_blob: bytes | None = None,
        asset_id: str | None = None,
        source_path: str | None = None,
        reference: tuple[bytes, bytes] | None = None,
    ) -> Asset:
        """Register a source model, with its key in the same transaction when given.

        An asset without its key is useless, so pass ``key_blob`` here rather than calling
        :meth:`store_key` afterwards whenever possible. ``reference``: (registration reference,
        shortlist descriptors) blobs, sealed and stored with it
        (:mod:`~meshmark.db.repository.references`); ``source_path``: where the file was read.
        """
        asset_id = asset_id or new_asset_id()
        sealed = self._seal(asset_id, key_blob) if key_blob is not None else None
        sealed_reference = (
            self._seal_reference(asset_id, *reference)  # type: ignore[attr-defined]
            if reference is not None else None
        )
        try:
            with self.database.write() as session:
                existing = session.scalars(
                    select(Asset.id).where(
                        Asset.source_sha256 == source_sha256, Asset.profile == profile
                    )
                ).first()
                if existing is not None:
                    raise RegistryError(
                        f"asset {existing} already registers this file with profile {profile}"
                    )
                if session.get(Asset, asset_id) is not None:
                    raise RegistryError(f"asset {asset_id} already exists")
                asset = Asset(
                    id=asset_id,
                    source_sha256=source_sha256,
                    name=name,
                    n_vertices=int(n_vertices),
                    n_faces=int(n_faces),
                    signature=signature_bytes(signature),
                    profile=profile,
                    n_bits=int(n_bits),
                    created_at=utcnow(),
                    source_path=source_path,
                )
                session.add(asset)
                if sealed is not None or sealed_reference is not None:
                    session.flush()
                if sealed is not None:
                    session.add(sealed)
                if sealed_reference is not None:
                    session.add(sealed_reference)
        except RegistryError as exc:
            if isinstance(exc.__cause__, IntegrityError):
                raise RegistryError(f"asset {asset_id} or its source file already exists") from None
            raise
        finally:
            self.database.invalidate_signatures()
        log.info("added asset %s (%s)", asset_id, name)
        return asset

    def get_asset(self, asset_id: str) -> Asset:
        """The asset, or a RegistryError naming the missing id."""
        with self.database.read() as session:
            asset = session.get(Asset, asset_id)
        if asset is None:
            raise RegistryError(f"no asset {asset_id}")
        return asset

    def list_assets(self) -> list[Asset]:
        """All assets, oldest first."""
        with self.database.read() as session:
            return list(session.scalars(select(Asset).order_by(Asset.created_at, Asset.id)))

    def find_asset_by_hash(self, source_sha256: str, profile: str | None = None) -> Asset | None:
        """The asset registered for this source file (and profile), if any."""
        query = select(Asset).where(Asset.source_sha256 == source_sha256).order_by(Asset.id)
        if profile is not None:
            query = query.where(Asset.profile == profile)
        with self.database.read() as session:
            return session.scalars(query).first()

    def count_assets(self) -> int:
        """How many assets the registry holds."""
        with self.database.read() as session:
            return int(session.scalar(select(func.count()).select_from(Asset)) or 0)

    def _seal(self, asset_id: str, blob: bytes) -> AssetKeyRow:
        master = self.database.current_master_key()
        nonce, ciphertext = crypto.encrypt_key_blob(master, blob, asset_id)
        return AssetKeyRow(
            asset_id=asset_id,
            nonce=nonce,
            ciphertext=ciphertext,
            master_key_id=crypto.master_key_id(master),
            created_at=utcnow(),
        )

    def store_key(self, asset_id: str, blob: bytes) -> None:
        """Encrypt and store (or replace) the key blob of an existing asset."""
        sealed = self._seal(asset_id, blob)
        with self.database.write() as session:
            if session.get(Asset, asset_id) is None:
                raise RegistryError(f"no asset {asset_id}")
            session.merge(sealed)
        log.info("stored key of asset %s (master key %s)", asset_id, sealed.master_key_id)

    def load_key(self, asset_id: str) -> bytes:
        """Decrypt the key blob of an asset."""
        with self.database.read() as session:
            row = session.get(AssetKeyRow, asset_id)
        if row is None:
            raise RegistryError(f"no key stored for asset {asset_id}")
        return self._unseal(row)

    def sealed_keys(self, asset_ids: Iterable[str]) -> dict[str, SealedKey]:
        """The sealed key blobs of several assets in one query (a scan's shortlist), nothing
        decrypted yet (:meth:`open_key` opens one when it is used); assets without a stored key
        are absent from the result."""
        ids = list(dict.fromkeys(asset_ids))
        if not ids:
            return {}
        with self.database.read() as session:
            rows = session.scalars(select(AssetKeyRow).where(AssetKeyRow.asset_id.in_(ids)))
            return {
                r.asset_id: SealedKey(r.asset_id, r.master_key_id, r.nonce, r.ciphertext)
                for r in rows
            }

    def open_key(self, sealed: SealedKey) -> bytes:
        """Decrypt one key blob of :meth:`sealed_keys`."""
        return self._unseal(sealed)

    def _unseal(self, row: AssetKeyRow | SealedKey) -> bytes:
        ours = self.database.master_key_id
        if row.master_key_id != ours:  # rotated by another process since this one read it?
            ours = crypto.master_key_id(self.database.current_master_key())
        if row.master_key_id != ours:
            raise RegistryError(
                f"the key of asset {row.asset_id} is encrypted under master key "
                f"{row.master_key_id}, this registry's master key is {ours}"
            )
        return crypto.decrypt_key_blob(
            self.database.master_key, row.nonce, row.ciphertext, row.asset_id
        )

    # ---------------------------------------------------------------- shortlist

    def _signature_stamp(self, session: Session) -> tuple[Any, ...]:
        # Cheap fingerprint of the assets table, so inserts by another process refresh the cache.
        count, newest = session.execute(
            select(func.count(Asset.id), func.max(Asset.created_at))
        ).one()
        return (int(count), str(newest))

    def _signatures(self) -> dict[int, tuple[list[str], np.ndarray]]:
        database = self.database
        with database.read() as session:
            stamp = self._signature_stamp(session)
            if database.signature_cache is not None and database.signature_cache_stamp == stamp:
                return database.signature_cache
            rows = session.execute(select(Asset.id, Asset.signature).order_by(Asset.id)).all()
        by_dim: dict[int, tuple[list[str], list[np.ndarray]]] = {}
        for asset_id, blob in rows:
            vector = np.frombuffer(blob, dtype=np.float32)
            ids, vectors = by_dim.setdefault(vector.size, ([], []))
            ids.append(asset_id)
            vectors.append(vector)
        cache = {dim: (ids, np.vstack(vectors)) for dim, (ids, vectors) in by_dim.items()}
        database.signature_cache, database.signature_cache_stamp = cache, stamp
        return cache

    def shortlist(self, signature: np.ndarray, k: int) -> list[str]:
        """Ids of the ``k`` assets whose signature is nearest (L2) to ``signature``, nearest first.

        Only assets whose signature has the same length are compared. The matrix of signatures
        is loaded once per registry and reused until the assets table changes.
        """
        query = np.asarray(signature, dtype=np.float32).ravel()
        entry = self._signatures().get(query.size)
        if entry is None or k <= 0:
            return []
        ids, matrix = entry
        distances = np.einsum("ij,ij->i", matrix - query, matrix - query)
        k = min(k, len(ids))
        nearest = np.argpartition(distances, k - 1)[:k] if k < len(ids) else np.arange(len(ids))
        order = nearest[np.argsort(distances[nearest], kind="stable")]
        return [ids[i] for i in order]
