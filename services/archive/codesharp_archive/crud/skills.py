"""Skills and their versions, the skill graph, success rates and embeddings.

Every write function runs inside the caller's single transaction, starts by bumping the
archive revision (which also serialises writers on both databases) and raises an
:class:`~codesharp_archive.crud.common.ArchiveError` with a message that says how to fix the
request, so a bad write leaves nothing behind. A resent skill or version with the same
content hash returns what the first request made.
"""

from collections.abc import Iterable, Sequence
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, aliased, contains_eager, undefer

from codesharp.hashing import content_hash
from codesharp.pseudocode import render_pseudocode
from codesharp.schemas import archive as s
from codesharp_archive import graph as dag
from codesharp_archive.crud.common import (
    Conflict,
    Invalid,
    NotFound,
    bump_revision,
    history_entry,
    keyset_page,
)
from codesharp_archive.models import (
    Mutation,
    Proposal,
    Skill,
    SkillEmbedding,
    SkillVersion,
    SuccessRate,
    VersionCondition,
)

# -------------------------------------------------------------------------- skills


def skill_by_name(session: Session, name: str) -> Skill:
    """The skill called ``name``; NotFound (404) when the archive has none."""
    skill = session.scalar(select(Skill).where(Skill.name == name))
    if skill is None:
        raise NotFound(f"no skill named {name!r}; GET /v1/skills lists the archive")
    return skill


def version_by_number(session: Session, skill: Skill, number: int) -> SkillVersion:
    """Version ``number`` of ``skill``; NotFound (404) when it has no such version."""
    version = session.scalar(
        select(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.number == number)
    )
    if version is None:
        raise NotFound(f"skill {skill.name!r} has no version {number}")
    return version


def skill_public(session: Session, skill: Skill, artifacts: bool = False) -> s.SkillPublic:
    """The skill with its elite version; with ``artifacts``, the elite's artifact too."""
    return _answer(session, s.SkillPublic, skill, skill.elite, artifacts)


def version_public(session: Session, version: SkillVersion, artifacts: bool = False) -> s.VersionPublic:
    """``version`` as the API answers it; with ``artifacts``, its sandbox artifact too."""
    return _answer(session, s.VersionPublic, version, version, artifacts)


def _answer(session: Session, schema, row, version: SkillVersion, artifacts: bool):
    """``schema`` read from ``row``, carrying ``version``'s large artifact only when asked:
    loaded then if the query left it out, and left out of the answer otherwise (a row
    written in this transaction holds it)."""
    if artifacts and "artifact" not in version.__dict__:
        session.refresh(version, ["artifact"])
    answer = schema.model_validate(row)
    return answer if artifacts or answer.artifact is None else answer.model_copy(update={"artifact": None})


def listed_skills(
    query, *, category: str | None = None, iteration: int | None = None, max_iteration: int | None = None
):
    """``query`` (over skills) joined with each skill's elite version and filtered as the
    skill list is."""
    query = query.join(SkillVersion, (SkillVersion.skill_id == Skill.id) & SkillVersion.is_elite)
    if category is not None:
        query = query.where(Skill.category == category)
    if iteration is not None:
        query = query.where(Skill.iteration == iteration)
    if max_iteration is not None:
        query = query.where(Skill.iteration <= max_iteration)
    return query


def listed_skill_query(artifacts: bool = False, **filters: Any):
    """The skills of the list, each loaded with its elite version (and its artifact, if asked)."""
    elite = contains_eager(Skill.elite)
    return listed_skills(select(Skill), **filters).options(elite.undefer(SkillVersion.artifact) if artifacts else elite)


def get_skill(session: Session, name: str, artifacts: bool = False) -> s.SkillPublic:
    """The skill called ``name`` with its elite version (and the elite's artifact, if
    asked)."""
    return skill_public(session, skill_by_name(session, name), artifacts)


def list_versions(session: Session, name: str, artifacts: bool = False) -> list[s.VersionPublic]:
    """Every version of the skill called ``name``, oldest first (with their artifacts, if
    asked)."""
    skill = skill_by_name(session, name)
    query = select(SkillVersion).where(SkillVersion.skill_id == skill.id).order_by(SkillVersion.number)
    if artifacts:
        query = query.options(undefer(SkillVersion.artifact))
    return [s.VersionPublic.model_validate(v) for v in session.scalars(query)]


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


def _version_with_code(session: Session, skill: Skill, code: str) -> SkillVersion | None:
    """The skill's version whose code has ``code``'s content hash (a resent write), if any."""
    return session.scalar(
        select(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.content_hash == content_hash(code))
    )


def _check_acyclic(session: Session, skill_name: str, prerequisites: Sequence[str]) -> None:
    if not prerequisites:  # a cycle through the skill needs one of its own edges
        return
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
    """A version of ``skill`` built from ``data``, numbered ``number``, derived from
    ``parent`` (None for a first version), with its conditions pointing at
    ``prerequisites`` (one per condition, in order) and pseudo-code rendered when
    ``data`` brings none. Added to the session, not elite."""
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
    """Make ``version`` the elite of ``skill``, the only one (the previous elite loses the
    mark first, as the one-elite index requires)."""
    session.execute(
        update(SkillVersion).where(SkillVersion.skill_id == skill.id, SkillVersion.is_elite).values(is_elite=False)
    )
    session.flush()
    version.is_elite = True
    session.flush()
    session.expire(skill, ["elite"])


def _next_free_index(session: Session) -> int:
    highest = session.scalar(select(func.max(Skill.index)))
    return 0 if highest is None else highest + 1


