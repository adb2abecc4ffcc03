"""Export and import of a whole archive as one JSON document.

Import is one transaction and idempotent: skills are matched by name and versions by
content hash, so importing the same document twice adds nothing the second time, and
records with a client key (proposals, mutations, FM calls, runs) are not duplicated.
"""

from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.evaluation.score import benchmark_score, geometric_mean_score
from codesharp.hashing import content_hash, json_hash
from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev
from codesharp_archive import graph as dag
from codesharp_archive.crud import common
from codesharp_archive.crud import skills as skill_rows
from codesharp_archive.models import (
    Analysis,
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
    utcnow,
)


def export_archive(session: Session) -> dict[str, Any]:
    """Everything in the archive, as an :class:`ArchiveDocument`-shaped dict."""
    skills = []
    for skill in session.scalars(select(Skill).order_by(Skill.index)):
        embedding = session.get(SkillEmbedding, skill.id)
        skills.append(
            {
                "index": skill.index,
                "name": skill.name,
                "category": skill.category,
                "description": skill.description,
                "iteration": skill.iteration,
                "versions": [_export_version(v) for v in skill.versions],
                "embedding": {"model": embedding.model, "vector": embedding.values} if embedding else None,
            }
        )
    rates = session.execute(
        select(SuccessRate, Skill.name, SkillVersion.number)
        .join(Skill, Skill.id == SuccessRate.skill_id)
        .join(SkillVersion, SkillVersion.id == SuccessRate.version_id)
        .order_by(SuccessRate.id)
    )
    return {
        "format": s.EXPORT_FORMAT,
        "format_version": s.EXPORT_FORMAT_VERSION,
        "exported_at": utcnow(),
        "skills": skills,
        "success_rates": [
            {"skill": name, "version": number, "value": r.value, "episodes": r.episodes, "env_step": r.env_step}
            for r, name, number in rates
        ],
        "proposals": _exported(session, Proposal, Proposal.id, s.ProposalPublic),
        "mutations": _exported(session, Mutation, Mutation.id, s.MutationPublic),
        "iterations": _exported(session, Iteration, Iteration.number, s.IterationPublic),
        "fm_calls": _exported(session, FMCall, FMCall.id, s.FMCallPublic),
        "checkpoints": _exported(session, Checkpoint, Checkpoint.id, s.CheckpointPublic),
        "runs": _exported(session, Run, Run.id, s.RunPublic),
        "evaluations": _exported(session, Evaluation, Evaluation.id, ev.EvaluationPublic),
        "analyses": _exported(session, Analysis, Analysis.id, ev.AnalysisPublic),
    }


def _exported(session: Session, model, order, schema) -> list[dict[str, Any]]:
    """Every record of ``model`` in ``order``, as the API answers it (in JSON types)."""
    return [
        schema.model_validate(row).model_dump(mode="json")
        for row in session.scalars(select(model).order_by(order)).unique()
    ]


def _export_version(v: SkillVersion) -> dict[str, Any]:
    return {
        "number": v.number,
        "code": v.code,
        "content_hash": v.content_hash,
        "certificate": v.certificate,
        "artifact": v.artifact,
        "quarantine_reason": v.quarantine_reason,
        "success_condition": v.success_condition,
        "assigned_reward": v.assigned_reward,
        "conditions": [{"condition": c.condition, "prerequisite": c.prerequisite.name} for c in v.conditions],
        "pseudo_code": v.pseudo_code,
        "origin": v.origin,
        "parent_version": v.parent.number if v.parent else None,
        "mutation_heuristic": v.mutation_heuristic,
        "is_elite": v.is_elite,
        "success_rate": v.success_rate,
    }


def import_archive(session: Session, doc: s.ArchiveDocument) -> dict[str, int]:
    """Merge ``doc`` into the archive (one transaction, see module docstring)."""
    if doc.format != s.EXPORT_FORMAT or doc.format_version > s.EXPORT_FORMAT_VERSION:
        raise common.Invalid(
            f"not a {s.EXPORT_FORMAT} document of version <= {s.EXPORT_FORMAT_VERSION} "
            f"(got format {doc.format!r} version {doc.format_version})"
        )
    common.bump_revision(session)
    counts = {"skills_created": 0, "skills_existing": 0, "versions_created": 0, "versions_existing": 0}
    _check_document(session, doc)
    skills = _import_skill_rows(session, doc, counts)
    versions = _import_versions(session, doc, skills, counts)
    _import_elites(session, doc, skills, versions)
    final_cycle = dag.find_cycle(skill_rows.elite_graph(session))
    if final_cycle is not None:
        raise common.Conflict(f"the imported archive has a prerequisite cycle: {' -> '.join(final_cycle)}")
    created_versions = {key for key, (_, created) in versions.items() if created}
    for rate in doc.success_rates:
        key = (rate.skill, rate.version)
        if key in created_versions:
            version = versions[key][0]
            session.add(
                SuccessRate(
                    skill_id=skills[rate.skill].id,
                    version_id=version.id,
                    value=rate.value,
                    episodes=rate.episodes,
                    env_step=rate.env_step,
                )
            )
    _import_records(session, doc, skills, versions)
    session.flush()
    return counts


