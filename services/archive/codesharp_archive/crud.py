"""Reads and writes of the archive: the layer between the routes and the ORM.

Every write function runs inside the caller's single transaction, starts by bumping the
archive revision (which also serialises writers on both databases) and raises an
:class:`ArchiveError` with a message that says how to fix the request, so a bad write
leaves nothing behind. Writes are idempotent: a resent skill or version with the same
content hash, or a record with the same client key, returns what the first request made.
"""

import base64
import binascii
import sys
from array import array
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, aliased, undefer

from codesharp.hashing import content_hash
from codesharp.pseudocode import render_pseudocode
from codesharp.schemas import archive as s
from codesharp_archive import graph as dag
from codesharp_archive.models import (
    Analysis,
    ArchiveMeta,
    Checkpoint,
    Evaluation,
    FMCall,
    Iteration,
    Mutation,
    Proposal,
    Run,
    Skill,
    SkillEmbedding,
    SkillVersion,
    SuccessRate,
    VersionCondition,
    utcnow,
)

DEFAULT_PAGE_SIZE = 100


class ArchiveError(Exception):
    status_code = 400

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class NotFound(ArchiveError):
    status_code = 404


class Conflict(ArchiveError):
    status_code = 409


class Invalid(ArchiveError):
    status_code = 422


# ------------------------------------------------------------------- revision, time


def bump_revision(session: Session) -> None:
    """Start a write: take the meta row's lock and advance the revision."""
    session.execute(update(ArchiveMeta).where(ArchiveMeta.id == 1).values(revision=ArchiveMeta.revision + 1))


def revision(session: Session) -> int:
    return session.scalar(select(ArchiveMeta.revision).where(ArchiveMeta.id == 1)) or 0


def as_utc(moment: datetime | None) -> datetime | None:
    if moment is None or moment.tzinfo is not None:
        return moment
    return moment.replace(tzinfo=UTC)


# ------------------------------------------------------------------------- cursors


def encode_cursor(position: int) -> str:
    return base64.urlsafe_b64encode(orjson.dumps({"after": position})).decode().rstrip("=")


def decode_cursor(cursor: str | None) -> int | None:
    if not cursor:
        return None
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        value = orjson.loads(base64.urlsafe_b64decode(padded.encode()))["after"]
        if not isinstance(value, int):
            raise TypeError
        return value
    except (binascii.Error, ValueError, KeyError, TypeError, orjson.JSONDecodeError):
        raise Invalid("invalid cursor: pass back the next_cursor of the previous page unchanged") from None


def _page(rows: list, limit: int, position) -> tuple[list, str | None]:
    if len(rows) > limit:
        rows = rows[:limit]
        return rows, encode_cursor(position(rows[-1]))
    return rows, None


# -------------------------------------------------------------------------- skills


def _skill_by_name(session: Session, name: str) -> Skill:
    skill = session.scalar(select(Skill).where(Skill.name == name))
    if skill is None:
        raise NotFound(f"no skill named {name!r}; GET /v1/skills lists the archive")
    return skill


def _elite(session: Session, skill: Skill) -> SkillVersion:
    version = session.scalar(select(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.is_elite))
    if version is None:  # pragma: no cover - every skill is created with an elite
        raise Conflict(f"skill {skill.name!r} has no elite version")
    return version


def _version(session: Session, skill: Skill, number: int) -> SkillVersion:
    version = session.scalar(
        select(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.number == number)
    )
    if version is None:
        raise NotFound(f"skill {skill.name!r} has no version {number}")
    return version


def _conditions_public(version: SkillVersion) -> list[dict[str, Any]]:
    return [
        {
            "position": c.position,
            "condition": c.condition,
            "prerequisite": c.prerequisite.name,
            "prerequisite_index": c.prerequisite.index,
        }
        for c in version.conditions
    ]


def skill_public(skill: Skill, elite: SkillVersion, artifacts: bool = False) -> dict[str, Any]:
    conditions = _conditions_public(elite)
    return {
        "index": skill.index,
        "name": skill.name,
        "category": skill.category,
        "description": skill.description,
        "iteration": skill.iteration,
        "version": elite.number,
        "success_rate": elite.success_rate,
        "prerequisites": [c["prerequisite"] for c in conditions],
        "conditions": conditions,
        "code": elite.code,
        "content_hash": elite.content_hash,
        "certificate": elite.certificate,
        "artifact": elite.artifact if artifacts else None,
        "quarantine_reason": elite.quarantine_reason,
        "success_condition": elite.success_condition,
        "assigned_reward": elite.assigned_reward,
        "pseudo_code": elite.pseudo_code,
        "created_at": as_utc(skill.created_at),
    }


