"""survey.class_sizes_m: survey.json's class sizes (metres per class), kept for the server's transfer

Revision ID: survey_class_sizes_m
Revises: box_confidence_and_pair_order
Create Date: 2026-12-16 19:00:00.000000

The range prior of the `default` preset reads each class's size; the CLI took it from survey.json
but the server dropped it at import. Surveys imported before this revision have none (NULL): their
transfer runs without a prior, as before.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "survey_class_sizes_m"
down_revision: str | None = "box_confidence_and_pair_order"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("survey", schema=None) as batch_op:
        batch_op.add_column(sa.Column("class_sizes_m", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("survey", schema=None) as batch_op:
        batch_op.drop_column("class_sizes_m")