def _check_document(session: Session, doc: s.ArchiveDocument) -> None:
    names = [sk.name for sk in doc.skills]
    if len(set(names)) != len(names):
        raise common.Invalid("the document names a skill twice; each skill must appear once")
    indices = [sk.index for sk in doc.skills]
    if len(set(indices)) != len(indices):
        raise common.Invalid("the document gives two skills the same index")
    known = set(names) | set(session.scalars(select(Skill.name)))
    for sk in doc.skills:
        elites = [v.number for v in sk.versions if v.is_elite]
        if len(elites) > 1:
            raise common.Invalid(f"skill {sk.name!r} marks {len(elites)} versions as elite; mark one")
        numbers = [v.number for v in sk.versions]
        if len(set(numbers)) != len(numbers):
            raise common.Invalid(f"skill {sk.name!r} has two versions with the same number")
        for v in sk.versions:
            for position, cond in enumerate(v.conditions, start=1):
                if cond.prerequisite not in known:
                    raise common.Invalid(
                        f"version {v.number} of {sk.name!r}: condition {position} names the "
                        f"unknown prerequisite {cond.prerequisite!r}"
                    )


def _import_skill_rows(session: Session, doc: s.ArchiveDocument, counts: dict[str, int]) -> dict[str, Skill]:
    skills = {sk.name: sk for sk in session.scalars(select(Skill))}
    taken = {sk.index: sk.name for sk in skills.values()}
    for entry in doc.skills:
        if entry.name in skills:
            counts["skills_existing"] += 1
            continue
        if entry.index in taken:
            raise common.Conflict(
                f"skill {entry.name!r} has index {entry.index}, which this archive already "
                f"gives to {taken[entry.index]!r}; import into an empty archive instead"
            )
        skill = Skill(
            index=entry.index,
            name=entry.name,
            category=entry.category,
            description=entry.description,
            iteration=entry.iteration,
        )
        session.add(skill)
        skills[entry.name] = skill
        taken[entry.index] = entry.name
        counts["skills_created"] += 1
        if entry.embedding is not None:
            session.flush()
            skill_rows.store_embedding(session, skill, entry.embedding)
    session.flush()
    return skills


VersionMap = dict[tuple[str, int], tuple[SkillVersion, bool]]


def _import_versions(
    session: Session, doc: s.ArchiveDocument, skills: dict[str, Skill], counts: dict[str, int]
) -> VersionMap:
    versions: VersionMap = {}
    for entry in doc.skills:
        skill = skills[entry.name]
        by_hash = {v.content_hash: v for v in skill.versions}
        for data in sorted(entry.versions, key=lambda v: v.number):
            existing = by_hash.get(content_hash(data.code))
            if existing is not None:
                versions[(entry.name, data.number)] = (existing, False)
                counts["versions_existing"] += 1
                continue
            taken = {v.number for v in skill.versions}
            number = data.number if data.number not in taken else max(taken) + 1
            parent = versions.get((entry.name, data.parent_version or 0), (None, False))[0]
            prerequisites = [skills[c.prerequisite] for c in data.conditions]
            version = skill_rows.new_version(session, skill, data, prerequisites, number=number, parent=parent)
            version.success_rate = data.success_rate
            version.quarantine_reason = data.quarantine_reason
            session.flush()
            by_hash[version.content_hash] = version
            versions[(entry.name, data.number)] = (version, True)
            counts["versions_created"] += 1
    return versions


def _import_elites(session: Session, doc: s.ArchiveDocument, skills: dict[str, Skill], versions: VersionMap) -> None:
    for entry in doc.skills:
        skill = skills[entry.name]
        if any(v.is_elite for v in skill.versions):
            continue  # an existing skill keeps its elite
        marked = [v.number for v in entry.versions if v.is_elite] or [max(v.number for v in entry.versions)]
        skill_rows.make_elite(session, skill, versions[(entry.name, marked[0])][0])


def _import_key(record: dict[str, Any]) -> str:
    return record.get("client_key") or f"import:{json_hash(record)}"


def _parse(model, record: Any, kind: str, position: int, fields=None):
    """Validate one exported record; a malformed one is a 422 naming it, never a 500."""
    if not isinstance(record, dict):
        raise common.Invalid(f"{kind} record {position} is not an object")
    chosen = {k: v for k, v in record.items() if fields is None or k in fields}
    try:
        return model.model_validate(chosen)
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in error.errors())
        raise common.Invalid(f"{kind} record {position} is invalid: {problems}") from None


class _ImportedProposal(s.ProposalCreate):
    learnability: s.Learnability | None = None
    quarantine_reason: s.Text | None = None
    mismatch: list[s.Text] | None = None


class _ImportedMutation(s.MutationCreate):
    version: s.RecordRef | None = None
    rate_after: s.Rate | None = None
    accepted: bool | None = None
    error: s.Text | None = None
    quarantine_reason: s.Text | None = None


