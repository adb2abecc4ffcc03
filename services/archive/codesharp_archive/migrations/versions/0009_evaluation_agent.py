"""the agent an evaluation scored: codesharp, craftax-rewards, task-expert:<benchmark>, react:<model>

Revision ID: 0009
Revises: 0008
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("evaluations") as batch:
        batch.add_column(sa.Column("agent", sa.String(length=200), nullable=False, server_default="codesharp"))
        batch.create_index(batch.f("ix_evaluations_agent"), ["agent"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("evaluations") as batch:
        batch.drop_index(batch.f("ix_evaluations_agent"))
        batch.drop_column("agent")
