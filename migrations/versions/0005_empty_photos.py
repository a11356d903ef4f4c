"""Empty photos: images with nobody in them, which the person detector learns from.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "empty_photos",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("image_id", sa.Integer(), nullable=False),
        sa.Column("sequence", sa.String(length=255), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["image_id"], ["images.id"], name=op.f("fk_empty_photos_image_id_images")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_empty_photos")),
        sa.UniqueConstraint("image_id", name=op.f("uq_empty_photos_image_id")),
    )


def downgrade() -> None:
    # Images only empty photos used would stay referenced by nothing the old schema knows;
    # their rows go with the table, and `gbdb check --repair` quarantines their files.
    conn = op.get_bind()
    only_empty = [
        row[0]
        for row in conn.execute(
            sa.text(
                "SELECT image_id FROM empty_photos "
                "WHERE image_id NOT IN (SELECT image_id FROM exemplars)"
            )
        )
    ]
    op.drop_table("empty_photos")
    images = sa.table("images", sa.column("id", sa.Integer))
    for start in range(0, len(only_empty), 500):
        op.execute(images.delete().where(images.c.id.in_(only_empty[start : start + 500])))
