"""channel descriptors: side, role, part and axis of every recorded channel

The producers declare them (``ChannelSpec``) and live viewers receive them; storing them lets the results page
colour and group recorded channels the same way the live page does.  Older sessions keep NULL (read as
role "measured", no side).

Revision ID: 0002
Revises: 0001
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: Union[str, None] = "0001"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    with op.batch_alter_table("session_channels", schema=None) as batch_op:
        batch_op.add_column(sa.Column("side", sa.String(length=8), nullable=True))
        batch_op.add_column(sa.Column("role", sa.String(length=16), nullable=True))
        batch_op.add_column(sa.Column("part", sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column("axis", sa.String(length=8), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("session_channels", schema=None) as batch_op:
        batch_op.drop_column("axis")
        batch_op.drop_column("part")
        batch_op.drop_column("role")
        batch_op.drop_column("side")
