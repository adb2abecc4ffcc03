"""The archive's data model (SQLAlchemy 2.x ORM).

One database holds one archive: the skill DAG with every version of every skill, the
success-rate history, every proposal and mutation with its outcome, the iterations, the
FM calls, the learner checkpoints and the runs that wrote them. The schema is created and
evolved by the Alembic migrations in ``migrations/``, never by ``create_all``.
"""

import sys
from array import array
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class UTCDateTime(TypeDecorator):
    """A moment in UTC. SQLite keeps no zone: values are written in UTC and read back
    naive, so they are given the UTC zone again as they are read."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_result_value(self, value: datetime | None, dialect) -> datetime | None:
        """The stored moment, given the UTC zone when the database kept none (SQLite)."""
        if value is None or value.tzinfo is not None:
            return value
        return value.replace(tzinfo=UTC)


TZ = UTCDateTime()


class ArchiveMeta(Base):
    """A single row whose revision increases with every committed write."""

    __tablename__ = "archive_meta"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    revision: Mapped[int] = mapped_column(BigInteger, default=0)


class SeenNonce(Base):
    """The nonce of a signed write, kept while its timestamp is inside the signature window,
    so the same request sent again is refused (also by another server process)."""

    __tablename__ = "request_nonces"

    nonce: Mapped[str] = mapped_column(String(32), primary_key=True)
    signed_at: Mapped[int] = mapped_column(BigInteger, index=True)


class Run(Base):
    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str] = mapped_column(String(200), unique=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    config: Mapped[dict[str, Any]] = mapped_column(default=dict)
    status: Mapped[str] = mapped_column(String(20), default="running")
    started_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(TZ, default=utcnow, onupdate=utcnow)


class Skill(Base):
    __tablename__ = "skills"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    index: Mapped[int] = mapped_column(Integer, unique=True)
    name: Mapped[str] = mapped_column(String(80), unique=True)
    category: Mapped[str] = mapped_column(String(80), index=True)
    description: Mapped[str] = mapped_column(Text, default="")
    iteration: Mapped[int] = mapped_column(Integer, default=0, index=True)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)

    versions: Mapped[list["SkillVersion"]] = relationship(
        back_populates="skill", order_by="SkillVersion.number", cascade="all, delete-orphan"
    )
    # Read-only: the version whose ``is_elite`` is set (written through ``versions``).
    elite: Mapped["SkillVersion"] = relationship(
        primaryjoin="and_(Skill.id == SkillVersion.skill_id, SkillVersion.is_elite)", viewonly=True, uselist=False
    )


class SkillVersion(Base):
    __tablename__ = "skill_versions"
    __table_args__ = (
        UniqueConstraint("skill_id", "number", name="uq_skill_versions_skill_number"),
        UniqueConstraint("skill_id", "content_hash", name="uq_skill_versions_skill_hash"),
        # At most one elite version per skill.
        Index(
            "uq_skill_versions_one_elite",
            "skill_id",
            unique=True,
            sqlite_where=text("is_elite"),
            postgresql_where=text("is_elite"),
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    skill_id: Mapped[int] = mapped_column(ForeignKey("skills.id", ondelete="CASCADE"))
    number: Mapped[int] = mapped_column(Integer)
    code: Mapped[str] = mapped_column(Text)
    content_hash: Mapped[str] = mapped_column(String(64), index=True)
    certificate: Mapped[str] = mapped_column(String(128), default="", server_default="")
    artifact: Mapped[str] = mapped_column(Text, default="", server_default="", deferred=True)
    quarantine_reason: Mapped[str | None] = mapped_column(Text)
    success_condition: Mapped[str] = mapped_column(Text)
    assigned_reward: Mapped[float] = mapped_column(Float, default=1.0)
    pseudo_code: Mapped[str] = mapped_column(Text, default="")
    parent_version_id: Mapped[int | None] = mapped_column(ForeignKey("skill_versions.id"))
    origin: Mapped[str] = mapped_column(String(20))
    mutation_heuristic: Mapped[str | None] = mapped_column(String(40))
    proposal_id: Mapped[int | None] = mapped_column(ForeignKey("proposals.id"))
    mutation_id: Mapped[int | None] = mapped_column(ForeignKey("mutations.id", use_alter=True))
    is_elite: Mapped[bool] = mapped_column(Boolean, default=False)
    success_rate: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)

    skill: Mapped[Skill] = relationship(back_populates="versions")
    conditions: Mapped[list["VersionCondition"]] = relationship(
        order_by="VersionCondition.position", cascade="all, delete-orphan", lazy="selectin"
    )
    parent: Mapped["SkillVersion | None"] = relationship(remote_side=[id])

    @property
    def parent_number(self) -> int | None:
        """The number of the version this one was derived from."""
        return self.parent.number if self.parent is not None else None

    @property
    def prerequisite_names(self) -> list[str]:
        """The prerequisite skills u_i of its conditions, in traversal order."""
        return [c.prerequisite.name for c in self.conditions]

    @property
    def loaded_artifact(self) -> str | None:
        """The artifact when the query loaded it (``undefer``), else None: it is large,
        and answers carry it only when asked."""
        return self.__dict__.get("artifact")


class VersionCondition(Base):
    """Condition c_i of a version, with its prerequisite skill u_i, in traversal order."""

    __tablename__ = "version_conditions"
    __table_args__ = (UniqueConstraint("version_id", "position", name="uq_version_conditions_position"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    version_id: Mapped[int] = mapped_column(ForeignKey("skill_versions.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer)
    condition: Mapped[str] = mapped_column(Text)
    prerequisite_id: Mapped[int] = mapped_column(ForeignKey("skills.id"), index=True)

    prerequisite: Mapped[Skill] = relationship(lazy="joined")


class SuccessRate(Base):
    __tablename__ = "success_rates"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    skill_id: Mapped[int] = mapped_column(ForeignKey("skills.id", ondelete="CASCADE"), index=True)
    version_id: Mapped[int] = mapped_column(ForeignKey("skill_versions.id", ondelete="CASCADE"))
    value: Mapped[float] = mapped_column(Float)
    episodes: Mapped[int] = mapped_column(BigInteger, default=0)
    env_step: Mapped[int] = mapped_column(BigInteger, default=0)
    recorded_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)

    skill: Mapped[Skill] = relationship(lazy="joined")
    version: Mapped[SkillVersion] = relationship(lazy="joined")


class SkillEmbedding(Base):
    """The text embedding of a skill's name, stored once so every learner uses the same."""

    __tablename__ = "skill_embeddings"

    skill_id: Mapped[int] = mapped_column(ForeignKey("skills.id", ondelete="CASCADE"), primary_key=True)
    model: Mapped[str] = mapped_column(String(200))
    dim: Mapped[int] = mapped_column(Integer)
    vector: Mapped[bytes] = mapped_column(LargeBinary, doc="float32, little-endian")

    skill: Mapped[Skill] = relationship(lazy="joined")

    @property
    def values(self) -> list[float]:
        """The vector's components."""
        unpacked = array("f")
        unpacked.frombytes(self.vector)
        if sys.byteorder == "big":  # pragma: no cover
            unpacked.byteswap()
        return unpacked.tolist()

    @staticmethod
    def pack(vector: Sequence[float]) -> bytes:
        """``vector`` in the stored form: little-endian float32."""
        packed = array("f", vector)
        if sys.byteorder == "big":  # pragma: no cover
            packed.byteswap()
        return packed.tobytes()


