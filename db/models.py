"""SQLAlchemy 2 models of the registry: owners, assets, asset keys, issued copies, scans, jobs.

The schema itself is created by the Alembic migrations in :mod:`meshmark.db.migrations`; these
classes must describe exactly what the migrations create (``test_models_match_migrations`` checks).
Reprs never show key material or ciphertext.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import (
    JSON,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

OWNER_ACTIVE = "active"
OWNER_DISABLED = "disabled"
OWNER_STATUSES = (OWNER_ACTIVE, OWNER_DISABLED)

JOB_PENDING = "pending"
JOB_RUNNING = "running"
JOB_DONE = "done"
JOB_FAILED = "failed"
JOB_STATES = (JOB_PENDING, JOB_RUNNING, JOB_DONE, JOB_FAILED)

# Stable constraint names, so migrations can refer to them on every backend.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """Timezone-aware now, the only clock the registry uses."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored in UTC and always read back timezone-aware (SQLite drops the zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


_PATH_MARK = "\ufffe"  # a Unicode noncharacter: starts only the escaped form of a path


class LosslessPath(TypeDecorator[str]):
    """A file path as text, losslessly: a name that is not UTF-8 (held by Python as
    surrogateescape) is stored as ``U+FFFE`` + its bytes with ``\\`` and ``\\xNN`` escapes,
    and read back as the same str. Every other path is stored as it is."""

    impl = Text
    cache_ok = True

    def process_bind_param(self, value: str | None, dialect: Dialect) -> str | None:
        if value is None:
            return None
        value = str(value)
        try:
            value.encode("utf-8")
            if not value.startswith(_PATH_MARK):
                return value
        except UnicodeEncodeError:
            pass
        raw = value.encode("utf-8", "surrogateescape").replace(b"\\", b"\\\\")
        return _PATH_MARK + raw.decode("utf-8", "backslashreplace")

    def process_result_value(self, value: str | None, dialect: Dialect) -> str | None:
        if value is None or not value.startswith(_PATH_MARK):
            return value
        out = bytearray()
        text, i = value[len(_PATH_MARK):], 0
        while i < len(text):
            if text.startswith("\\\\", i):
                out += b"\\"
                i += 2
            elif text.startswith("\\x", i):
                out.append(int(text[i + 2 : i + 4], 16))
                i += 4
            else:
                out += text[i].encode("utf-8")
                i += 1
        return bytes(out).decode("utf-8", "surrogateescape")


class Base(DeclarativeBase):
    """Declarative base sharing one metadata with stable constraint names."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value is not None else None


class Owner(Base):
    """A customer; ``id`` is the customer's own identifier, as given."""

    __tablename__ = "owners"
    __table_args__ = (CheckConstraint("status IN ('active', 'disabled')", name="status"),)

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    name: Mapped[str | None] = mapped_column(String(500))
    email: Mapped[str | None] = mapped_column(String(500))
    status: Mapped[str] = mapped_column(String(16), default=OWNER_ACTIVE)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    def to_dict(self) -> dict[str, Any]:
        """The record as the CLI prints it with ``--json``."""
        return {
            "id": self.id,
            "name": self.name,
            "email": self.email,
            "status": self.status,
            "created_at": _iso(self.created_at),
        }

    def __repr__(self) -> str:
        return f"Owner(id={self.id!r}, status={self.status!r})"


