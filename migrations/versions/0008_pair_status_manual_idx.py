"""indexes of the rare pair filters (every status in time order, the pairs with manual boxes) and of
the boxes of a pair with their coordinates

Revision ID: pair_status_and_manual_indexes
Revises: survey_class_sizes_m
Create Date: 2026-12-16 20:30:00.000000

In a survey of 1M pairs the filters that match few pairs (status=reviewed, has_manual, disagree,
iou_below) and the dashboard's reference pairs read every entry of ix_pair_filters to find them.
ix_pair_status makes each status one index range; ix_pair_manual (partial, n_manual > 0) holds only the
pairs with manual boxes. Both carry the filter columns, so a filtered count or page reads no table rows.
ix_box_pair_source_coords replaces ix_box_pair_source (its first columns) and adds what the dashboard reads
of the reference pairs' boxes, so those come from the index instead of a scan of every box.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "pair_status_and_manual_indexes"  # 32 characters at most
down_revision: str | None = "survey_class_sizes_m"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# As in app.models at this revision (a migration must not change when the models do).
STATUS_COLUMNS = [
    "survey_id",
    "status",
    "index",
    "id",
    "n_auto",
    "n_manual",
    "n_agree",
    "min_iou",
    "sonar_classes",
    "confidence",
]
MANUAL_COLUMNS = [
    "survey_id",
    "index",
    "id",
    "status",
    "n_auto",
    "n_manual",
    "n_agree",
    "min_iou",
    "sonar_classes",
    "confidence",
]
MANUAL_WHERE = "n_manual > 0"
BOX_COLUMNS = ["pair_id", "modality", "source", "id", "x0", "y0", "x1", "y1", "label"]


def upgrade() -> None:
    with op.batch_alter_table("pair", schema=None) as batch_op:
        batch_op.create_index("ix_pair_status", STATUS_COLUMNS, unique=False)
        batch_op.create_index(
            "ix_pair_manual",
            MANUAL_COLUMNS,
            unique=False,
            sqlite_where=sa.text(MANUAL_WHERE),
            postgresql_where=sa.text(MANUAL_WHERE),
        )
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.create_index("ix_box_pair_source_coords", BOX_COLUMNS, unique=False)
        batch_op.drop_index("ix_box_pair_source")


def downgrade() -> None:
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.create_index("ix_box_pair_source", ["pair_id", "modality", "source"], unique=False)
        batch_op.drop_index("ix_box_pair_source_coords")
    with op.batch_alter_table("pair", schema=None) as batch_op:
        batch_op.drop_index("ix_pair_manual")
        batch_op.drop_index("ix_pair_status")
