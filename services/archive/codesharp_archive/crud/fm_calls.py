"""The FM calls of a run: every request and answer, for audit and replay."""

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.schemas import archive as s
from codesharp_archive.crud.common import as_utc, bump_revision, by_client_key, keyset_page
from codesharp_archive.models import (
    FMCall,
)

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
    query = select(FMCall)
    if role is not None:
        query = query.where(FMCall.role == role)
    return keyset_page(session, query, FMCall.id, cursor, limit, fm_call_public)