def version_public(version: SkillVersion, artifacts: bool = False) -> dict[str, Any]:
    return {
        "number": version.number,
        "code": version.code,
        "content_hash": version.content_hash,
        "certificate": version.certificate,
        "artifact": version.artifact if artifacts else None,
        "quarantine_reason": version.quarantine_reason,
        "success_condition": version.success_condition,
        "assigned_reward": version.assigned_reward,
        "pseudo_code": version.pseudo_code,
        "conditions": _conditions_public(version),
        "parent_version": version.parent.number if version.parent else None,
        "origin": version.origin,
        "mutation_heuristic": version.mutation_heuristic,
        "proposal_id": version.proposal_id,
        "mutation_id": version.mutation_id,
        "is_elite": version.is_elite,
        "success_rate": version.success_rate,
        "created_at": as_utc(version.created_at),
    }


def list_skills(
    session: Session,
    *,
    category: str | None = None,
    iteration: int | None = None,
    max_iteration: int | None = None,
    cursor: str | None = None,
    limit: int = DEFAULT_PAGE_SIZE,
    artifacts: bool = False,
) -> dict[str, Any]:
    """One page of skills ordered by index, each with its elite version (keyset paging)."""
    query = (
        select(Skill, SkillVersion)
        .join(SkillVersion, (SkillVersion.skill_id == Skill.id) & SkillVersion.is_elite)
        .order_by(Skill.index)
        .limit(limit + 1)
    )
    if artifacts:
        query = query.options(undefer(SkillVersion.artifact))
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Skill.index > after)
    if category is not None:
        query = query.where(Skill.category == category)
    if iteration is not None:
        query = query.where(Skill.iteration == iteration)
    if max_iteration is not None:
        query = query.where(Skill.iteration <= max_iteration)
    rows, next_cursor = _page(list(session.execute(query).all()), limit, lambda row: row[0].index)
    return {"items": [skill_public(skill, elite, artifacts) for skill, elite in rows], "next_cursor": next_cursor}


def get_skill(session: Session, name: str, artifacts: bool = False) -> dict[str, Any]:
    skill = _skill_by_name(session, name)
    return skill_public(skill, _elite(session, skill), artifacts)


def list_versions(session: Session, name: str, artifacts: bool = False) -> list[dict[str, Any]]:
    skill = _skill_by_name(session, name)
    return [version_public(v, artifacts) for v in skill.versions]


def elite_graph(session: Session) -> dict[str, list[str]]:
    """Skill name -> prerequisite names of its elite version, in condition order."""
    graph: dict[str, list[str]] = {name: [] for name in session.scalars(select(Skill.name))}
    prerequisite_skill = aliased(Skill)
    rows = session.execute(
        select(Skill.name, prerequisite_skill.name)
        .join(SkillVersion, (SkillVersion.skill_id == Skill.id) & SkillVersion.is_elite)
        .join(VersionCondition, VersionCondition.version_id == SkillVersion.id)
        .join(prerequisite_skill, prerequisite_skill.id == VersionCondition.prerequisite_id)
        .order_by(Skill.id, VersionCondition.position)
    )
    for name, prerequisite in rows:
        graph[name].append(prerequisite)
    return graph


def _resolve_prerequisites(session: Session, skill_name: str, conditions: Sequence[s.ConditionCreate]) -> list[Skill]:
    names = {c.prerequisite for c in conditions}
    found = {sk.name: sk for sk in session.scalars(select(Skill).where(Skill.name.in_(names)))}
    for position, cond in enumerate(conditions, start=1):
        if cond.prerequisite not in found:
            if cond.prerequisite == skill_name:
                raise Conflict(
                    f"condition {position} of {skill_name!r} names the skill itself as its "
                    "prerequisite, which would close a cycle; name another skill"
                )
            raise Invalid(
                f"condition {position} of {skill_name!r} names the unknown prerequisite "
                f"{cond.prerequisite!r}; add that skill to the archive first"
            )
    return [found[c.prerequisite] for c in conditions]


def _check_acyclic(session: Session, skill_name: str, prerequisites: Sequence[str]) -> None:
    cycle = dag.cycle_through(elite_graph(session), skill_name, prerequisites)
    if cycle is not None:
        raise Conflict(
            f"these prerequisites would close a cycle in the skill graph: {' -> '.join(cycle)}; "
            "a skill may not depend on itself, directly or through others"
        )


