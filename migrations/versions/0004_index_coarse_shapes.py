"""Descriptor sets carry the coarse silhouette shape the retrieval index ranks by.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.add_column(sa.Column("shape_bits", sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.drop_column("shape_bits")