def _import_records(session: Session, doc: s.ArchiveDocument, skills: dict[str, Skill], versions: VersionMap) -> None:
    proposal_fields = set(_ImportedProposal.model_fields) - {"client_key"}
    for position, record in enumerate(doc.proposals, start=1):
        data = _parse(_ImportedProposal, record, "proposal", position, proposal_fields)
        data = data.model_copy(update={"client_key": _import_key(record)})
        if common.by_client_key(session, Proposal, data.client_key) is None:
            history = record.get("history") if isinstance(record.get("history"), list) else []
            proposal = Proposal(**data.model_dump(), history=history)
            proposal.skill = skills.get(record.get("skill") or "")
            session.add(proposal)
    mutation_fields = set(_ImportedMutation.model_fields) - {"client_key"}
    for position, record in enumerate(doc.mutations, start=1):
        data = _parse(_ImportedMutation, record, "mutation", position, mutation_fields)
        key = _import_key(record)
        parent = versions.get((data.skill, data.parent_version))
        if parent is None:
            raise common.Invalid(
                f"mutation record {position} names version {data.parent_version} of {data.skill!r}, "
                "which the document lacks"
            )
        if common.by_client_key(session, Mutation, key) is not None:
            continue
        produced = versions.get((data.skill, data.version or 0))
        session.add(
            Mutation(
                client_key=key,
                iteration=data.iteration,
                skill=skills[data.skill],
                parent_version=parent[0],
                heuristic=data.heuristic.value,
                payload=data.payload,
                version=produced[0] if produced else None,
                rate_before=data.rate_before,
                rate_after=data.rate_after,
                accepted=data.accepted,
                error=data.error,
                quarantine_reason=data.quarantine_reason,
            )
        )
    for position, record in enumerate(doc.iterations, start=1):
        data = _parse(s.IterationUpsert, record, "iteration", position, {"number", "phase", "status"})
        if session.scalar(select(Iteration).where(Iteration.number == data.number)) is None:
            session.add(Iteration(number=data.number, phase=data.phase.value, status=data.status.value))
    call_fields = set(s.FMCallCreate.model_fields) - {"client_key"}
    for position, record in enumerate(doc.fm_calls, start=1):
        data = _parse(s.FMCallCreate, record, "fm_call", position, call_fields)
        data = data.model_copy(update={"client_key": _import_key(record)})
        if common.by_client_key(session, FMCall, data.client_key) is None:
            session.add(FMCall(**data.model_dump()))
    for position, record in enumerate(doc.checkpoints, start=1):
        data = _parse(s.CheckpointCreate, record, "checkpoint", position, {"step", "location", "metadata"})
        exists = session.scalar(
            select(Checkpoint).where(Checkpoint.step == data.step, Checkpoint.location == data.location)
        )
        if exists is None:
            session.add(Checkpoint(step=data.step, location=data.location, meta=data.metadata))
    for position, record in enumerate(doc.runs, start=1):
        data = _parse(
            s.RunCreate,
            {**record, "client_key": _import_key(record)} if isinstance(record, dict) else record,
            "run",
            position,
            {"client_key", "name", "config"},
        )
        if common.by_client_key(session, Run, data.client_key) is None:
            status = record.get("status") if record.get("status") in {m.value for m in s.RunStatus} else "completed"
            session.add(Run(client_key=data.client_key, name=data.name, config=data.config, status=status))
    session.flush()
    _import_evaluations(session, doc)
    _import_analyses(session, doc)


def _import_evaluations(session: Session, doc: s.ArchiveDocument) -> None:
    """Evaluations, scored again when the document is older than Table 1's score."""
    old = doc.format_version < s.SCORE_FORMAT_VERSION
    _import_run_records(
        session,
        doc,
        doc.evaluations,
        ev.EvaluationCreate,
        Evaluation,
        "evaluation",
        _rescored if old else (lambda record: record),
    )


def _import_analyses(session: Session, doc: s.ArchiveDocument) -> None:
    _import_run_records(session, doc, doc.analyses, ev.AnalysisCreate, Analysis, "analysis", lambda record: record)


def _import_run_records(session: Session, doc: s.ArchiveDocument, records, schema, model, kind: str, prepare) -> None:
    """Records of a run keep their client key; their run is matched by the run's client key
    (the exporting archive's run ids mean nothing here)."""
    runs = {r.get("id"): r.get("client_key") for r in doc.runs if isinstance(r, dict)}
    fields = set(schema.model_fields) - {"client_key", "run_id"}
    for position, record in enumerate(records, start=1):
        data = _parse(schema, prepare(record), kind, position, fields)
        key = _import_key(record)
        if common.by_client_key(session, model, key) is not None:
            continue
        run = common.by_client_key(session, Run, runs.get(record.get("run_id")))
        session.add(
            model(**data.model_dump(exclude={"client_key", "run_id"}), client_key=key, run_id=run.id if run else None)
        )


def _rescored(record: Any) -> Any:
    """An evaluation exported before Table 1's score, scored again from its rates (a record
    whose rates cannot be read is left as it is, for :func:`_parse` to name)."""
    try:
        rates = [float(m["rate"]) for m in record["milestones"]]
    except (TypeError, KeyError, ValueError):
        return record
    return {**record, "score": benchmark_score(rates), "score_unfloored": geometric_mean_score(rates)}