def create_skill(session: Session, data: s.SkillCreate) -> tuple[s.SkillPublic, bool]:
    """Add a skill with its first (elite) version. Returns (skill, created)."""
    bump_revision(session)
    existing = session.scalar(select(Skill).where(Skill.name == data.name))
    if existing is not None:
        if _version_with_code(session, existing, data.version.code) is not None:
            return skill_public(session, existing), False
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
    return skill_public(session, skill), True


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
            history_entry(proposal.status, skill=skill.name, learnability_rate=proposal.learnability_rate),
        ]


def quarantine_version(session: Session, name: str, number: int, reason: str) -> s.VersionPublic:
    """Mark version ``number`` of skill ``name`` as kept out of training, and the proposal
    or mutation it came from with it, in one transaction (each keeps its first reason)."""
    bump_revision(session)
    version = version_by_number(session, skill_by_name(session, name), number)
    origins = [
        session.get(Proposal, version.proposal_id) if version.proposal_id else None,
        session.get(Mutation, version.mutation_id) if version.mutation_id else None,
    ]
    for record in [version, *origins]:
        if record is not None and record.quarantine_reason is None:
            record.quarantine_reason = reason
    return version_public(session, version)


def add_version(session: Session, name: str, data: s.VersionCreate) -> tuple[s.VersionPublic, bool]:
    """Add a version to a skill. Returns (version, created)."""
    bump_revision(session)
    skill = skill_by_name(session, name)
    if (existing := _version_with_code(session, skill, data.code)) is not None:
        return version_public(session, existing), False
    prerequisites = _resolve_prerequisites(session, name, data.conditions)
    _check_acyclic(session, name, [p.name for p in prerequisites])
    _check_links(session, data)
    parent = version_by_number(session, skill, data.parent_version) if data.parent_version else None
    if data.origin == s.SkillOrigin.mutation:
        reference = parent or skill.elite
        if data.success_condition.strip() != reference.success_condition.strip():
            raise Invalid(
                f"a mutation must keep the success condition of version {reference.number} "
                f"unchanged: expected {reference.success_condition!r}, got "
                f"{data.success_condition!r}"
            )
    number = session.scalar(select(func.max(SkillVersion.number)).where(SkillVersion.skill_id == skill.id)) + 1
    version = new_version(session, skill, data, prerequisites, number=number, parent=parent)
    session.flush()
    _record_initial_rate(session, skill, version, data.initial_rate)
    if data.make_elite:
        make_elite(session, skill, version)
        if data.mutation_id is not None:  # the mutation that became the elite is accepted with it
            mutation = session.get(Mutation, data.mutation_id)
            mutation.version, mutation.accepted = version, True
    return version_public(session, version), True


def set_elite(session: Session, name: str, number: int) -> s.SkillPublic:
    """Make version ``number`` of the skill called ``name`` its elite (refused if its
    prerequisites would close a cycle now); the skill as it then stands."""
    bump_revision(session)
    skill = skill_by_name(session, name)
    version = version_by_number(session, skill, number)
    _check_acyclic(session, name, [c.prerequisite.name for c in version.conditions])
    if not version.is_elite:
        make_elite(session, skill, version)
    return skill_public(session, skill)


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
            skill = skill_by_name(session, rate.skill)
            version = version_by_number(session, skill, rate.version) if rate.version else skill.elite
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
    """One page (``limit`` rows after ``cursor``) of the success-rate observations of the
    skill called ``name``, oldest first, with the cursor of the next page."""
    skill = skill_by_name(session, name)
    query = select(SuccessRate).where(SuccessRate.skill_id == skill.id)
    return keyset_page(session, query, SuccessRate.id, cursor, limit, s.SuccessRatePublic.model_validate)


# ---------------------------------------------------------------------- embeddings


def store_embedding(session: Session, skill: Skill, data: s.EmbeddingIn) -> None:
    """Set ``skill``'s text embedding to ``data`` (added or replaced), without committing."""
    packed = SkillEmbedding.pack(data.vector)
    row = session.get(SkillEmbedding, skill.id)
    if row is None:
        session.add(SkillEmbedding(skill_id=skill.id, model=data.model, dim=len(data.vector), vector=packed))
    else:
        row.model, row.dim, row.vector = data.model, len(data.vector), packed


def put_embedding(session: Session, name: str, data: s.EmbeddingIn) -> s.EmbeddingPublic:
    """Set the text embedding of the skill called ``name``; the stored embedding."""
    bump_revision(session)
    skill = skill_by_name(session, name)
    store_embedding(session, skill, data)
    session.flush()
    return s.EmbeddingPublic.model_validate(session.get(SkillEmbedding, skill.id))


def get_embedding(session: Session, name: str) -> s.EmbeddingPublic:
    """The text embedding of the skill called ``name``; NotFound (404) when none was stored."""
    skill = skill_by_name(session, name)
    row = session.get(SkillEmbedding, skill.id)
    if row is None:
        raise NotFound(f"skill {name!r} has no embedding yet; PUT /v1/skills/{name}/embedding")
    return s.EmbeddingPublic.model_validate(row)


def list_embeddings(session: Session) -> list[s.EmbeddingPublic]:
    query = (
        select(SkillEmbedding)
        .join(SkillEmbedding.skill)
        .options(contains_eager(SkillEmbedding.skill))  # the join that orders them also loads their skills
        .order_by(Skill.index)
    )
    return [s.EmbeddingPublic.model_validate(row) for row in session.scalars(query)]
