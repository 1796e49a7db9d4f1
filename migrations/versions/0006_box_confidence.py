"""transfer confidence per automatic box and per pair, and the index of the confidence order

Revision ID: box_confidence_and_pair_order
Revises: box_parent_and_snapshot_shape
Create Date: 2026-12-16 18:10:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision: str = "box_confidence_and_pair_order"
down_revision: str | None = "box_parent_and_snapshot_shape"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ = sqlmodel  # column types render as sqlmodel.sql.sqltypes.AutoString


def upgrade() -> None:
    # Boxes written before this revision have no confidence: NULL until the survey is auto-labelled again.
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.add_column(sa.Column("confidence", sa.Float(), nullable=True))
    with op.batch_alter_table("pair", schema=None) as batch_op:
        batch_op.add_column(sa.Column("confidence", sa.Float(), nullable=True))
        batch_op.create_index(
            "ix_pair_confidence",
            [
                "survey_id",
                "confidence",
                "id",
                "index",
                "status",
                "n_auto",
                "n_manual",
                "n_agree",
                "min_iou",
                "sonar_classes",
            ],
            unique=False,
        )


def downgrade() -> None:
    with op.batch_alter_table("pair", schema=None) as batch_op:
        batch_op.drop_index("ix_pair_confidence")
        batch_op.drop_column("confidence")
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.drop_column("confidence")