class Asset(Base):
    """A registered source model; one row per (source file, embedding profile)."""

    __tablename__ = "assets"
    __table_args__ = (UniqueConstraint("source_sha256", "profile"),)

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    source_sha256: Mapped[str] = mapped_column(String(64), index=True)
    name: Mapped[str | None] = mapped_column(String(500))
    n_vertices: Mapped[int] = mapped_column(Integer)
    n_faces: Mapped[int] = mapped_column(Integer)
    # float32 bytes of the invariant shape signature: the scan's shortlist key.
    signature: Mapped[bytes] = mapped_column(LargeBinary)
    profile: Mapped[str] = mapped_column(String(64))
    n_bits: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    # Where the source file was read from at registration (``meshmark assets reindex`` re-reads
    # it if it still has ``source_sha256``); None for assets registered before it was recorded.
    source_path: Mapped[str | None] = mapped_column(LosslessPath())

    @property
    def signature_array(self) -> np.ndarray:
        """The signature as a ``(d,) float32`` array."""
        return np.frombuffer(self.signature, dtype=np.float32).copy()

    def to_dict(self) -> dict[str, Any]:
        """The record as the CLI prints it (the signature as its length only)."""
        return {
            "id": self.id,
            "source_sha256": self.source_sha256,
            "name": self.name,
            "n_vertices": self.n_vertices,
            "n_faces": self.n_faces,
            "signature_dim": len(self.signature) // 4,
            "profile": self.profile,
            "n_bits": self.n_bits,
            "created_at": _iso(self.created_at),
            "source_path": self.source_path,
        }

    def __repr__(self) -> str:
        return f"Asset(id={self.id!r}, name={self.name!r}, profile={self.profile!r})"


class AssetKeyRow(Base):
    """The per-asset secret, AES-GCM encrypted under the master key (never stored in clear).

    A row of ``asset_keys``; the key itself, once opened, is :class:`meshmark.core.keys.AssetKey`.
    """

    __tablename__ = "asset_keys"

    asset_id: Mapped[str] = mapped_column(
        String(64), ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True
    )
    nonce: Mapped[bytes] = mapped_column(LargeBinary)
    ciphertext: Mapped[bytes] = mapped_column(LargeBinary)
    # Fingerprint of the master key that encrypted this row, never the key itself.
    master_key_id: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    def __repr__(self) -> str:
        return f"AssetKeyRow(asset_id={self.asset_id!r}, master_key_id={self.master_key_id!r})"


class AssetReferenceRow(Base):
    """An asset's registration reference (surface samples, keypoints and their descriptors,
    computed from the original), AES-GCM sealed under the master key like the key: geometry
    of the original is never stored in clear. ``index_*`` seals the compact descriptor set
    the partial-match shortlist is built from (so a scan need not open every reference)."""

    __tablename__ = "asset_references"
    # (stored at, asset): covers the shortlist's stamp and listing, which would otherwise read
    # every row's blobs (SQLite keeps created_at after them, in their overflow pages)
    __table_args__ = (Index("ix_asset_references_created_at", "created_at", "asset_id"),)

    asset_id: Mapped[str] = mapped_column(
        String(64), ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True
    )
    nonce: Mapped[bytes] = mapped_column(LargeBinary)
    ciphertext: Mapped[bytes] = mapped_column(LargeBinary)
    index_nonce: Mapped[bytes] = mapped_column(LargeBinary)
    index_ciphertext: Mapped[bytes] = mapped_column(LargeBinary)
    master_key_id: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    def __repr__(self) -> str:
        return (f"AssetReferenceRow(asset_id={self.asset_id!r}, "
                f"master_key_id={self.master_key_id!r})")


class DescriptorIndexRow(Base):
    """The partial-match shortlist's index over every asset's descriptor sets, as one blob
    AES-GCM sealed under the master key (it is derived from the sealed sets, so it is never
    stored in clear); a cache that the references can always rebuild
    (:mod:`meshmark.pipeline.shortlist`)."""

    __tablename__ = "descriptor_index"

    name: Mapped[str] = mapped_column(String(32), primary_key=True)
    nonce: Mapped[bytes] = mapped_column(LargeBinary)
    ciphertext: Mapped[bytes] = mapped_column(LargeBinary)
    master_key_id: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    def __repr__(self) -> str:
        return f"DescriptorIndexRow(name={self.name!r}, master_key_id={self.master_key_id!r})"