def new_version(
    session: Session,
    skill: Skill,
    data: s.VersionCreate,
    prerequisites: Sequence[Skill],
    *,
    number: int,
    parent: SkillVersion | None,
) -> SkillVersion:
    pseudo = data.pseudo_code or render_pseudocode(
        skill.name, data.success_condition, data.conditions, data.assigned_reward
    )
    version = SkillVersion(
        skill=skill,
        number=number,
        code=data.code,
        content_hash=content_hash(data.code),
        certificate=data.certificate,
        artifact=data.artifact,
        success_condition=data.success_condition,
        assigned_reward=data.assigned_reward,
        pseudo_code=pseudo,
        parent=parent,
        origin=data.origin.value,
        mutation_heuristic=data.mutation_heuristic.value if data.mutation_heuristic else None,
        proposal_id=data.proposal_id,
        mutation_id=data.mutation_id,
        is_elite=False,
    )
    version.conditions = [
        VersionCondition(position=i, condition=c.condition, prerequisite=p)
        for i, (c, p) in enumerate(zip(data.conditions, prerequisites, strict=True), start=1)
    ]
    session.add(version)
    return version


def _check_links(session: Session, data: s.VersionCreate) -> None:
    if data.proposal_id is not None and session.get(Proposal, data.proposal_id) is None:
        raise Invalid(f"proposal {data.proposal_id} does not exist; POST /v1/proposals first")
    if data.mutation_id is not None and session.get(Mutation, data.mutation_id) is None:
        raise Invalid(f"mutation {data.mutation_id} does not exist; POST /v1/mutations first")


def make_elite(session: Session, skill: Skill, version: SkillVersion) -> None:
    session.execute(
        update(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.is_elite).values(is_elite=False)
    )
    session.flush()
    version.is_elite = True
    session.flush()


def _next_free_index(session: Session) -> int:
    highest = session.scalar(select(func.max(Skill.index)))
    return 0 if highest is None else highest + 1


def create_skill(session: Session, data: s.SkillCreate) -> tuple[dict[str, Any], bool]:
    """Add a skill with its first (elite) version. Returns (skill, created)."""
    bump_revision(session)
    existing = session.scalar(select(Skill).where(Skill.name == data.name))
    if existing is not None:
        code_hash = content_hash(data.version.code)
        if any(v.content_hash == code_hash for v in existing.versions):
            return skill_public(existing, _elite(session, existing)), False
        raise Conflict(
            f"a skill named {data.name!r} already exists with different code; add a version "
            f"with POST /v1/skills/{data.name}/versions or choose another name"
        )
    prerequisites = _resolve_prerequisites(session, data.name, data.version.conditions)
    _check_links(session, data.version)
    index = data.index
    if index is None:
        index = _next_free_index(session)
    elif (holder := session.scalar(select(Skill.name).where(Skill.index == index))) is not None:
        raise Conflict(
            f"index {index} is taken by {holder!r}; the next free index is "
            f"{_next_free_index(session)}, or omit index to get it"
        )
    skill = Skill(
        index=index,
        name=data.name,
        category=data.category,
        description=data.description,
        iteration=data.iteration,
    )
    session.add(skill)
    version = new_version(session, skill, data.version, prerequisites, number=1, parent=None)
    session.flush()
    make_elite(session, skill, version)
    _record_initial_rate(session, skill, version, data.version.initial_rate)
    if data.embedding is not None:
        store_embedding(session, skill, data.embedding)
    if data.version.proposal_id is not None:
        _accept_proposal(session.get(Proposal, data.version.proposal_id), skill)
    return skill_public(skill, version), True


def _record_initial_rate(session: Session, skill: Skill, version: SkillVersion, rate: float | None) -> None:
    """The version's first success rate (its learnability or zero-shot rate), in the write
    that creates it."""
    if rate is not None:
        session.add(SuccessRate(skill_id=skill.id, version_id=version.id, value=rate))
        version.success_rate = rate


def _accept_proposal(proposal: Proposal, skill: Skill) -> None:
    """A skill created from a proposal accepts it in the same transaction, so a crash
    never leaves an archived skill whose proposal looks undecided."""
    proposal.skill = skill
    if proposal.status != s.ProposalStatus.accepted.value:
        proposal.status = s.ProposalStatus.accepted.value
        proposal.history = [
            *proposal.history,
            _history_entry(proposal.status, skill=skill.name, learnability_rate=proposal.learnability_rate),
        ]


