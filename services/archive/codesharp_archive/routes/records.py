"""Proposals, mutations, iterations, FM calls, runs, checkpoints and evaluations."""

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response

from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev
from codesharp_archive.crud import fm_calls as fm_rows
from codesharp_archive.crud import records as record_rows
from codesharp_archive.crud import runs as run_rows
from codesharp_archive.routes.deps import DEFAULT_LIMIT, Cursor, Limit, StoreDep, Writer, created

router = APIRouter(prefix="/v1")
RecordId = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.get("/proposals", response_model=s.Page[s.ProposalPublic], tags=["proposals"])
def list_proposals(
    store: StoreDep,
    status: s.ProposalStatus | None = None,
    iteration: Annotated[int | None, Query(ge=0, le=2**31 - 1)] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
    order: Annotated[s.Order, Query(description="asc: oldest first; desc: newest first")] = s.Order.asc,
):
    """Every skill proposal with its stage history; filter by status or iteration."""
    return store.read(
        record_rows.list_proposals, status=status, iteration=iteration, cursor=cursor, limit=limit, order=order
    )


@router.post("/proposals", response_model=s.ProposalPublic, status_code=201, dependencies=Writer, tags=["proposals"])
def create_proposal(store: StoreDep, response: Response, body: s.ProposalCreate):
    """Record a skill proposal (201); a retry under the same ``client_key`` answers 200 with
    the proposal recorded first."""
    return created(response, *store.write(record_rows.create_proposal, body))


@router.patch("/proposals/{proposal_id}", response_model=s.ProposalPublic, dependencies=Writer, tags=["proposals"])
def update_proposal(store: StoreDep, response: Response, proposal_id: RecordId, body: s.ProposalUpdate):
    """Move a proposal to its next stage (the change is appended to its history)."""
    return store.write(record_rows.update_proposal, proposal_id, body)


@router.get("/mutations", response_model=s.Page[s.MutationPublic], tags=["mutations"])
def list_mutations(
    store: StoreDep,
    skill: Annotated[str | None, Query(max_length=80)] = None,
    iteration: Annotated[int | None, Query(ge=0, le=2**31 - 1)] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
):
    """Every mutation with its zero-shot comparison; filter by skill or iteration."""
    return store.read(record_rows.list_mutations, skill=skill, iteration=iteration, cursor=cursor, limit=limit)


@router.post("/mutations", response_model=s.MutationPublic, status_code=201, dependencies=Writer, tags=["mutations"])
def create_mutation(store: StoreDep, response: Response, body: s.MutationCreate):
    """Record a mutation of a skill version (201); a retry under the same ``client_key``
    answers 200 with the mutation recorded first."""
    return created(response, *store.write(record_rows.create_mutation, body))


@router.patch("/mutations/{mutation_id}", response_model=s.MutationPublic, dependencies=Writer, tags=["mutations"])
def update_mutation(store: StoreDep, mutation_id: RecordId, body: s.MutationUpdate):
    """Set a mutation's outcome: its new version, its zero-shot rates, whether it was
    accepted."""
    return store.write(record_rows.update_mutation, mutation_id, body)


@router.get("/iterations", response_model=s.Page[s.IterationPublic], tags=["iterations"])
def list_iterations(store: StoreDep, cursor: Cursor = None, limit: Limit = DEFAULT_LIMIT):
    """The loop's iterations in number order, each with its phase and status."""
    return store.read(run_rows.list_iterations, cursor=cursor, limit=limit)


@router.post("/iterations", response_model=s.IterationPublic, status_code=201, dependencies=Writer, tags=["iterations"])
def upsert_iteration(store: StoreDep, response: Response, body: s.IterationUpsert):
    """Start iteration ``number`` or move it to a new phase or status."""
    return created(response, *store.write(run_rows.upsert_iteration, body))


@router.get("/fm-calls", response_model=s.Page[s.FMCallPublic], tags=["fm-calls"])
def list_fm_calls(
    store: StoreDep,
    role: Annotated[str | None, Query(max_length=40)] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
):
    """Every recorded FM request and answer, oldest first; filter by role (proposer,
    implementor, judge, mutator, planner)."""
    return store.read(fm_rows.list_fm_calls, role=role, cursor=cursor, limit=limit)


