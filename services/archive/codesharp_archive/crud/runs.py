"""Runs and what they record: iterations, checkpoints, evaluations and analyses
(idempotent by client key; each write bumps the archive revision)."""

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev
from codesharp_archive.crud.common import Invalid, NotFound, bump_revision, by_client_key, keyset_page, revision
from codesharp_archive.models import (
    Analysis,
    Checkpoint,
    Evaluation,
    Iteration,
    Run,
    utcnow,
)

# ---------------------------------------------------------------------- iterations


def upsert_iteration(session: Session, data: s.IterationUpsert) -> tuple[s.IterationPublic, bool]:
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
    return s.IterationPublic.model_validate(it), created


def list_iterations(session: Session, *, cursor: str | None, limit: int) -> dict[str, Any]:
    """One page of the loop's iterations in number order, with the cursor of the next page."""
    return keyset_page(session, select(Iteration), Iteration.number, cursor, limit, s.IterationPublic.model_validate)


# ------------------------------------------------------------ runs and checkpoints


def create_run(session: Session, data: s.RunCreate) -> tuple[s.RunPublic, bool]:
    """Record a run (status running). Returns (run, created): the one recorded before under
    the same client key when this write is a retry."""
    bump_revision(session)
    if (existing := by_client_key(session, Run, data.client_key)) is not None:
        return s.RunPublic.model_validate(existing), False
    run = Run(client_key=data.client_key, name=data.name, config=data.config, status="running")
    session.add(run)
    session.flush()
    return s.RunPublic.model_validate(run), True


def update_run(session: Session, run_id: int, data: s.RunUpdate) -> s.RunPublic:
    """Set run ``run_id``'s status; NotFound (404) for an unknown id."""
    bump_revision(session)
    run = session.get(Run, run_id)
    if run is None:
        raise NotFound(f"no run {run_id}; GET /v1/runs lists them")
    run.status = data.status.value
    run.updated_at = utcnow()
    session.flush()
    return s.RunPublic.model_validate(run)


def list_runs(session: Session) -> list[s.RunPublic]:
    """Every recorded run, oldest first."""
    return [s.RunPublic.model_validate(r) for r in session.scalars(select(Run).order_by(Run.id))]


def create_checkpoint(session: Session, data: s.CheckpointCreate) -> tuple[s.CheckpointPublic, bool]:
    """Record a learner checkpoint. Returns (checkpoint, created): the one recorded before
    at the same step and location when this write is a retry."""
    bump_revision(session)
    existing = session.scalar(
        select(Checkpoint).where(Checkpoint.step == data.step, Checkpoint.location == data.location)
    )
    if existing is not None:
        return s.CheckpointPublic.model_validate(existing), False
    checkpoint = Checkpoint(step=data.step, location=data.location, meta=data.metadata)
    session.add(checkpoint)
    session.flush()
    return s.CheckpointPublic.model_validate(checkpoint), True


def list_checkpoints(session: Session, *, cursor: str | None, limit: int) -> dict[str, Any]:
    """One page of the recorded checkpoints, oldest first, with the cursor of the next page."""
    return keyset_page(session, select(Checkpoint), Checkpoint.id, cursor, limit, s.CheckpointPublic.model_validate)


def latest_checkpoint(session: Session) -> s.CheckpointPublic:
    """The checkpoint at the highest step (the last recorded among equals); NotFound (404)
    before the first."""
    checkpoint = session.scalar(select(Checkpoint).order_by(Checkpoint.step.desc(), Checkpoint.id.desc()))
    if checkpoint is None:
        raise NotFound("no checkpoint recorded yet")
    return s.CheckpointPublic.model_validate(checkpoint)


# ---------------------------------------------------------------------- evaluations


def create_evaluation(session: Session, data: ev.EvaluationCreate) -> tuple[ev.EvaluationPublic, bool]:
    """Record a benchmark evaluation; the archive revision it was made against is the one
    the client read (``archive_revision``), or this write's when it sends none."""
    return _create_run_record(
        session,
        Evaluation,
        data,
        ev.EvaluationPublic.model_validate,
        lambda: {"archive_revision": data.archive_revision or revision(session)},
    )


def _create_run_record(session: Session, model, data, public, extra=dict) -> tuple[Any, bool]:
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
    query = select(model)
    for column, value in filters.items():
        if value is not None:
            query = query.where(getattr(model, column) == value)
    return keyset_page(session, query, model.id, cursor, limit, public)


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
        ev.EvaluationPublic.model_validate,
    )


# ------------------------------------------------------------------------ analyses


def create_analysis(session: Session, data: ev.AnalysisCreate) -> tuple[ev.AnalysisPublic, bool]:
    """Record an analysis of a run (idempotent by client key)."""
    return _create_run_record(session, Analysis, data, ev.AnalysisPublic.model_validate)


def list_analyses(
    session: Session, *, kind: str | None, run_id: int | None, cursor: str | None, limit: int
) -> dict[str, Any]:
    return _listed(session, Analysis, {"kind": kind, "run_id": run_id}, cursor, limit, ev.AnalysisPublic.model_validate)