def quarantine_version(session: Session, name: str, number: int, reason: str) -> dict[str, Any]:
    """Mark version ``number`` of skill ``name`` as kept out of training, and the proposal
    or mutation it came from with it, in one transaction (each keeps its first reason)."""
    bump_revision(session)
    version = _version(session, _skill_by_name(session, name), number)
    origins = [
        session.get(Proposal, version.proposal_id) if version.proposal_id else None,
        session.get(Mutation, version.mutation_id) if version.mutation_id else None,
    ]
    for record in [version, *origins]:
        if record is not None and record.quarantine_reason is None:
            record.quarantine_reason = reason
    return version_public(version)


def add_version(session: Session, name: str, data: s.VersionCreate) -> tuple[dict[str, Any], bool]:
    """Add a version to a skill. Returns (version, created)."""
    bump_revision(session)
    skill = _skill_by_name(session, name)
    code_hash = content_hash(data.code)
    for existing in skill.versions:
        if existing.content_hash == code_hash:
            return version_public(existing), False
    prerequisites = _resolve_prerequisites(session, name, data.conditions)
    _check_acyclic(session, name, [p.name for p in prerequisites])
    _check_links(session, data)
    parent = _version(session, skill, data.parent_version) if data.parent_version else None
    if data.origin == s.SkillOrigin.mutation:
        reference = parent or _elite(session, skill)
        if data.success_condition.strip() != reference.success_condition.strip():
            raise Invalid(
                f"a mutation must keep the success condition of version {reference.number} "
                f"unchanged: expected {reference.success_condition!r}, got "
                f"{data.success_condition!r}"
            )
    number = max(v.number for v in skill.versions) + 1
    version = new_version(session, skill, data, prerequisites, number=number, parent=parent)
    session.flush()
    _record_initial_rate(session, skill, version, data.initial_rate)
    if data.make_elite:
        make_elite(session, skill, version)
        if data.mutation_id is not None:  # the mutation that became the elite is accepted with it
            mutation = session.get(Mutation, data.mutation_id)
            mutation.version, mutation.accepted = version, True
    return version_public(version), True


def set_elite(session: Session, name: str, number: int) -> dict[str, Any]:
    bump_revision(session)
    skill = _skill_by_name(session, name)
    version = _version(session, skill, number)
    _check_acyclic(session, name, [c.prerequisite.name for c in version.conditions])
    if not version.is_elite:
        make_elite(session, skill, version)
    return skill_public(skill, version)


def graph(session: Session) -> dict[str, Any]:
    """Nodes with complexity C(σ) and edges prerequisite -> skill over elite versions."""
    edges_by_skill = elite_graph(session)
    complexity = dag.complexities(edges_by_skill)
    rows = session.execute(
        select(Skill, SkillVersion)
        .join(SkillVersion, (SkillVersion.skill_id == Skill.id) & SkillVersion.is_elite)
        .order_by(Skill.index)
    ).all()
    nodes = [
        {
            "index": skill.index,
            "name": skill.name,
            "category": skill.category,
            "version": elite.number,
            "success_rate": elite.success_rate,
            "complexity": complexity[skill.name],
        }
        for skill, elite in rows
    ]
    edges = [
        {"source": prerequisite, "target": name, "position": position}
        for name, prerequisites in edges_by_skill.items()
        for position, prerequisite in enumerate(prerequisites, start=1)
    ]
    return {"nodes": nodes, "edges": edges}


# ----------------------------------------------------------------- success rates


def record_success_rates(session: Session, rates: Iterable[s.SuccessRateIn]) -> int:
    """Append success-rate observations and update each version's current rate. An
    observation equal to one already recorded (same version, env step, value and
    episodes: a retried batch) is not written again; the count is of new rows."""
    bump_revision(session)
    count = 0
    for position, rate in enumerate(rates, start=1):
        try:
            skill = _skill_by_name(session, rate.skill)
            version = _version(session, skill, rate.version) if rate.version else _elite(session, skill)
        except NotFound as missing:
            raise Invalid(f"rate {position}: {missing.message}") from None
        if (
            session.scalar(
                select(SuccessRate.id)
                .where(
                    SuccessRate.version_id == version.id,
                    SuccessRate.env_step == rate.env_step,
                    SuccessRate.value == rate.value,
                    SuccessRate.episodes == rate.episodes,
                )
                .limit(1)
            )
            is not None
        ):
            continue
        session.add(
            SuccessRate(
                skill_id=skill.id,
                version_id=version.id,
                value=rate.value,
                episodes=rate.episodes,
                env_step=rate.env_step,
            )
        )
        version.success_rate = rate.value
        count += 1
    return count