@router.post("/fm-calls", response_model=s.FMCallPublic, status_code=201, dependencies=Writer, tags=["fm-calls"])
def create_fm_call(store: StoreDep, response: Response, body: s.FMCallCreate):
    """Record an FM request and its answer (201); a retry under the same ``client_key``
    answers 200 with the call recorded first."""
    return created(response, *store.write(fm_rows.create_fm_call, body))


@router.get("/runs", response_model=list[s.RunPublic], tags=["runs"])
def list_runs(store: StoreDep):
    """Every run recorded in this archive, oldest first, with its configuration and status."""
    return store.read(run_rows.list_runs)


@router.post("/runs", response_model=s.RunPublic, status_code=201, dependencies=Writer, tags=["runs"])
def create_run(store: StoreDep, response: Response, body: s.RunCreate):
    """Record a run and its configuration (201); a retry under the same ``client_key``
    answers 200 with the run recorded first."""
    return created(response, *store.write(run_rows.create_run, body))


@router.patch("/runs/{run_id}", response_model=s.RunPublic, dependencies=Writer, tags=["runs"])
def update_run(store: StoreDep, response: Response, run_id: RecordId, body: s.RunUpdate):
    """Set a run's status (running, completed, failed)."""
    return store.write(run_rows.update_run, run_id, body)


@router.get("/checkpoints", response_model=s.Page[s.CheckpointPublic], tags=["checkpoints"])
def list_checkpoints(store: StoreDep, cursor: Cursor = None, limit: Limit = DEFAULT_LIMIT):
    """The learner's recorded checkpoints, oldest first."""
    return store.read(run_rows.list_checkpoints, cursor=cursor, limit=limit)


@router.get(
    "/checkpoints/latest",
    response_model=s.CheckpointPublic,
    tags=["checkpoints"],
    responses={404: {"description": "No checkpoint yet"}},
)
def latest_checkpoint(store: StoreDep):
    """The checkpoint at the highest learner step; 404 before the first."""
    return store.read(run_rows.latest_checkpoint)


@router.post(
    "/checkpoints", response_model=s.CheckpointPublic, status_code=201, dependencies=Writer, tags=["checkpoints"]
)
def create_checkpoint(store: StoreDep, response: Response, body: s.CheckpointCreate):
    """Record a learner checkpoint (201); the same step and location again answers 200 with
    the one recorded first."""
    return created(response, *store.write(run_rows.create_checkpoint, body))


@router.get("/evaluations", response_model=s.Page[ev.EvaluationPublic], tags=["evaluations"])
def list_evaluations(
    store: StoreDep,
    benchmark: Annotated[str | None, Query(max_length=40)] = None,
    run: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="Only this run's evaluations.")] = None,
    agent: Annotated[str | None, Query(max_length=200, description="Only this agent's (e.g. craftax-rewards).")] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
):
    """Benchmark evaluations (the agent, milestone rates with intervals, scores, the solver
    and its certificate), oldest first; filter by benchmark, run or agent."""
    return store.read(
        run_rows.list_evaluations, benchmark=benchmark, run_id=run, agent=agent, cursor=cursor, limit=limit
    )


@router.post(
    "/evaluations", response_model=ev.EvaluationPublic, status_code=201, dependencies=Writer, tags=["evaluations"]
)
def create_evaluation(store: StoreDep, response: Response, body: ev.EvaluationCreate):
    """Record a benchmark evaluation (201); a retry under the same ``client_key`` answers
    200 with the evaluation recorded first."""
    return created(response, *store.write(run_rows.create_evaluation, body))


@router.get("/analyses", response_model=s.Page[ev.AnalysisPublic], tags=["analyses"])
def list_analyses(
    store: StoreDep,
    kind: Annotated[str | None, Query(max_length=40, description="Only this kind, e.g. refinement.")] = None,
    run: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="Only this run's analyses.")] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
):
    """Analyses of runs that are not benchmark evaluations (the refinement gain), oldest first."""
    return store.read(run_rows.list_analyses, kind=kind, run_id=run, cursor=cursor, limit=limit)


@router.post("/analyses", response_model=ev.AnalysisPublic, status_code=201, dependencies=Writer, tags=["analyses"])
def create_analysis(store: StoreDep, response: Response, body: ev.AnalysisCreate):
    """Record an analysis of a run (201); a retry under the same ``client_key`` answers 200
    with the analysis recorded first."""
    return created(response, *store.write(run_rows.create_analysis, body))
