"""quarantine reason on the proposal or mutation a quarantined version came from

Revision ID: 0006
Revises: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("proposals", sa.Column("quarantine_reason", sa.Text(), nullable=True))
    op.add_column("mutations", sa.Column("quarantine_reason", sa.Text(), nullable=True))


def downgrade() -> None:
    for table in ("proposals", "mutations"):
        with op.batch_alter_table(table) as batch:
            batch.drop_column("quarantine_reason")