def list_success_rates(session: Session, name: str, *, cursor: str | None, limit: int) -> dict[str, Any]:
    skill = _skill_by_name(session, name)
    query = (
        select(SuccessRate, SkillVersion.number)
        .join(SkillVersion, SkillVersion.id == SuccessRate.version_id)
        .where(SuccessRate.skill_id == skill.id)
        .order_by(SuccessRate.id)
        .limit(limit + 1)
    )
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(SuccessRate.id > after)
    rows, next_cursor = _page(list(session.execute(query).all()), limit, lambda r: r[0].id)
    items = [
        {
            "skill": name,
            "version": number,
            "value": rate.value,
            "episodes": rate.episodes,
            "env_step": rate.env_step,
            "recorded_at": as_utc(rate.recorded_at),
        }
        for rate, number in rows
    ]
    return {"items": items, "next_cursor": next_cursor}


# ---------------------------------------------------------------------- embeddings


def store_embedding(session: Session, skill: Skill, data: s.EmbeddingIn) -> None:
    packed = _pack_float32(data.vector)
    row = session.get(SkillEmbedding, skill.id)
    if row is None:
        session.add(SkillEmbedding(skill_id=skill.id, model=data.model, dim=len(data.vector), vector=packed))
    else:
        row.model, row.dim, row.vector = data.model, len(data.vector), packed


def _pack_float32(vector: Sequence[float]) -> bytes:
    """Little-endian float32, the stored form of embeddings."""
    packed = array("f", vector)
    if sys.byteorder == "big":  # pragma: no cover
        packed.byteswap()
    return packed.tobytes()


def _unpack_float32(data: bytes) -> list[float]:
    unpacked = array("f")
    unpacked.frombytes(data)
    if sys.byteorder == "big":  # pragma: no cover
        unpacked.byteswap()
    return unpacked.tolist()


def put_embedding(session: Session, name: str, data: s.EmbeddingIn) -> dict[str, Any]:
    bump_revision(session)
    skill = _skill_by_name(session, name)
    store_embedding(session, skill, data)
    session.flush()
    return embedding_public(skill.name, session.get(SkillEmbedding, skill.id))


def embedding_public(name: str, row: SkillEmbedding) -> dict[str, Any]:
    return {"skill": name, "model": row.model, "dim": row.dim, "vector": _unpack_float32(row.vector)}


def get_embedding(session: Session, name: str) -> dict[str, Any]:
    skill = _skill_by_name(session, name)
    row = session.get(SkillEmbedding, skill.id)
    if row is None:
        raise NotFound(f"skill {name!r} has no embedding yet; PUT /v1/skills/{name}/embedding")
    return embedding_public(name, row)


def list_embeddings(session: Session) -> list[dict[str, Any]]:
    rows = session.execute(
        select(Skill.name, SkillEmbedding)
        .join(SkillEmbedding, SkillEmbedding.skill_id == Skill.id)
        .order_by(Skill.index)
    )
    return [embedding_public(name, row) for name, row in rows]


# ----------------------------------------------------------------------- proposals


def _history_entry(status: str, **details: Any) -> dict[str, Any]:
    entry = {"status": status, "at": utcnow().isoformat()}
    entry.update({k: v for k, v in details.items() if v is not None})
    return entry


def _without_time(entry: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in entry.items() if k != "at"}


def proposal_public(p: Proposal) -> dict[str, Any]:
    return {
        "id": p.id,
        "client_key": p.client_key,
        "iteration": p.iteration,
        "name": p.name,
        "category": p.category,
        "description": p.description,
        "status": p.status,
        "payload": p.payload,
        "code": p.code,
        "error": p.error,
        "reason": p.reason,
        "learnability_rate": p.learnability_rate,
        "quarantine_reason": p.quarantine_reason,
        "mismatch": p.mismatch or [],
        "skill": p.skill.name if p.skill else None,
        "history": p.history,
        "created_at": as_utc(p.created_at),
        "updated_at": as_utc(p.updated_at),
    }


def by_client_key(session: Session, model, key: str | None):
    if key is None:
        return None
    return session.scalar(select(model).where(model.client_key == key))


def create_proposal(session: Session, data: s.ProposalCreate) -> tuple[dict[str, Any], bool]:
    bump_revision(session)
    if (existing := by_client_key(session, Proposal, data.client_key)) is not None:
        return proposal_public(existing), False
    proposal = Proposal(
        client_key=data.client_key,
        iteration=data.iteration,
        name=data.name,
        category=data.category,
        description=data.description,
        status=data.status.value,
        payload=data.payload,
        code=data.code,
        error=data.error,
        reason=data.reason,
        learnability_rate=data.learnability_rate,
        history=[_history_entry(data.status.value, error=data.error, reason=data.reason)],
    )
    session.add(proposal)
    session.flush()
    return proposal_public(proposal), True


