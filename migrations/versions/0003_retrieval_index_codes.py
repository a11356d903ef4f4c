"""Descriptor sets carry their retrieval-index vector; the unused status column goes.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.add_column(sa.Column("code", sa.LargeBinary(), nullable=True))
        batch_op.add_column(sa.Column("code_vocab", sa.String(length=16), nullable=True))
        batch_op.drop_column("status")


def downgrade() -> None:
    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("status", sa.String(length=16), nullable=False, server_default="complete")
        )
        batch_op.drop_column("code_vocab")
        batch_op.drop_column("code")
