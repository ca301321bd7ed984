"""descriptor_index: the partial-match shortlist's index over every asset's descriptor sets,
persisted as one blob sealed under the master key (a cache the references rebuild); and an index
on asset_references (created_at, asset_id), so the shortlist's stamp and listing read no blobs.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "descriptor_index",
        sa.Column("name", sa.String(32), nullable=False),
        sa.Column("nonce", sa.LargeBinary(), nullable=False),
        sa.Column("ciphertext", sa.LargeBinary(), nullable=False),
        sa.Column("master_key_id", sa.String(32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("name", name="pk_descriptor_index"),
    )
    op.create_index("ix_asset_references_created_at", "asset_references",
                    ["created_at", "asset_id"])


def downgrade() -> None:
    op.drop_index("ix_asset_references_created_at", "asset_references")
    op.drop_table("descriptor_index")