class Proposal(Base):
    __tablename__ = "proposals"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    iteration: Mapped[int] = mapped_column(Integer, index=True)
    name: Mapped[str] = mapped_column(String(200))
    category: Mapped[str] = mapped_column(String(80), default="")
    description: Mapped[str] = mapped_column(Text, default="")
    status: Mapped[str] = mapped_column(String(30), index=True)
    payload: Mapped[dict[str, Any]] = mapped_column(default=dict)
    code: Mapped[str | None] = mapped_column(Text)
    error: Mapped[str | None] = mapped_column(Text)
    reason: Mapped[str | None] = mapped_column(Text)
    learnability_rate: Mapped[float | None] = mapped_column(Float)
    learnability: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # rates before/after the copy trained
    quarantine_reason: Mapped[str | None] = mapped_column(Text)  # the skill it became was quarantined
    mismatch: Mapped[list[Any] | None] = mapped_column(JSON)  # where its certified code says otherwise
    skill_id: Mapped[int | None] = mapped_column(ForeignKey("skills.id"))
    history: Mapped[list[Any]] = mapped_column(default=list)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(TZ, default=utcnow, onupdate=utcnow)

    skill: Mapped[Skill | None] = relationship(lazy="joined")


class Mutation(Base):
    __tablename__ = "mutations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    iteration: Mapped[int] = mapped_column(Integer, index=True)
    skill_id: Mapped[int] = mapped_column(ForeignKey("skills.id"), index=True)
    parent_version_id: Mapped[int] = mapped_column(ForeignKey("skill_versions.id"))
    heuristic: Mapped[str] = mapped_column(String(40))
    payload: Mapped[dict[str, Any]] = mapped_column(default=dict)
    version_id: Mapped[int | None] = mapped_column(ForeignKey("skill_versions.id"))
    rate_before: Mapped[float | None] = mapped_column(Float)
    rate_after: Mapped[float | None] = mapped_column(Float)
    accepted: Mapped[bool | None] = mapped_column(Boolean)
    error: Mapped[str | None] = mapped_column(Text)
    quarantine_reason: Mapped[str | None] = mapped_column(Text)  # the version it produced was quarantined
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(TZ, default=utcnow, onupdate=utcnow)

    skill: Mapped[Skill] = relationship(lazy="joined")
    parent_version: Mapped[SkillVersion] = relationship(foreign_keys=[parent_version_id], lazy="joined")
    version: Mapped[SkillVersion | None] = relationship(foreign_keys=[version_id], lazy="joined")


