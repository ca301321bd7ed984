"""The registry's use cases: owners, assets and their keys, issued copies, scans, jobs, backups.

Every method runs in its own short transaction (read or write, see :class:`Registry`), so the
daemon and an admin command can work on one database at once. Errors are :class:`RegistryError`
naming the record; key material never appears in one.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import LargeBinary, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from meshmark.core.errors import RegistryError
from meshmark.db import crypto
from meshmark.db.models import (
    JOB_DONE,
    JOB_FAILED,
    JOB_PENDING,
    JOB_RUNNING,
    JOB_STATES,
    OWNER_ACTIVE,
    OWNER_DISABLED,
    Asset,
    AssetKey,
    IssuedCopy,
    Job,
    Owner,
    RegistrySetting,
    Scan,
    UTCDateTime,
    utcnow,
)
from meshmark.db.owner_ids import check_owner_id
from meshmark.db.session import MASTER_KEY_CHECK, Registry, head_revision

log = logging.getLogger(__name__)

EXPORT_FORMAT = "meshmark-registry"
EXPORT_VERSION = 1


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


class Repository:
    """Use cases over one open :class:`Registry`."""

    def __init__(self, registry: Registry) -> None:
        self.registry = registry

    def __repr__(self) -> str:
        return f"Repository({self.registry!r})"

    # ---------------------------------------------------------------- owners

    def add_owner(self, owner_id: str, name: str | None = None, email: str | None = None) -> Owner:
        """Register a customer; its id is kept exactly as given and must follow
        :mod:`meshmark.db.owner_ids` (it names the owner's folders)."""
        check_owner_id(owner_id)
        try:
            with self.registry.write() as session:
                if session.get(Owner, owner_id) is not None:
                    raise RegistryError(f"owner {owner_id} already exists")
                owner = Owner(
                    id=owner_id, name=name, email=email, status=OWNER_ACTIVE, created_at=utcnow()
                )
                session.add(owner)
                session.flush()
        except RegistryError as exc:
            # The other process won the race between our check and our insert.
            if isinstance(exc.__cause__, IntegrityError):
                raise RegistryError(f"owner {owner_id} already exists") from None
            raise
        log.info("added owner %s", owner_id)
        return owner

    def get_owner(self, owner_id: str) -> Owner:
        """The owner, or a RegistryError naming the missing id."""
        with self.registry.read() as session:
            owner = session.get(Owner, owner_id)
        if owner is None:
            raise RegistryError(f"no owner {owner_id}")
        return owner

    def list_owners(self, status: str | None = None) -> list[Owner]:
        """All owners by id (optionally only ``active`` or ``disabled`` ones)."""
        query = select(Owner).order_by(Owner.id)
        if status is not None:
            query = query.where(Owner.status == status)
        with self.registry.read() as session:
            return list(session.scalars(query))

    def disable_owner(self, owner_id: str) -> Owner:
        """Stop issuing copies to an owner; past copies still scan to them."""
        with self.registry.write() as session:
            owner = session.get(Owner, owner_id)
            if owner is None:
                raise RegistryError(f"no owner {owner_id}")
            owner.status = OWNER_DISABLED
        log.info("disabled owner %s", owner_id)
        return owner

    # ---------------------------------------------------------------- assets and keys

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
    ) -> Asset:
        """Register a source model, with its key in the same transaction when given.

        An asset without its key is useless, so pass ``key_blob`` here rather than calling
        :meth:`store_key` afterwards whenever possible.
        """
        asset_id = asset_id or new_asset_id()
        sealed = self._seal(asset_id, key_blob) if key_blob is not None else None
        try:
            with self.registry.write() as session:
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
                )
                session.add(asset)
                if sealed is not None:
                    session.flush()
                    session.add(sealed)
        except RegistryError as exc:
            if isinstance(exc.__cause__, IntegrityError):
                raise RegistryError(f"asset {asset_id} or its source file already exists") from None
            raise
        finally:
            self.registry.invalidate_signatures()
        log.info("added asset %s (%s)", asset_id, name)
        return asset

    def get_asset(self, asset_id: str) -> Asset:
        """The asset, or a RegistryError naming the missing id."""
        with self.registry.read() as session:
            asset = session.get(Asset, asset_id)
        if asset is None:
            raise RegistryError(f"no asset {asset_id}")
        return asset

    def list_assets(self) -> list[Asset]:
        """All assets, oldest first."""
        with self.registry.read() as session:
            return list(session.scalars(select(Asset).order_by(Asset.created_at, Asset.id)))

    def find_asset_by_hash(self, source_sha256: str, profile: str | None = None) -> Asset | None:
        """The asset registered for this source file (and profile), if any."""
        query = select(Asset).where(Asset.source_sha256 == source_sha256).order_by(Asset.id)
        if profile is not None:
            query = query.where(Asset.profile == profile)
        with self.registry.read() as session:
            return session.scalars(query).first()

    def count_assets(self) -> int:
        """How many assets the registry holds."""
        with self.registry.read() as session:
            return int(session.scalar(select(func.count()).select_from(Asset)) or 0)

    def _seal(self, asset_id: str, blob: bytes) -> AssetKey:
        master = self.registry.master_key
        nonce, ciphertext = crypto.encrypt_key_blob(master, blob, asset_id)
        return AssetKey(
            asset_id=asset_id,
            nonce=nonce,
            ciphertext=ciphertext,
            master_key_id=crypto.master_key_id(master),
            created_at=utcnow(),
        )

    def store_key(self, asset_id: str, blob: bytes) -> None:
        """Encrypt and store (or replace) the key blob of an existing asset."""
        sealed = self._seal(asset_id, blob)
        with self.registry.write() as session:
            if session.get(Asset, asset_id) is None:
                raise RegistryError(f"no asset {asset_id}")
            session.merge(sealed)
        log.info("stored key of asset %s (master key %s)", asset_id, sealed.master_key_id)

    def load_key(self, asset_id: str) -> bytes:
        """Decrypt the key blob of an asset."""
        with self.registry.read() as session:
            row = session.get(AssetKey, asset_id)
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
        with self.registry.read() as session:
            rows = session.scalars(select(AssetKey).where(AssetKey.asset_id.in_(ids)))
            return {
                r.asset_id: SealedKey(r.asset_id, r.master_key_id, r.nonce, r.ciphertext)
                for r in rows
            }

    def open_key(self, sealed: SealedKey) -> bytes:
        """Decrypt one key blob of :meth:`sealed_keys`."""
        return self._unseal(sealed)

    def _unseal(self, row: AssetKey | SealedKey) -> bytes:
        ours = self.registry.master_key_id
        if row.master_key_id != ours:
            raise RegistryError(
                f"the key of asset {row.asset_id} is encrypted under master key "
                f"{row.master_key_id}, this registry's master key is {ours}"
            )
        return crypto.decrypt_key_blob(
            self.registry.master_key, row.nonce, row.ciphertext, row.asset_id
        )

    # ---------------------------------------------------------------- shortlist

    def _signature_stamp(self, session: Session) -> tuple[Any, ...]:
        # Cheap fingerprint of the assets table, so inserts by another process refresh the cache.
        count, newest = session.execute(
            select(func.count(Asset.id), func.max(Asset.created_at))
        ).one()
        return (int(count), str(newest))

    def _signatures(self) -> dict[int, tuple[list[str], np.ndarray]]:
        registry = self.registry
        with registry.read() as session:
            stamp = self._signature_stamp(session)
            if registry.signature_cache is not None and registry.signature_cache_stamp == stamp:
                return registry.signature_cache
            rows = session.execute(select(Asset.id, Asset.signature).order_by(Asset.id)).all()
        by_dim: dict[int, tuple[list[str], list[np.ndarray]]] = {}
        for asset_id, blob in rows:
            vector = np.frombuffer(blob, dtype=np.float32)
            ids, vectors = by_dim.setdefault(vector.size, ([], []))
            ids.append(asset_id)
            vectors.append(vector)
        cache = {dim: (ids, np.vstack(vectors)) for dim, (ids, vectors) in by_dim.items()}
        registry.signature_cache, registry.signature_cache_stamp = cache, stamp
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

    # ---------------------------------------------------------------- issued copies

    def record_issue(
        self,
        *,
        asset_id: str,
        owner_id: str,
        payload_hex: str,
        output_sha256: str,
        output_path: str | None,
        params: Mapping[str, Any] | None = None,
    ) -> IssuedCopy:
        """Record a delivered copy; recording the same copy twice returns the first record."""
        key = (asset_id, owner_id, output_sha256)
        try:
            with self.registry.write() as session:
                existing = self._find_issue(session, *key)
                if existing is not None:
                    return existing
                owner = session.get(Owner, owner_id)
                if owner is None:
                    raise RegistryError(f"no owner {owner_id}")
                if owner.status != OWNER_ACTIVE:
                    raise RegistryError(f"owner {owner_id} is disabled")
                if session.get(Asset, asset_id) is None:
                    raise RegistryError(f"no asset {asset_id}")
                issue = IssuedCopy(
                    asset_id=asset_id,
                    owner_id=owner_id,
                    payload_hex=payload_hex,
                    output_sha256=output_sha256,
                    output_path=output_path,
                    params=dict(params or {}),
                    issued_at=utcnow(),
                )
                session.add(issue)
                session.flush()
        except RegistryError as exc:
            if not isinstance(exc.__cause__, IntegrityError):
                raise
            with self.registry.read() as session:  # lost a PostgreSQL race: theirs is ours
                existing = self._find_issue(session, *key)
            if existing is None:
                raise
            return existing
        return issue

    @staticmethod
    def _find_issue(
        session: Session, asset_id: str, owner_id: str, output_sha256: str
    ) -> IssuedCopy | None:
        return session.scalars(
            select(IssuedCopy).where(
                IssuedCopy.asset_id == asset_id,
                IssuedCopy.owner_id == owner_id,
                IssuedCopy.output_sha256 == output_sha256,
            )
        ).first()

    def issues_for_asset(self, asset_id: str) -> list[IssuedCopy]:
        """Every copy of an asset, oldest first: the candidates a scan tests."""
        query = select(IssuedCopy).where(IssuedCopy.asset_id == asset_id).order_by(IssuedCopy.id)
        with self.registry.read() as session:
            return list(session.scalars(query))

    def owners_of_assets(self, asset_ids: Iterable[str]) -> dict[str, list[str]]:
        """The owners each asset was issued to, in order of first issue, for several assets in
        one query (the candidates a scan tests); assets never issued are absent."""
        ids = list(dict.fromkeys(asset_ids))
        if not ids:
            return {}
        query = (
            select(IssuedCopy.asset_id, IssuedCopy.owner_id)
            .where(IssuedCopy.asset_id.in_(ids))
            .order_by(IssuedCopy.id)
        )
        owners: dict[str, dict[str, None]] = {}
        with self.registry.read() as session:
            for asset_id, owner_id in session.execute(query):
                owners.setdefault(asset_id, {})[owner_id] = None
        return {asset_id: list(found) for asset_id, found in owners.items()}

    def issues_for_owner(self, owner_id: str) -> list[IssuedCopy]:
        """Every copy delivered to an owner, oldest first."""
        query = select(IssuedCopy).where(IssuedCopy.owner_id == owner_id).order_by(IssuedCopy.id)
        with self.registry.read() as session:
            return list(session.scalars(query))

    def find_issue_by_output_hash(self, output_sha256: str) -> IssuedCopy | None:
        """The copy whose delivered file has exactly this hash (an unmodified leak)."""
        query = select(IssuedCopy).where(IssuedCopy.output_sha256 == output_sha256)
        with self.registry.read() as session:
            return session.scalars(query.order_by(IssuedCopy.id)).first()

    # ---------------------------------------------------------------- scans (audit log)

    def record_scan(
        self,
        *,
        file_sha256: str,
        file_name: str | None,
        verdict: str,
        best_asset_id: str | None = None,
        best_owner_id: str | None = None,
        false_alarm_probability: float | None = None,
        result: Mapping[str, Any] | None = None,
    ) -> Scan:
        """Append a scan to the audit log."""
        with self.registry.write() as session:
            scan = Scan(
                file_sha256=file_sha256,
                file_name=file_name,
                verdict=verdict,
                best_asset_id=best_asset_id,
                best_owner_id=best_owner_id,
                false_alarm_probability=(
                    None if false_alarm_probability is None else float(false_alarm_probability)
                ),
                result=dict(result or {}),
                scanned_at=utcnow(),
            )
            session.add(scan)
            session.flush()
        return scan

    def recent_scans(self, limit: int = 20) -> list[Scan]:
        """The newest scans, newest first."""
        query = select(Scan).order_by(Scan.scanned_at.desc(), Scan.id.desc()).limit(limit)
        with self.registry.read() as session:
            return list(session.scalars(query))

    # ---------------------------------------------------------------- jobs (daemon journal)

    def enqueue_job(
        self, *, input_path: str, input_sha256: str, owner_id: str, output_path: str
    ) -> Job:
        """Journal a unit of work; the same (input hash, owner, output) returns the existing job."""
        key = (input_sha256, owner_id, output_path)
        try:
            with self.registry.write() as session:
                existing = self._find_job(session, *key)
                if existing is not None:
                    return existing
                now = utcnow()
                job = Job(
                    input_path=input_path,
                    input_sha256=input_sha256,
                    owner_id=owner_id,
                    output_path=output_path,
                    state=JOB_PENDING,
                    attempts=0,
                    created_at=now,
                    updated_at=now,
                )
                session.add(job)
                session.flush()
        except RegistryError as exc:
            if not isinstance(exc.__cause__, IntegrityError):
                raise
            with self.registry.read() as session:
                existing = self._find_job(session, *key)
            if existing is None:
                raise
            return existing
        return job

    @staticmethod
    def _find_job(
        session: Session, input_sha256: str, owner_id: str, output_path: str
    ) -> Job | None:
        return session.scalars(
            select(Job).where(
                Job.input_sha256 == input_sha256,
                Job.owner_id == owner_id,
                Job.output_path == output_path,
            )
        ).first()

    def get_job(self, job_id: int) -> Job:
        """The job, or a RegistryError naming the missing id."""
        with self.registry.read() as session:
            job = session.get(Job, job_id)
        if job is None:
            raise RegistryError(f"no job {job_id}")
        return job

    def claim_next_job(self, worker: str) -> Job | None:
        """Atomically take the oldest pending job for ``worker`` (None when there is none).

        SQLite: the write transaction starts with ``BEGIN IMMEDIATE``, so no two claimers see the
        same pending row. PostgreSQL: ``FOR UPDATE SKIP LOCKED`` lets claimers pass each other.
        """
        query = select(Job).where(Job.state == JOB_PENDING).order_by(Job.id).limit(1)
        if not self.registry.is_sqlite:
            query = query.with_for_update(skip_locked=True)
        with self.registry.write() as session:
            job = session.scalars(query).first()
            if job is None:
                return None
            job.state = JOB_RUNNING
            job.worker = worker
            job.attempts += 1
            job.updated_at = utcnow()
        return job

    def _finish_job(self, job_id: int, state: str, error: str | None) -> Job:
        with self.registry.write() as session:
            job = session.get(Job, job_id)
            if job is None:
                raise RegistryError(f"no job {job_id}")
            job.state = state
            job.error = error
            job.updated_at = utcnow()
        return job

    def mark_job_done(self, job_id: int) -> Job:
        """The job's outputs are written and recorded."""
        return self._finish_job(job_id, JOB_DONE, None)

    def mark_job_failed(self, job_id: int, error: str) -> Job:
        """The job failed with a readable reason (kept for ``recent_failures``)."""
        return self._finish_job(job_id, JOB_FAILED, error)

    def retry_job(self, job_id: int) -> Job:
        """Put a failed job back in the queue."""
        return self._finish_job(job_id, JOB_PENDING, None)

    def reset_running_jobs(self, worker: str | None = None) -> int:
        """On restart: give back the jobs a dead worker (or every worker) held; returns how many."""
        statement = update(Job).where(Job.state == JOB_RUNNING)
        if worker is not None:
            statement = statement.where(Job.worker == worker)
        statement = statement.values(state=JOB_PENDING, worker=None, updated_at=utcnow())
        with self.registry.write() as session:
            result = session.execute(statement.execution_options(synchronize_session=False))
            count = int(getattr(result, "rowcount", 0) or 0)
        if count:
            log.info("reset %d running job(s) of %s", count, worker or "every worker")
        return count

    def job_counts(self) -> dict[str, int]:
        """Number of jobs in each state (every state present, zero included)."""
        counts = dict.fromkeys(JOB_STATES, 0)
        with self.registry.read() as session:
            for state, count in session.execute(
                select(Job.state, func.count()).group_by(Job.state)
            ):
                counts[state] = int(count)
        return counts

    def recent_failures(self, limit: int = 20) -> list[Job]:
        """The most recently failed jobs, newest first."""
        query = (
            select(Job)
            .where(Job.state == JOB_FAILED)
            .order_by(Job.updated_at.desc(), Job.id.desc())
            .limit(limit)
        )
        with self.registry.read() as session:
            return list(session.scalars(query))

    # ---------------------------------------------------------------- backups

    def export_registry(self, path: Path) -> dict[str, int]:
        """Write the whole registry as JSON (keys stay encrypted); returns rows per table."""
        with self.registry.read() as session:
            tables = {
                "owners": [_row(o) for o in session.scalars(select(Owner).order_by(Owner.id))],
                "assets": [_row(a) for a in session.scalars(select(Asset).order_by(Asset.id))],
                "asset_keys": [
                    _row(k) for k in session.scalars(select(AssetKey).order_by(AssetKey.asset_id))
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
            "master_key_id": self.registry.master_key_id,
            "tables": tables,
        }
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # owner-only from byte 0
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(json.dumps(document, indent=1, sort_keys=True))
        tmp.replace(path)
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
        ours = self.registry.master_key_id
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
                    "give the source master key or allow a foreign master key",
                    path=str(path),
                )
        tables = document.get("tables", {})
        added = dict.fromkeys(
            ("owners", "assets", "asset_keys", "issued_copies", "scans", "jobs"), 0
        )
        try:
            with self.registry.write() as session:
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
                    if session.get(AssetKey, row["asset_id"]) is not None:
                        continue
                    key = AssetKey(**_unrow(AssetKey, row))
                    if reseal_from is not None and key.master_key_id == theirs:
                        blob = crypto.decrypt_key_blob(
                            reseal_from, key.nonce, key.ciphertext, key.asset_id
                        )
                        key.nonce, key.ciphertext = crypto.encrypt_key_blob(
                            self.registry.master_key, blob, key.asset_id
                        )
                        key.master_key_id = ours
                    session.add(key)
                    added["asset_keys"] += 1
                session.flush()
                for row in tables.get("issued_copies", []):
                    values = _unrow(IssuedCopy, row)
                    if (
                        self._find_issue(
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
                        self._find_job(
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
            self.registry.invalidate_signatures()
        return added

    # ---------------------------------------------------------------- master key rotation

    def rotate_master_key(
        self, old: bytes, new: bytes | None = None, *, write_key_file: bool = True
    ) -> str:
        """Re-seal every asset key from ``old`` to ``new`` (fresh if None) in one transaction.

        The new key file is written next to the old one first and moved over it only after the
        database commits, so a failure at any step leaves a key that opens every row. Returns the
        new key's id. With the key in ``MESHMARK_MASTER_KEY``, pass ``write_key_file=False`` and
        update the environment yourself.
        """
        new = crypto.generate_master_key() if new is None else bytes(new)
        old_id, new_id = crypto.master_key_id(old), crypto.master_key_id(new)
        if old_id == new_id:
            raise RegistryError("the new master key is the old one")
        if write_key_file and self.registry.master_key_from_env:
            raise RegistryError(
                f"the master key comes from {crypto.MASTER_KEY_ENV}: rotate with "
                "write_key_file=False and update the environment"
            )
        key_path = self.registry.master_key_path
        pending = key_path.with_name(key_path.name + ".new")
        if write_key_file:
            if key_path.exists() and crypto.read_master_key_file(key_path) != old:
                raise RegistryError("the old key is not the one in the key file", str(key_path))
            crypto.write_master_key_file(pending, new)
        try:
            with self.registry.write() as session:
                rows = list(session.scalars(select(AssetKey).order_by(AssetKey.asset_id)))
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
        except BaseException:
            pending.unlink(missing_ok=True)
            raise
        if write_key_file:
            pending.replace(key_path)
        self.registry.set_master_key(new)
        log.info("rotated master key %s -> %s (%d asset keys)", old_id, new_id, len(rows))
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