def update_proposal(session: Session, proposal_id: int, data: s.ProposalUpdate) -> dict[str, Any]:
    bump_revision(session)
    proposal = session.get(Proposal, proposal_id)
    if proposal is None:
        raise NotFound(f"no proposal {proposal_id}; GET /v1/proposals lists them")
    changes = data.model_dump(exclude_unset=True, exclude={"skill"})
    if data.skill is not None:
        proposal.skill = _skill_by_name(session, data.skill)
    for field, value in changes.items():
        setattr(proposal, field, value.value if isinstance(value, s.ProposalStatus) else value)
    if data.status is not None:
        entry = _history_entry(
            data.status.value, error=data.error, reason=data.reason, learnability_rate=data.learnability_rate
        )
        if not proposal.history or _without_time(proposal.history[-1]) != _without_time(entry):  # a retry adds nothing
            proposal.history = [*proposal.history, entry]
    session.flush()
    return proposal_public(proposal)


def list_proposals(
    session: Session,
    *,
    status: s.ProposalStatus | None,
    iteration: int | None,
    cursor: str | None,
    limit: int,
    order: s.Order = s.Order.asc,
) -> dict[str, Any]:
    newest_first = order == s.Order.desc
    query = select(Proposal).order_by(Proposal.id.desc() if newest_first else Proposal.id).limit(limit + 1)
    if status is not None:
        query = query.where(Proposal.status == status.value)
    if iteration is not None:
        query = query.where(Proposal.iteration == iteration)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Proposal.id < after if newest_first else Proposal.id > after)
    rows, next_cursor = _page(list(session.scalars(query).unique()), limit, lambda p: p.id)
    return {"items": [proposal_public(p) for p in rows], "next_cursor": next_cursor}


# ----------------------------------------------------------------------- mutations


def mutation_public(m: Mutation) -> dict[str, Any]:
    return {
        "id": m.id,
        "client_key": m.client_key,
        "iteration": m.iteration,
        "skill": m.skill.name,
        "parent_version": m.parent_version.number,
        "heuristic": m.heuristic,
        "payload": m.payload,
        "version": m.version.number if m.version else None,
        "rate_before": m.rate_before,
        "rate_after": m.rate_after,
        "accepted": m.accepted,
        "error": m.error,
        "quarantine_reason": m.quarantine_reason,
        "created_at": as_utc(m.created_at),
        "updated_at": as_utc(m.updated_at),
    }


def create_mutation(session: Session, data: s.MutationCreate) -> tuple[dict[str, Any], bool]:
    bump_revision(session)
    if (existing := by_client_key(session, Mutation, data.client_key)) is not None:
        return mutation_public(existing), False
    skill = _skill_by_name(session, data.skill)
    mutation = Mutation(
        client_key=data.client_key,
        iteration=data.iteration,
        skill=skill,
        parent_version=_version(session, skill, data.parent_version),
        heuristic=data.heuristic.value,
        payload=data.payload,
        rate_before=data.rate_before,
    )
    session.add(mutation)
    session.flush()
    return mutation_public(mutation), True


def update_mutation(session: Session, mutation_id: int, data: s.MutationUpdate) -> dict[str, Any]:
    bump_revision(session)
    mutation = session.get(Mutation, mutation_id)
    if mutation is None:
        raise NotFound(f"no mutation {mutation_id}; GET /v1/mutations lists them")
    changes = data.model_dump(exclude_unset=True, exclude={"version"})
    if data.version is not None:
        mutation.version = _version(session, mutation.skill, data.version)
    for field, value in changes.items():
        setattr(mutation, field, value)
    session.flush()
    return mutation_public(mutation)


def list_mutations(
    session: Session, *, skill: str | None, iteration: int | None, cursor: str | None, limit: int
) -> dict[str, Any]:
    query = select(Mutation).order_by(Mutation.id).limit(limit + 1)
    if skill is not None:
        query = query.where(Mutation.skill_id == _skill_by_name(session, skill).id)
    if iteration is not None:
        query = query.where(Mutation.iteration == iteration)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Mutation.id > after)
    rows, next_cursor = _page(list(session.scalars(query).unique()), limit, lambda m: m.id)
    return {"items": [mutation_public(m) for m in rows], "next_cursor": next_cursor}


