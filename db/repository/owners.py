"""Owners: the customers copies are issued to."""

from __future__ import annotations

import logging

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from meshmark.db.database import Database
from meshmark.db.errors import RegistryError
from meshmark.db.models import OWNER_ACTIVE, OWNER_DISABLED, Owner, utcnow

log = logging.getLogger(__name__)


class OwnerRecords:
    """Owner use cases (part of :class:`~meshmark.db.repository.Repository`)."""

    database: Database

    def add_owner(self, owner_id: str, name: str | None = None, email: str | None = None) -> Owner:
        """Register a customer; its id is kept exactly as given."""
        if not owner_id or owner_id != owner_id.strip() or "/" in owner_id:
            raise RegistryError(f"invalid owner id {owner_id!r}: empty, padded or with '/'")
        try:
            with self.database.write() as session:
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