class IssuedCopy(Base):
    """One marked copy delivered to one owner."""

    __tablename__ = "issued_copies"
    __table_args__ = (
        UniqueConstraint("asset_id", "owner_id", "output_sha256"),
        Index("ix_issued_copies_output_sha256", "output_sha256"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    asset_id: Mapped[str] = mapped_column(String(64), ForeignKey("assets.id"), index=True)
    owner_id: Mapped[str] = mapped_column(String(200), ForeignKey("owners.id"), index=True)
    payload_hex: Mapped[str] = mapped_column(Text)
    output_sha256: Mapped[str] = mapped_column(String(64))
    output_path: Mapped[str | None] = mapped_column(LosslessPath())
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    issued_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    def to_dict(self) -> dict[str, Any]:
        """The record as the CLI prints it."""
        return {
            "id": self.id,
            "asset_id": self.asset_id,
            "owner_id": self.owner_id,
            "payload_hex": self.payload_hex,
            "output_sha256": self.output_sha256,
            "output_path": self.output_path,
            "params": self.params,
            "issued_at": _iso(self.issued_at),
        }

    def __repr__(self) -> str:
        return f"IssuedCopy(id={self.id!r}, asset_id={self.asset_id!r}, owner_id={self.owner_id!r})"


class Scan(Base):
    """Audit log: one row per scanned file."""

    __tablename__ = "scans"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    file_sha256: Mapped[str] = mapped_column(String(64), index=True)
    file_name: Mapped[str | None] = mapped_column(LosslessPath())
    verdict: Mapped[str] = mapped_column(String(32))
    best_asset_id: Mapped[str | None] = mapped_column(String(64))
    best_owner_id: Mapped[str | None] = mapped_column(String(200))
    false_alarm_probability: Mapped[float | None] = mapped_column(Float)
    result: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    scanned_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)

    def to_dict(self) -> dict[str, Any]:
        """The record as ``meshmark audit --json`` prints it."""
        return {
            "id": self.id,
            "file_sha256": self.file_sha256,
            "file_name": self.file_name,
            "verdict": self.verdict,
            "best_asset_id": self.best_asset_id,
            "best_owner_id": self.best_owner_id,
            "false_alarm_probability": self.false_alarm_probability,
            "result": self.result,
            "scanned_at": _iso(self.scanned_at),
        }

    def __repr__(self) -> str:
        return f"Scan(id={self.id!r}, file_name={self.file_name!r}, verdict={self.verdict!r})"


class Job(Base):
    """Journal of the drop-folder daemon and batch runs: one row per (input, owner, output)."""

    __tablename__ = "jobs"
    __table_args__ = (
        UniqueConstraint("input_sha256", "owner_id", "output_path"),
        CheckConstraint("state IN ('pending', 'running', 'done', 'failed')", name="state"),
        Index("ix_jobs_state_id", "state", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    input_path: Mapped[str] = mapped_column(LosslessPath())
    input_sha256: Mapped[str] = mapped_column(String(64))
    owner_id: Mapped[str] = mapped_column(String(200))
    output_path: Mapped[str] = mapped_column(LosslessPath())
    state: Mapped[str] = mapped_column(String(16), default=JOB_PENDING)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text)
    worker: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)

    def to_dict(self) -> dict[str, Any]:
        """The record as logs and the CLI print it."""
        return {
            "id": self.id,
            "input_path": self.input_path,
            "input_sha256": self.input_sha256,
            "owner_id": self.owner_id,
            "output_path": self.output_path,
            "state": self.state,
            "attempts": self.attempts,
            "error": self.error,
            "worker": self.worker,
            "created_at": _iso(self.created_at),
            "updated_at": _iso(self.updated_at),
        }

    def __repr__(self) -> str:
        return f"Job(id={self.id!r}, state={self.state!r}, owner_id={self.owner_id!r})"


class RegistrySetting(Base):
    """A named value of the registry itself, e.g. ``master_key_check`` (never a secret: the
    check value is an HMAC under the master key, which does not reveal the key)."""

    __tablename__ = "registry_settings"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)

    def __repr__(self) -> str:
        return f"RegistrySetting(name={self.name!r})"
