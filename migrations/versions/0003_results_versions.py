"""results versions, the start document and the simulator's truth of every session (issue 12, items 3 and 6)

- ``sessions.start_doc``: the start document as the run emitted it (``RunStart.stored()``: the planned phases,
  control rate, parameters, patient record at the start, station, seed), so that the phases that ran are read from
  the recording and a stored session can be re-analysed from what it recorded;
- ``sessions.sim_truth``: what a simulated station exposed about itself at the end (``RunStop.sim_truth``);
- ``session_result_versions``: every results version (1: what the run gave; each re-analysis adds one and keeps
  the old ones); ``session_results`` stays the current results (its new ``version`` says which), so that
  existing readers keep working.  Every result stored before this revision becomes its session's version 1.

Sessions recorded before this revision keep ``start_doc`` NULL: they cannot be re-analysed (the API says so).

Revision ID: 0003
Revises: 0002
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: Union[str, None] = "0002"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

#: the reason of the version 1 rows made from the results stored before this revision
BACKFILL_REASON = "results recorded before revision 0003"


def upgrade() -> None:
    # add_column only: SQLite's ALTER TABLE ADD COLUMN, no table copy (a copy of ``sessions`` would drop the
    # table its children reference with ON DELETE CASCADE)
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("start_doc", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("sim_truth", sa.JSON(), nullable=True))
    with op.batch_alter_table("session_results", schema=None) as batch_op:
        batch_op.add_column(sa.Column("version", sa.Integer(), server_default="1", nullable=False))
    op.create_table(
        "session_result_versions",
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.Integer(), nullable=True),
        sa.Column("analysis_version", sa.Integer(), nullable=True),
        sa.Column("record_format", sa.Integer(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("data", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(["created_by"], ["users.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("session_id", "version"),
    )
    op.execute(
        sa.text("INSERT INTO session_result_versions (session_id, version, created_at, reason, data) "
                "SELECT session_id, 1, created_at, :reason, data FROM session_results")
        .bindparams(reason=BACKFILL_REASON)
    )


def downgrade() -> None:
    # the current results stay in session_results; the older versions go with their table
    op.drop_table("session_result_versions")
    with op.batch_alter_table("session_results", schema=None) as batch_op:
        batch_op.drop_column("version")
    if op.get_bind().dialect.name == "sqlite":
        # SQLite >= 3.35 drops a column in place; a batch copy of ``sessions`` would DROP the table, and with
        # foreign keys on that deletes every child row (events, channels, samples, results) by cascade
        op.execute(sa.text("ALTER TABLE sessions DROP COLUMN sim_truth"))
        op.execute(sa.text("ALTER TABLE sessions DROP COLUMN start_doc"))
    else:
        with op.batch_alter_table("sessions", schema=None) as batch_op:
            batch_op.drop_column("sim_truth")
            batch_op.drop_column("start_doc")
