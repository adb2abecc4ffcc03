"""initial schema

Revision ID: 0001
Revises:
Create Date: 2026-12-14 04:07:39.134792
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "archive_meta",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("revision", sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_archive_meta")),
    )
    op.create_table(
        "checkpoints",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("step", sa.BigInteger(), nullable=False),
        sa.Column("location", sa.Text(), nullable=False),
        sa.Column("metadata", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_checkpoints")),
        sa.UniqueConstraint("step", "location", name="uq_checkpoints_step_location"),
    )
    with op.batch_alter_table("checkpoints", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_checkpoints_step"), ["step"], unique=False)

    op.create_table(
        "fm_calls",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("client_key", sa.String(length=200), nullable=True),
        sa.Column("role", sa.String(length=40), nullable=False),
        sa.Column("model", sa.String(length=200), nullable=False),
        sa.Column("prompt_hash", sa.String(length=128), nullable=False),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("response", sa.Text(), nullable=True),
        sa.Column("reasoning", sa.Text(), nullable=True),
        sa.Column("tokens_in", sa.BigInteger(), nullable=False),
        sa.Column("tokens_out", sa.BigInteger(), nullable=False),
        sa.Column("latency_s", sa.Float(), nullable=False),
        sa.Column("cache_hit", sa.Boolean(), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("iteration", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_fm_calls")),
        sa.UniqueConstraint("client_key", name=op.f("uq_fm_calls_client_key")),
    )
    with op.batch_alter_table("fm_calls", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_fm_calls_prompt_hash"), ["prompt_hash"], unique=False)
        batch_op.create_index(batch_op.f("ix_fm_calls_role"), ["role"], unique=False)

    op.create_table(
        "iterations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("phase", sa.String(length=20), nullable=False),
        sa.Column("status", sa.String(length=20), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_iterations")),
        sa.UniqueConstraint("number", name=op.f("uq_iterations_number")),
    )
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("client_key", sa.String(length=200), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("status", sa.String(length=20), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_runs")),
        sa.UniqueConstraint("client_key", name=op.f("uq_runs_client_key")),
    )
    op.create_table(
        "skills",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=80), nullable=False),
        sa.Column("category", sa.String(length=80), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("iteration", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_skills")),
        sa.UniqueConstraint("index", name=op.f("uq_skills_index")),
        sa.UniqueConstraint("name", name=op.f("uq_skills_name")),
    )
    with op.batch_alter_table("skills", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_skills_category"), ["category"], unique=False)
        batch_op.create_index(batch_op.f("ix_skills_iteration"), ["iteration"], unique=False)

    op.create_table(
        "proposals",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("client_key", sa.String(length=200), nullable=True),
        sa.Column("iteration", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("category", sa.String(length=80), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("status", sa.String(length=30), nullable=False),
        sa.Column("payload", sa.JSON(), nullable=False),
        sa.Column("code", sa.Text(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("learnability_rate", sa.Float(), nullable=True),
        sa.Column("skill_id", sa.Integer(), nullable=True),
        sa.Column("history", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["skill_id"], ["skills.id"], name=op.f("fk_proposals_skill_id_skills")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_proposals")),
        sa.UniqueConstraint("client_key", name=op.f("uq_proposals_client_key")),
    )
    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_proposals_iteration"), ["iteration"], unique=False)
        batch_op.create_index(batch_op.f("ix_proposals_status"), ["status"], unique=False)

    op.create_table(
        "skill_embeddings",
        sa.Column("skill_id", sa.Integer(), nullable=False),
        sa.Column("model", sa.String(length=200), nullable=False),
        sa.Column("dim", sa.Integer(), nullable=False),
        sa.Column("vector", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["skill_id"], ["skills.id"], name=op.f("fk_skill_embeddings_skill_id_skills"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("skill_id", name=op.f("pk_skill_embeddings")),
    )
    op.create_table(
        "skill_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("skill_id", sa.Integer(), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("code", sa.Text(), nullable=False),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column("success_condition", sa.Text(), nullable=False),
        sa.Column("assigned_reward", sa.Float(), nullable=False),
        sa.Column("pseudo_code", sa.Text(), nullable=False),
        sa.Column("parent_version_id", sa.Integer(), nullable=True),
        sa.Column("origin", sa.String(length=20), nullable=False),
        sa.Column("mutation_heuristic", sa.String(length=40), nullable=True),
        sa.Column("proposal_id", sa.Integer(), nullable=True),
        sa.Column("mutation_id", sa.Integer(), nullable=True),
        sa.Column("is_elite", sa.Boolean(), nullable=False),
        sa.Column("success_rate", sa.Float(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["parent_version_id"],
            ["skill_versions.id"],
            name=op.f("fk_skill_versions_parent_version_id_skill_versions"),
        ),
        sa.ForeignKeyConstraint(
            ["proposal_id"], ["proposals.id"], name=op.f("fk_skill_versions_proposal_id_proposals")
        ),
        sa.ForeignKeyConstraint(
            ["skill_id"], ["skills.id"], name=op.f("fk_skill_versions_skill_id_skills"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_skill_versions")),
        sa.UniqueConstraint("skill_id", "content_hash", name="uq_skill_versions_skill_hash"),
        sa.UniqueConstraint("skill_id", "number", name="uq_skill_versions_skill_number"),
    )
    with op.batch_alter_table("skill_versions", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_skill_versions_content_hash"), ["content_hash"], unique=False)
        batch_op.create_index(
            "uq_skill_versions_one_elite",
            ["skill_id"],
            unique=True,
            sqlite_where=sa.text("is_elite"),
            postgresql_where=sa.text("is_elite"),
        )

    op.create_table(
        "mutations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("client_key", sa.String(length=200), nullable=True),
        sa.Column("iteration", sa.Integer(), nullable=False),
        sa.Column("skill_id", sa.Integer(), nullable=False),
        sa.Column("parent_version_id", sa.Integer(), nullable=False),
        sa.Column("heuristic", sa.String(length=40), nullable=False),
        sa.Column("payload", sa.JSON(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=True),
        sa.Column("rate_before", sa.Float(), nullable=True),
        sa.Column("rate_after", sa.Float(), nullable=True),
        sa.Column("accepted", sa.Boolean(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["parent_version_id"], ["skill_versions.id"], name=op.f("fk_mutations_parent_version_id_skill_versions")
        ),
        sa.ForeignKeyConstraint(["skill_id"], ["skills.id"], name=op.f("fk_mutations_skill_id_skills")),
        sa.ForeignKeyConstraint(
            ["version_id"], ["skill_versions.id"], name=op.f("fk_mutations_version_id_skill_versions")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_mutations")),
        sa.UniqueConstraint("client_key", name=op.f("uq_mutations_client_key")),
    )
    with op.batch_alter_table("mutations", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_mutations_iteration"), ["iteration"], unique=False)
        batch_op.create_index(batch_op.f("ix_mutations_skill_id"), ["skill_id"], unique=False)

    # skill_versions and mutations reference each other: add this key once both exist.
    with op.batch_alter_table("skill_versions", schema=None) as batch_op:
        batch_op.create_foreign_key(
            op.f("fk_skill_versions_mutation_id_mutations"), "mutations", ["mutation_id"], ["id"]
        )

    op.create_table(
        "success_rates",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("skill_id", sa.Integer(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("value", sa.Float(), nullable=False),
        sa.Column("episodes", sa.BigInteger(), nullable=False),
        sa.Column("env_step", sa.BigInteger(), nullable=False),
        sa.Column("recorded_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["skill_id"], ["skills.id"], name=op.f("fk_success_rates_skill_id_skills"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["skill_versions.id"],
            name=op.f("fk_success_rates_version_id_skill_versions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_success_rates")),
    )
    with op.batch_alter_table("success_rates", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_success_rates_skill_id"), ["skill_id"], unique=False)

    op.create_table(
        "version_conditions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("condition", sa.Text(), nullable=False),
        sa.Column("prerequisite_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["prerequisite_id"], ["skills.id"], name=op.f("fk_version_conditions_prerequisite_id_skills")
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["skill_versions.id"],
            name=op.f("fk_version_conditions_version_id_skill_versions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_version_conditions")),
        sa.UniqueConstraint("version_id", "position", name="uq_version_conditions_position"),
    )
    with op.batch_alter_table("version_conditions", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_version_conditions_prerequisite_id"), ["prerequisite_id"], unique=False)
    op.bulk_insert(sa.table("archive_meta", sa.column("id"), sa.column("revision")), [{"id": 1, "revision": 0}])


def downgrade() -> None:
    with op.batch_alter_table("skill_versions", schema=None) as batch_op:
        batch_op.drop_constraint(op.f("fk_skill_versions_mutation_id_mutations"), type_="foreignkey")
    with op.batch_alter_table("version_conditions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_version_conditions_prerequisite_id"))

    op.drop_table("version_conditions")
    with op.batch_alter_table("success_rates", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_success_rates_skill_id"))

    op.drop_table("success_rates")
    with op.batch_alter_table("mutations", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_mutations_skill_id"))
        batch_op.drop_index(batch_op.f("ix_mutations_iteration"))

    op.drop_table("mutations")
    with op.batch_alter_table("skill_versions", schema=None) as batch_op:
        batch_op.drop_index(
            "uq_skill_versions_one_elite", sqlite_where=sa.text("is_elite"), postgresql_where=sa.text("is_elite")
        )
        batch_op.drop_index(batch_op.f("ix_skill_versions_content_hash"))

    op.drop_table("skill_versions")
    op.drop_table("skill_embeddings")
    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_proposals_status"))
        batch_op.drop_index(batch_op.f("ix_proposals_iteration"))

    op.drop_table("proposals")
    with op.batch_alter_table("skills", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_skills_iteration"))
        batch_op.drop_index(batch_op.f("ix_skills_category"))

    op.drop_table("skills")
    op.drop_table("runs")
    op.drop_table("iterations")
    with op.batch_alter_table("fm_calls", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_fm_calls_role"))
        batch_op.drop_index(batch_op.f("ix_fm_calls_prompt_hash"))

    op.drop_table("fm_calls")
    with op.batch_alter_table("checkpoints", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_checkpoints_step"))

    op.drop_table("checkpoints")
    op.drop_table("archive_meta")
