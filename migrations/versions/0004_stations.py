"""stations as configured instances (issue 13, item 1)

- ``stations``: one row per configured station (name, kind, driver, location, enabled; the stream, channel and
  actuator bindings, the narrower actuator limits, the driver options, the preset of a simulated station and the
  source id of a real one as the JSON ``config``), with who changed it last;
- ``sessions.station``: the station a session was created on (NULL for sessions recorded before this revision:
  their station was their preset's kind, which is also the name of its default station below).

The simulated stations of before this revision become the default configuration: one ``sim`` station per kind,
named after its kind (``bench``, ``ndt``, ``lokomat``, ``lokomat_vo2``, ``fes_trike``, ``sckafo``), so that a
fresh database runs with nothing configured and the names people used (``POST /stations/bench/rearm``) still work.
The list is written out here, not imported: a migration must not change when the code does.

Revision ID: 0004
Revises: 0003
"""
from datetime import datetime, timezone
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: Union[str, None] = "0003"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

#: the default configuration: (name = kind, location)
DEFAULT_STATIONS = (
    ("bench", "simulated test bench"),
    ("ndt", "simulated NDT rope trainer"),
    ("lokomat", "simulated Lokomat"),
    ("lokomat_vo2", "simulated Lokomat with gas analyser"),
    ("fes_trike", "simulated FES tricycle"),
    ("sckafo", "simulated SCKAFO orthosis"),
)


def upgrade() -> None:
    stations = op.create_table(
        "stations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("kind", sa.String(length=32), nullable=False),
        sa.Column("driver", sa.String(length=32), nullable=False),
        sa.Column("location", sa.String(length=128), nullable=False),
        sa.Column("enabled", sa.Boolean(), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_by", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(["updated_by"], ["users.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("name"),
    )
    with op.batch_alter_table("stations", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_stations_kind"), ["kind"], unique=False)
    # add_column only (SQLite ALTER TABLE ADD COLUMN): a batch copy of ``sessions`` would drop the table its
    # children reference with ON DELETE CASCADE
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("station", sa.String(length=64), nullable=True))
    now = datetime.now(timezone.utc)
    op.bulk_insert(stations, [
        {"name": kind, "kind": kind, "driver": "sim", "location": location, "enabled": True, "config": {},
         "created_at": now, "updated_at": now, "updated_by": None}
        for kind, location in DEFAULT_STATIONS])


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        # in place (SQLite >= 3.35): a batch copy of ``sessions`` would cascade-delete its children
        op.execute(sa.text("ALTER TABLE sessions DROP COLUMN station"))
    else:
        with op.batch_alter_table("sessions", schema=None) as batch_op:
            batch_op.drop_column("station")
    with op.batch_alter_table("stations", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_stations_kind"))
    op.drop_table("stations")