# ---------------------------------------------------------------------- iterations


def iteration_public(it: Iteration) -> dict[str, Any]:
    return {
        "number": it.number,
        "phase": it.phase,
        "status": it.status,
        "started_at": as_utc(it.started_at),
        "updated_at": as_utc(it.updated_at),
        "finished_at": as_utc(it.finished_at),
    }


def upsert_iteration(session: Session, data: s.IterationUpsert) -> tuple[dict[str, Any], bool]:
    """Create iteration ``number`` or move it to the given phase and status."""
    bump_revision(session)
    it = session.scalar(select(Iteration).where(Iteration.number == data.number))
    created = it is None
    if it is None:
        it = Iteration(number=data.number, phase=data.phase.value, status=data.status.value)
        session.add(it)
    else:
        it.phase, it.status = data.phase.value, data.status.value
        it.updated_at = utcnow()
    if data.status != s.IterationStatus.running:
        it.finished_at = it.finished_at or utcnow()
    session.flush()
    return iteration_public(it), created


def list_iterations(session: Session, *, cursor: str | None, limit: int) -> dict[str, Any]:
    query = select(Iteration).order_by(Iteration.number).limit(limit + 1)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Iteration.number > after)
    rows, next_cursor = _page(list(session.scalars(query)), limit, lambda it: it.number)
    return {"items": [iteration_public(it) for it in rows], "next_cursor": next_cursor}


# ------------------------------------------------------------------------ FM calls


def fm_call_public(c: FMCall) -> dict[str, Any]:
    return {
        "id": c.id,
        "client_key": c.client_key,
        "role": c.role,
        "model": c.model,
        "prompt_hash": c.prompt_hash,
        "request": c.request,
        "response": c.response,
        "reasoning": c.reasoning,
        "tokens_in": c.tokens_in,
        "tokens_out": c.tokens_out,
        "latency_s": c.latency_s,
        "cache_hit": c.cache_hit,
        "error": c.error,
        "iteration": c.iteration,
        "created_at": as_utc(c.created_at),
    }


def create_fm_call(session: Session, data: s.FMCallCreate) -> tuple[dict[str, Any], bool]:
    bump_revision(session)
    if (existing := by_client_key(session, FMCall, data.client_key)) is not None:
        return fm_call_public(existing), False
    call = FMCall(**data.model_dump())
    session.add(call)
    session.flush()
    return fm_call_public(call), True


def list_fm_calls(session: Session, *, role: str | None, cursor: str | None, limit: int) -> dict[str, Any]:
    query = select(FMCall).order_by(FMCall.id).limit(limit + 1)
    if role is not None:
        query = query.where(FMCall.role == role)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(FMCall.id > after)
    rows, next_cursor = _page(list(session.scalars(query)), limit, lambda c: c.id)
    return {"items": [fm_call_public(c) for c in rows], "next_cursor": next_cursor}


# ------------------------------------------------------------ runs and checkpoints


def run_public(r: Run) -> dict[str, Any]:
    return {
        "id": r.id,
        "client_key": r.client_key,
        "name": r.name,
        "config": r.config,
        "status": r.status,
        "started_at": as_utc(r.started_at),
        "updated_at": as_utc(r.updated_at),
    }


def create_run(session: Session, data: s.RunCreate) -> tuple[dict[str, Any], bool]:
    bump_revision(session)
    if (existing := by_client_key(session, Run, data.client_key)) is not None:
        return run_public(existing), False
    run = Run(client_key=data.client_key, name=data.name, config=data.config, status="running")
    session.add(run)
    session.flush()
    return run_public(run), True


def update_run(session: Session, run_id: int, data: s.RunUpdate) -> dict[str, Any]:
    bump_revision(session)
    run = session.get(Run, run_id)
    if run is None:
        raise NotFound(f"no run {run_id}; GET /v1/runs lists them")
    run.status = data.status.value
    run.updated_at = utcnow()
    session.flush()
    return run_public(run)


def list_runs(session: Session) -> list[dict[str, Any]]:
    return [run_public(r) for r in session.scalars(select(Run).order_by(Run.id))]


def checkpoint_public(c: Checkpoint) -> dict[str, Any]:
    return {
        "id": c.id,
        "step": c.step,
        "location": c.location,
        "metadata": c.meta,
        "created_at": as_utc(c.created_at),
    }


