"""Proposals and mutations: what the discovery and refinement phases tried, and how each
attempt ended (idempotent by client key; each write bumps the archive revision)."""

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.schemas import archive as s
from codesharp_archive.crud.common import NotFound, bump_revision, by_client_key, history_entry, keyset_page
from codesharp_archive.crud.skills import skill_by_name, version_by_number
from codesharp_archive.models import (
    Mutation,
    Proposal,
)

# ----------------------------------------------------------------------- proposals


def _without_time(entry: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in entry.items() if k != "at"}


def create_proposal(session: Session, data: s.ProposalCreate) -> tuple[s.ProposalPublic, bool]:
    """Record a proposal with its first status in its history. Returns (proposal, created):
    the one recorded before under the same client key, unchanged, when this write is a
    retry."""
    bump_revision(session)
    if (existing := by_client_key(session, Proposal, data.client_key)) is not None:
        return s.ProposalPublic.model_validate(existing), False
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
        history=[history_entry(data.status.value, error=data.error, reason=data.reason)],
    )
    session.add(proposal)
    session.flush()
    return s.ProposalPublic.model_validate(proposal), True


def update_proposal(session: Session, proposal_id: int, data: s.ProposalUpdate) -> s.ProposalPublic:
    """Apply the fields ``data`` sets to proposal ``proposal_id`` (linking the accepted
    skill by name); a new status joins its history unless it repeats the last entry (a
    retried write). NotFound (404) for an unknown id."""
    bump_revision(session)
    proposal = session.get(Proposal, proposal_id)
    if proposal is None:
        raise NotFound(f"no proposal {proposal_id}; GET /v1/proposals lists them")
    changes = data.model_dump(exclude_unset=True, exclude={"skill"})
    if data.skill is not None:
        proposal.skill = skill_by_name(session, data.skill)
    for field, value in changes.items():
        setattr(proposal, field, value.value if isinstance(value, s.ProposalStatus) else value)
    if data.status is not None:
        entry = history_entry(
            data.status.value, error=data.error, reason=data.reason, learnability_rate=data.learnability_rate
        )
        if not proposal.history or _without_time(proposal.history[-1]) != _without_time(entry):  # a retry adds nothing
            proposal.history = [*proposal.history, entry]
    session.flush()
    return s.ProposalPublic.model_validate(proposal)


def list_proposals(
    session: Session,
    *,
    status: s.ProposalStatus | None,
    iteration: int | None,
    cursor: str | None,
    limit: int,
    order: s.Order = s.Order.asc,
) -> dict[str, Any]:
    """One page of proposals, filtered by status and iteration, in id order (``order``),
    with the cursor of the next page."""
    query = select(Proposal)
    if status is not None:
        query = query.where(Proposal.status == status.value)
    if iteration is not None:
        query = query.where(Proposal.iteration == iteration)
    return keyset_page(
        session, query, Proposal.id, cursor, limit, s.ProposalPublic.model_validate, newest_first=order == s.Order.desc
    )


# ----------------------------------------------------------------------- mutations


def create_mutation(session: Session, data: s.MutationCreate) -> tuple[s.MutationPublic, bool]:
    """Record a mutation of version ``data.parent_version`` of skill ``data.skill``. Returns
    (mutation, created): the one recorded before under the same client key when this
    write is a retry."""
    bump_revision(session)
    if (existing := by_client_key(session, Mutation, data.client_key)) is not None:
        return s.MutationPublic.model_validate(existing), False
    skill = skill_by_name(session, data.skill)
    mutation = Mutation(
        client_key=data.client_key,
        iteration=data.iteration,
        skill=skill,
        parent_version=version_by_number(session, skill, data.parent_version),
        heuristic=data.heuristic.value,
        payload=data.payload,
        rate_before=data.rate_before,
    )
    session.add(mutation)
    session.flush()
    return s.MutationPublic.model_validate(mutation), True


def update_mutation(session: Session, mutation_id: int, data: s.MutationUpdate) -> s.MutationPublic:
    """Apply the fields ``data`` sets to mutation ``mutation_id`` (its resulting version by
    number, its verdict, its rates); NotFound (404) for an unknown id."""
    bump_revision(session)
    mutation = session.get(Mutation, mutation_id)
    if mutation is None:
        raise NotFound(f"no mutation {mutation_id}; GET /v1/mutations lists them")
    changes = data.model_dump(exclude_unset=True, exclude={"version"})
    if data.version is not None:
        mutation.version = version_by_number(session, mutation.skill, data.version)
    for field, value in changes.items():
        setattr(mutation, field, value)
    session.flush()
    return s.MutationPublic.model_validate(mutation)


def list_mutations(
    session: Session, *, skill: str | None, iteration: int | None, cursor: str | None, limit: int
) -> dict[str, Any]:
    """One page of mutations, filtered by skill name and iteration, oldest first, with the
    cursor of the next page."""
    query = select(Mutation)
    if skill is not None:
        query = query.where(Mutation.skill_id == skill_by_name(session, skill).id)
    if iteration is not None:
        query = query.where(Mutation.iteration == iteration)
    return keyset_page(session, query, Mutation.id, cursor, limit, s.MutationPublic.model_validate)
