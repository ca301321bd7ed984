"""Owners: the customers copies are issued to."""

from __future__ import annotations

import logging
from typing import Any

from sqlalchemy import func, select, text
from sqlalchemy.exc import IntegrityError

from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import OWNER_ACTIVE, OWNER_DISABLED, Owner, utcnow
from meshmark.db.owner_ids import check_owner_id

log = logging.getLogger(__name__)


class OwnerRecords:
    """Owner use cases (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

    def add_owner(self, owner_id: str, name: str | None = None, email: str | None = None) -> Owner:
        """Register a customer; its id is kept exactly as given and must follow
        :mod:`meshmark.db.owner_ids` (it names the owner's folders).

        An id that differs from an existing one only in case is refused: on a case-insensitive
        file system (macOS, Windows, most SMB shares an OUTBOX lives on) ``acme/`` and ``ACME/``
        are one folder, and one customer's copy would replace the other's.
        """
        check_owner_id(owner_id)
        try:
            with self.database.write() as session:
                if self.database.dialect == "postgresql":
                    # Additions one at a time, so the case check below sees a twin another
                    # transaction is adding (SQLite's BEGIN IMMEDIATE does this already).
                    session.execute(text(
                        f"LOCK TABLE {Owner.__tablename__} IN SHARE ROW EXCLUSIVE MODE"))
                if session.get(Owner, owner_id) is not None:
                    raise RegistryError(f"owner {owner_id} already exists")
                twin = _case_twin(session, owner_id)
                if twin is not None:
                    raise RegistryError(
                        f"owner id {owner_id} differs from the existing owner {twin} only in case "
                        "(one folder on a case-insensitive file system)"
                    )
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
        with self.database.read() as session:
            owner = session.get(Owner, owner_id)
        if owner is None:
            raise RegistryError(f"no owner {owner_id}")
        return owner

    def list_owners(self, status: str | None = None) -> list[Owner]:
        """All owners by id (optionally only ``active`` or ``disabled`` ones)."""
        query = select(Owner).order_by(Owner.id)
        if status is not None:
            query = query.where(Owner.status == status)
        with self.database.read() as session:
            return list(session.scalars(query))

    def disable_owner(self, owner_id: str) -> Owner:
        """Stop issuing copies to an owner; past copies still scan to them."""
        with self.database.write() as session:
            owner = session.get(Owner, owner_id)
            if owner is None:
                raise RegistryError(f"no owner {owner_id}")
            owner.status = OWNER_DISABLED
        log.info("disabled owner %s", owner_id)
        return owner


def _case_twin(session: Any, owner_id: str) -> str | None:
    """An existing owner id equal to ``owner_id`` but for case, or None."""
    if owner_id.isascii():  # SQL lower() folds ASCII on every backend: let the index narrow it
        ids = session.scalars(select(Owner.id).where(func.lower(Owner.id) == owner_id.lower()))
    else:
        ids = session.scalars(select(Owner.id))
    folded = owner_id.casefold()
    return next((other for other in ids if other.casefold() == folded), None)