class Iteration(Base):
    __tablename__ = "iterations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    number: Mapped[int] = mapped_column(Integer, unique=True)
    phase: Mapped[str] = mapped_column(String(20))
    status: Mapped[str] = mapped_column(String(20))
    started_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(TZ, default=utcnow, onupdate=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(TZ)


class FMCall(Base):
    __tablename__ = "fm_calls"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    role: Mapped[str] = mapped_column(String(40), index=True)
    model: Mapped[str] = mapped_column(String(200), default="")
    prompt_hash: Mapped[str] = mapped_column(String(128), default="", index=True)
    request: Mapped[dict[str, Any]] = mapped_column(default=dict)
    response: Mapped[str | None] = mapped_column(Text)
    reasoning: Mapped[str | None] = mapped_column(Text)
    tokens_in: Mapped[int] = mapped_column(BigInteger, default=0)
    tokens_out: Mapped[int] = mapped_column(BigInteger, default=0)
    latency_s: Mapped[float] = mapped_column(Float, default=0.0)
    cache_hit: Mapped[bool] = mapped_column(Boolean, default=False)
    error: Mapped[str | None] = mapped_column(Text)
    iteration: Mapped[int | None] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)


class Analysis(Base):
    """A run's analysis that is not a benchmark evaluation (the refinement gain)."""

    __tablename__ = "analyses"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id"), index=True)
    kind: Mapped[str] = mapped_column(String(40), index=True)
    checkpoint_step: Mapped[int] = mapped_column(BigInteger, default=0)
    env_step: Mapped[int] = mapped_column(BigInteger, default=0)
    payload: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)


class Checkpoint(Base):
    __tablename__ = "checkpoints"
    __table_args__ = (UniqueConstraint("step", "location", name="uq_checkpoints_step_location"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    step: Mapped[int] = mapped_column(BigInteger, index=True)
    location: Mapped[str] = mapped_column(Text)
    meta: Mapped[dict[str, Any]] = mapped_column("metadata", JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)


class Evaluation(Base):
    """A benchmark evaluation of one checkpoint (paper §3.2): milestone rates and scores,
    the solver code the planner wrote and its sandbox certificate."""

    __tablename__ = "evaluations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    client_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id"), index=True)
    agent: Mapped[str] = mapped_column(String(200), default="codesharp", server_default="codesharp", index=True)
    benchmark: Mapped[str] = mapped_column(String(40), index=True)
    checkpoint_step: Mapped[int] = mapped_column(BigInteger)
    env_step: Mapped[int] = mapped_column(BigInteger, default=0)
    iteration: Mapped[int | None] = mapped_column(Integer)
    archive_revision: Mapped[int] = mapped_column(BigInteger, default=0)
    skills: Mapped[int] = mapped_column(Integer, default=0)
    episodes: Mapped[int] = mapped_column(Integer)
    max_steps: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(BigInteger, default=0)
    health_floor: Mapped[float] = mapped_column(Float, default=0.0)
    score: Mapped[float] = mapped_column(Float)
    score_unfloored: Mapped[float] = mapped_column(Float)
    milestones: Mapped[list[Any]] = mapped_column(default=list)
    reached_at: Mapped[list[Any]] = mapped_column(default=list)
    coverage: Mapped[list[Any]] = mapped_column(default=list)
    solver_code: Mapped[str] = mapped_column(Text, default="")
    solver_certificate: Mapped[str] = mapped_column(String(128), default="")
    planner: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(TZ, default=utcnow)
