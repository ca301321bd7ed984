"""Issued copies (who received which marked copy) and the scans' audit log."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import OWNER_ACTIVE, Asset, IssuedCopy, Owner, Scan, utcnow


class CopyRecords:
    """Issued-copy and audit-log use cases (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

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
            with self.database.write() as session:
                existing = self.find_issue(session, *key)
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
            with self.database.read() as session:  # lost a PostgreSQL race: theirs is ours
                existing = self.find_issue(session, *key)
            if existing is None:
                raise
            return existing
        return issue

    @staticmethod
    def find_issue(
        session: Session, asset_id: str, owner_id: str, output_sha256: str
    ) -> IssuedCopy | None:
        """The copy of this (asset, owner, output hash), inside an open session."""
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
        with self.database.read() as session:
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
        with self.database.read() as session:
            for asset_id, owner_id in session.execute(query):
                owners.setdefault(asset_id, {})[owner_id] = None
        return {asset_id: list(found) for asset_id, found in owners.items()}

    def issues_for_owner(self, owner_id: str) -> list[IssuedCopy]:
        """Every copy delivered to an owner, oldest first."""
        query = select(IssuedCopy).where(IssuedCopy.owner_id == owner_id).order_by(IssuedCopy.id)
        with self.database.read() as session:
            return list(session.scalars(query))

    def find_issue_by_output_hash(self, output_sha256: str) -> IssuedCopy | None:
        """The copy whose delivered file has exactly this hash (an unmodified leak)."""
        query = select(IssuedCopy).where(IssuedCopy.output_sha256 == output_sha256)
        with self.database.read() as session:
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
        with self.database.write() as session:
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
        with self.database.read() as session:
            return list(session.scalars(query))
