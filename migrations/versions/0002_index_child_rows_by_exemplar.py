"""Index joints, part masks and descriptor sets by exemplar: every exemplar read looks them up.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_descriptor_sets_exemplar_id"), ["exemplar_id"], unique=False
        )

    with op.batch_alter_table("joints", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_joints_exemplar_id"), ["exemplar_id"], unique=False)

    with op.batch_alter_table("part_masks", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_part_masks_exemplar_id"), ["exemplar_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("part_masks", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_part_masks_exemplar_id"))

    with op.batch_alter_table("joints", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_joints_exemplar_id"))

    with op.batch_alter_table("descriptor_sets", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_descriptor_sets_exemplar_id"))
