"""Runs and what they record: iterations, checkpoints, evaluations and analyses
(idempotent by client key; each write bumps the archive revision)."""

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev
from codesharp_archive.crud.common import Invalid, NotFound, as_utc, bump_revision, by_client_key, keyset_page, revision
from codesharp_archive.models import (
    Analysis,
    Checkpoint,
    Evaluation,
    Iteration,
    Run,
    utcnow,
)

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
    return keyset_page(session, select(Iteration), Iteration.number, cursor, limit, iteration_public)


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
    return keyset_page(session, select(Checkpoint), Checkpoint.id, cursor, limit, checkpoint_public)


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


def create_evaluation(session: Session, data: ev.EvaluationCreate) -> tuple[dict[str, Any], bool]:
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
        evaluation_public,
    )


# ------------------------------------------------------------------------ analyses

_ANALYSIS_FIELDS = ("id", "client_key", "run_id", "kind", "checkpoint_step", "env_step", "payload")


def analysis_public(a: Analysis) -> dict[str, Any]:
    return {**{name: getattr(a, name) for name in _ANALYSIS_FIELDS}, "created_at": as_utc(a.created_at)}


def create_analysis(session: Session, data: ev.AnalysisCreate) -> tuple[dict[str, Any], bool]:
    """Record an analysis of a run (idempotent by client key)."""
    return _create_run_record(session, Analysis, data, analysis_public)


def list_analyses(
    session: Session, *, kind: str | None, run_id: int | None, cursor: str | None, limit: int
) -> dict[str, Any]:
    return _listed(session, Analysis, {"kind": kind, "run_id": run_id}, cursor, limit, analysis_public)
