"""evaluation scores by Table 1's formula, recomputed from the stored milestone rates

score = exp(mean ln(1 + 100 r)) - 1 (it was the geometric mean of the rates in percent,
each floored at 1/(2E) for E episodes); score_unfloored stays the plain geometric mean.
The formulas are written out here, as they stand at this revision.

Revision ID: 0008
Revises: 0007
"""

import math

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

evaluations = sa.table(
    "evaluations",
    sa.column("id", sa.Integer),
    sa.column("episodes", sa.Integer),
    sa.column("milestones", sa.JSON),
    sa.column("score", sa.Float),
    sa.column("score_unfloored", sa.Float),
)


def _geometric_mean_percent(rates, floor=0.0):
    clipped = [max(r, floor) for r in rates]
    if not clipped or min(clipped) <= 0:
        return 0.0
    return 100.0 * math.exp(sum(math.log(r) for r in clipped) / len(clipped))


def _table1(rates, episodes):
    return math.exp(sum(math.log1p(100.0 * r) for r in rates) / len(rates)) - 1.0 if rates else 0.0


def _floored(rates, episodes):
    return _geometric_mean_percent(rates, 1.0 / (2 * max(episodes, 1)))


def _rescore(formula) -> None:
    connection = op.get_bind()
    rows = connection.execute(sa.select(evaluations.c.id, evaluations.c.episodes, evaluations.c.milestones)).all()
    for row in rows:
        rates = [float(m["rate"]) for m in row.milestones]
        connection.execute(
            evaluations.update()
            .where(evaluations.c.id == row.id)
            .values(score=formula(rates, row.episodes), score_unfloored=_geometric_mean_percent(rates))
        )


def upgrade() -> None:
    _rescore(_table1)


def downgrade() -> None:
    _rescore(_floored)
