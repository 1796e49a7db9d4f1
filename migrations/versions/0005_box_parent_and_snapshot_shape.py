"""box.parent_box_id (the automatic box a manual one was accepted from), and every box revision in the
one snapshot shape

Revision ID: box_parent_and_snapshot_shape
Revises: 0004
Create Date: 2026-12-16 18:00:00.000000

Accepting an automatic box used to leave its origin only in the revision's JSON: the manual box now
points at it (SET NULL when a retransfer replaces it). Imports of manual boxes used to write their
revisions in a six-key shape without the box's modality, which a restore needs; those entries are
brought to the shape every other revision has.
"""

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision: str = "box_parent_and_snapshot_shape"  # 32 characters at most (alembic_version on PostgreSQL)
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ = sqlmodel  # column types render as sqlmodel.sql.sqltypes.AutoString

_box = sa.table(
    "box",
    sa.column("id", sa.Integer),
    sa.column("modality", sa.String),
    sa.column("parent_box_id", sa.Integer),
)
_revision = sa.table(
    "box_revision",
    sa.column("id", sa.Integer),
    sa.column("box_id", sa.Integer),
    sa.column("pair_id", sa.Integer),
    sa.column("action", sa.String),
    sa.column("at", sa.DateTime),
    sa.column("before", sa.JSON),
    sa.column("after", sa.JSON),
)
# What the old import entries lack, with the value they stand for (the box as it was imported).
_MISSING = {
    "score": None,
    "job_id": None,
    "user": None,
    "version": 1,
    "range_m": None,
    "bearing_deg": None,
    "param_set_id": None,
    "optical_box_id": None,
    "parent_box_id": None,
}


def upgrade() -> None:
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.add_column(sa.Column("parent_box_id", sa.Integer(), nullable=True))
        batch_op.create_foreign_key(
            batch_op.f("fk_box_parent_box_id_box"), "box", ["parent_box_id"], ["id"], ondelete="SET NULL"
        )
    connection = op.get_bind()
    _link_accepted_boxes(connection)
    _complete_old_snapshots(connection)


def _link_accepted_boxes(connection: Any) -> None:
    """An accept revision's `before` is the automatic box: the manual box's parent, if it is still there."""
    links = [
        {"box_id": box_id, "parent_id": before["id"]}
        for box_id, before in connection.execute(
            sa.select(_revision.c.box_id, _revision.c.before).where(_revision.c.action == "accept")
        )
        if box_id is not None and before and before.get("id") is not None
    ]
    parent = sa.select(_box.c.id).where(_box.c.id == sa.bindparam("parent_id")).scalar_subquery()
    if links:
        connection.execute(
            sa.update(_box).where(_box.c.id == sa.bindparam("box_id")).values(parent_box_id=parent), links
        )


def _complete_old_snapshots(connection: Any) -> None:
    """Give the import's entries (actions import and delete, no modality) the full snapshot shape.

    The modality comes from the box itself, else from another revision of the same box; a box that
    is gone and never showed its modality keeps the entry as it is (the history then offers no restore).
    """
    rows = connection.execute(
        sa.select(
            _revision.c.id,
            _revision.c.box_id,
            _revision.c.pair_id,
            _revision.c.at,
            _revision.c.before,
            _revision.c.after,
        ).where(_revision.c.action.in_(["import", "delete"]), _revision.c.box_id.is_not(None))
    ).all()
    for row in rows:
        old = [
            side
            for side in ("before", "after")
            if getattr(row, side) is not None and "modality" not in getattr(row, side)
        ]
        modality = _modality(connection, row.box_id) if old else None
        if modality is None:
            continue
        at = row.at.isoformat() if row.at is not None else None
        values = {
            side: _MISSING
            | {"created_at": at, "updated_at": at}
            | getattr(row, side)
            | {"id": row.box_id, "pair_id": row.pair_id, "modality": modality}
            for side in old
        }
        connection.execute(sa.update(_revision).where(_revision.c.id == row.id).values(**values))


def _modality(connection: Any, box_id: int) -> str | None:
    """The box's modality: from its row, else from any revision of it that records one."""
    found = connection.execute(sa.select(_box.c.modality).where(_box.c.id == box_id)).scalar()
    if found is not None:
        return str(found)
    for before, after in connection.execute(
        sa.select(_revision.c.before, _revision.c.after).where(_revision.c.box_id == box_id)
    ):
        for state in (before, after):
            if state and state.get("modality"):
                return str(state["modality"])
    return None


def downgrade() -> None:
    # The completed snapshots stay: they hold every key the old ones had.
    with op.batch_alter_table("box", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("fk_box_parent_box_id_box"), type_="foreignkey")
        batch_op.drop_column("parent_box_id")
