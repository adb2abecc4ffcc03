"""Skills, their versions, success rates, embeddings and the skill graph."""

from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response

from codesharp.schemas import archive as s
from codesharp_archive.crud import skill_page
from codesharp_archive.crud import skills as skill_rows
from codesharp_archive.routes.deps import (
    DEFAULT_LIMIT,
    Cursor,
    Limit,
    StoreDep,
    Writer,
    cached_body,
    cached_json,
    created,
    require_certificates,
)

router = APIRouter(prefix="/v1", tags=["skills"])
Name = Annotated[str, Path(max_length=80, description="Skill name")]
NOT_FOUND = {404: {"description": "No such skill"}}
Artifacts = Annotated[
    bool, Query(description="Include each version's exported artifact (large; what the learner loads)")
]


@router.get("/skills", response_model=s.SkillPage)
async def list_skills(
    request: Request,
    store: StoreDep,
    category: Annotated[str | None, Query(max_length=80)] = None,
    iteration: Annotated[int | None, Query(ge=0, le=2**31 - 1, description="Created in this iteration")] = None,
    max_iteration: Annotated[int | None, Query(ge=0, le=2**31 - 1, description="Created up to this iteration")] = None,
    cursor: Cursor = None,
    limit: Limit = DEFAULT_LIMIT,
    artifacts: Artifacts = False,
):
    """Skills ordered by index, each with its elite version; page with ``next_cursor``."""
    return await cached_body(
        request,
        store,
        bytes,
        skill_page.skill_page_json,
        request.app.state.rendered_skills,
        category=category,
        iteration=iteration,
        max_iteration=max_iteration,
        cursor=cursor,
        limit=limit,
        artifacts=artifacts,
    )


@router.post("/skills", response_model=s.SkillPublic, status_code=201, dependencies=Writer)
def create_skill(request: Request, store: StoreDep, response: Response, body: s.SkillCreate):
    """Add a skill with its first version; resending the same code returns it (200)."""
    require_certificates(request, [body.version])
    return created(response, *store.write(skill_rows.create_skill, body))


@router.get("/skills/{name}", response_model=s.SkillPublic, responses=NOT_FOUND)
def get_skill(store: StoreDep, response: Response, name: Name, artifacts: Artifacts = False):
    """One skill with its elite version; ``artifacts=true`` adds the elite's sandbox
    artifact."""
    return store.read(skill_rows.get_skill, name, artifacts)


@router.get("/skills/{name}/versions", response_model=list[s.VersionPublic], responses=NOT_FOUND)
async def list_versions(request: Request, store: StoreDep, name: Name, artifacts: Artifacts = False):
    """Every version of the skill, oldest first."""
    return await cached_json(request, store, list[s.VersionPublic], skill_rows.list_versions, name, artifacts=artifacts)


@router.post("/skills/{name}/versions", response_model=s.VersionPublic, status_code=201, dependencies=Writer)
def add_version(request: Request, store: StoreDep, response: Response, name: Name, body: s.VersionCreate):
    """Add a version; resending the same code returns the existing version (200)."""
    require_certificates(request, [body])
    return created(response, *store.write(skill_rows.add_version, name, body))


@router.put(
    "/skills/{name}/versions/{number}/quarantine",
    response_model=s.VersionPublic,
    dependencies=Writer,
    responses=NOT_FOUND,
)
def quarantine_version(
    store: StoreDep, name: Name, number: Annotated[int, Path(ge=1, le=2**31 - 1)], body: s.QuarantinePut
):
    """Take a version out of training (it failed to load, or produced invalid rewards); the
    first reason given is kept, so a retried or repeated report changes nothing."""
    return store.write(skill_rows.quarantine_version, name, number, body.reason)


@router.put("/skills/{name}/elite", response_model=s.SkillPublic, dependencies=Writer)
def set_elite(store: StoreDep, name: Name, body: s.ElitePut):
    """Make a version the elite (what the learner trains on)."""
    return store.write(skill_rows.set_elite, name, body.version)


@router.get("/skills/{name}/success-rates", response_model=s.Page[s.SuccessRatePublic], responses=NOT_FOUND)
def list_success_rates(store: StoreDep, name: Name, cursor: Cursor = None, limit: Limit = DEFAULT_LIMIT):
    """The success-rate history of the skill, oldest first."""
    return store.read(skill_rows.list_success_rates, name, cursor=cursor, limit=limit)


@router.post("/success-rates", status_code=201, dependencies=Writer)
def record_success_rates(store: StoreDep, body: s.SuccessRateBatch) -> dict[str, int]:
    """Append success-rate observations for many skills at once (the learner's report)."""
    return {"recorded": store.write(skill_rows.record_success_rates, body.rates)}


@router.put("/skills/{name}/embedding", response_model=s.EmbeddingPublic, dependencies=Writer)
def put_embedding(store: StoreDep, name: Name, body: s.EmbeddingIn):
    """Store the text embedding of the skill's name (one per skill)."""
    return store.write(skill_rows.put_embedding, name, body)


@router.get("/skills/{name}/embedding", response_model=s.EmbeddingPublic, responses=NOT_FOUND)
def get_embedding(store: StoreDep, name: Name):
    """The stored text embedding of the skill's name; 404 before one is stored."""
    return store.read(skill_rows.get_embedding, name)


@router.get("/embeddings", response_model=list[s.EmbeddingPublic])
def list_embeddings(store: StoreDep):
    """Every stored skill embedding, in index order."""
    return store.read(skill_rows.list_embeddings)


@router.get("/graph", response_model=s.Graph)
async def graph(request: Request, store: StoreDep):
    """The skill DAG over elite versions, each node with its complexity C(σ) (§3.3)."""
    return await cached_json(request, store, s.Graph, skill_rows.graph)
