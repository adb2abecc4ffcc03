"""Health, readiness, export and import."""

from typing import Annotated

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text

from codesharp.schemas import archive as s
from codesharp_archive import transfer
from codesharp_archive.crud import common
from codesharp_archive.migrate import is_current
from codesharp_archive.routes.deps import StoreDep, Writer, require_certificates

router = APIRouter(tags=["system"])


@router.get("/healthz", response_model=s.Health)
def healthz():
    """The process is up (does not touch the database)."""
    return {"status": "ok"}


@router.get("/v1/identity", response_model=s.IdentityProof)
def identity(request: Request, challenge: Annotated[str, Query(min_length=16, max_length=128, pattern=r"^[0-9a-f]+$")]):
    """Proof that this service holds the run's write token, without anyone sending it: the
    typed client asks with a fresh random challenge on every new connection, before it
    sends the token on it (:mod:`codesharp.clients.identity`)."""
    token = request.app.state.token
    return {"proof": s.identity_proof(token, challenge) if token else None}


@router.get("/readyz", response_model=s.Health, responses={503: {"description": "Not ready"}})
def readyz(request: Request, store: StoreDep):
    """The database answers and its schema is at the newest migration."""
    try:
        with request.app.state.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        if not is_current(request.app.state.engine):
            return JSONResponse({"status": "database schema is not migrated"}, status_code=503)
        return {"status": "ready", "revision": store.read(common.revision)}
    except Exception as exc:  # noqa: BLE001 - readiness reports any failure
        return JSONResponse({"status": f"database unavailable: {type(exc).__name__}"}, status_code=503)


@router.get("/v1/export", response_model=s.ArchiveDocument)
def export(store: StoreDep):
    """The whole archive as one JSON document (``codesharp archive import`` reads it)."""
    return store.read(transfer.export_archive)


@router.post("/v1/import", response_model=s.ImportResult, dependencies=Writer)
def import_(request: Request, store: StoreDep, doc: Annotated[s.ArchiveDocument, Body()]):
    """Merge an exported archive into this one (idempotent, one transaction)."""
    for skill in doc.skills:
        require_certificates(
            request, skill.versions, lambda v, name=skill.name: f" (version {v.number} of {name} has none)"
        )
    return store.write(transfer.import_archive, doc)