def create_checkpoint(session: Session, data: s.CheckpointCreate) -> tuple[dict[str, Any], bool]:
    bump_revision(session)
    existing = session.scalar(
        select(Checkpoint).where(Checkpoint.step == data.step, Checkpoint.location == data.location)
    )
    if existing is not None:
        return checkpoint_public(existing), False
    checkpoint = Checkpoint(step=data.step, location=data.location, meta=data.metadata)
    session.add(checkpoint)
    session.flush()
    return checkpoint_public(checkpoint), True


def list_checkpoints(session: Session, *, cursor: str | None, limit: int) -> dict[str, Any]:
    query = select(Checkpoint).order_by(Checkpoint.id).limit(limit + 1)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Checkpoint.id > after)
    rows, next_cursor = _page(list(session.scalars(query)), limit, lambda c: c.id)
    return {"items": [checkpoint_public(c) for c in rows], "next_cursor": next_cursor}


def latest_checkpoint(session: Session) -> dict[str, Any]:
    checkpoint = session.scalar(select(Checkpoint).order_by(Checkpoint.step.desc(), Checkpoint.id.desc()))
    if checkpoint is None:
        raise NotFound("no checkpoint recorded yet")
    return checkpoint_public(checkpoint)


# ---------------------------------------------------------------------- evaluations

_EVALUATION_FIELDS = (
    "id",
    "client_key",
    "run_id",
    "agent",
    "benchmark",
    "checkpoint_step",
    "env_step",
    "iteration",
    "archive_revision",
    "skills",
    "episodes",
    "max_steps",
    "seed",
    "health_floor",
    "score",
    "score_unfloored",
    "milestones",
    "reached_at",
    "coverage",
    "solver_code",
    "solver_certificate",
    "planner",
)


def evaluation_public(e: Evaluation) -> dict[str, Any]:
    return {**{name: getattr(e, name) for name in _EVALUATION_FIELDS}, "created_at": as_utc(e.created_at)}


def create_evaluation(session: Session, data: s.EvaluationCreate) -> tuple[dict[str, Any], bool]:
    """Record a benchmark evaluation; the archive revision it was made against is the one
    the client read (``archive_revision``), or this write's when it sends none."""
    return _create_run_record(
        session,
        Evaluation,
        data,
        evaluation_public,
        lambda: {"archive_revision": data.archive_revision or revision(session)},
    )


def _create_run_record(session: Session, model, data, public, extra=dict) -> tuple[dict[str, Any], bool]:
    """A record of a run (an evaluation, an analysis), idempotent by client key; the run,
    when named, must exist."""
    bump_revision(session)
    if (existing := by_client_key(session, model, data.client_key)) is not None:
        return public(existing), False
    if data.run_id is not None and session.get(Run, data.run_id) is None:
        raise Invalid(f"no run {data.run_id}; GET /v1/runs lists them")
    record = model(**{**data.model_dump(), **extra()})
    session.add(record)
    session.flush()
    return public(record), True


def _listed(session: Session, model, filters: dict[str, Any], cursor: str | None, limit: int, public) -> dict[str, Any]:
    """A page of a run's records, oldest first, those whose columns equal the given (not None) filters."""
    query = select(model).order_by(model.id).limit(limit + 1)
    for column, value in filters.items():
        if value is not None:
            query = query.where(getattr(model, column) == value)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(model.id > after)
    rows, next_cursor = _page(list(session.scalars(query)), limit, lambda r: r.id)
    return {"items": [public(r) for r in rows], "next_cursor": next_cursor}


def list_evaluations(
    session: Session,
    *,
    benchmark: str | None,
    run_id: int | None,
    cursor: str | None,
    limit: int,
    agent: str | None = None,
) -> dict[str, Any]:
    return _listed(
        session,
        Evaluation,
        {"benchmark": benchmark, "agent": agent, "run_id": run_id},
        cursor,
        limit,
        evaluation_public,
    )


# ------------------------------------------------------------------------ analyses

_ANALYSIS_FIELDS = ("id", "client_key", "run_id", "kind", "checkpoint_step", "env_step", "payload")


def analysis_public(a: Analysis) -> dict[str, Any]:
    return {**{name: getattr(a, name) for name in _ANALYSIS_FIELDS}, "created_at": as_utc(a.created_at)}


def create_analysis(session: Session, data: s.AnalysisCreate) -> tuple[dict[str, Any], bool]:
    """Record an analysis of a run (idempotent by client key)."""
    return _create_run_record(session, Analysis, data, analysis_public)


def list_analyses(
    session: Session, *, kind: str | None, run_id: int | None, cursor: str | None, limit: int
) -> dict[str, Any]:
    return _listed(session, Analysis, {"kind": kind, "run_id": run_id}, cursor, limit, analysis_public)
