"""The FM calls of a run: every request and answer, for audit and replay."""

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.schemas import archive as s
from codesharp_archive.crud.common import bump_revision, by_client_key, keyset_page
from codesharp_archive.models import (
    FMCall,
)

# ------------------------------------------------------------------------ FM calls


def create_fm_call(session: Session, data: s.FMCallCreate) -> tuple[s.FMCallPublic, bool]:
    """Record one FM request and its answer. Returns (call, created): the one recorded
    before under the same client key when this write is a retry."""
    bump_revision(session)
    if (existing := by_client_key(session, FMCall, data.client_key)) is not None:
        return s.FMCallPublic.model_validate(existing), False
    call = FMCall(**data.model_dump())
    session.add(call)
    session.flush()
    return s.FMCallPublic.model_validate(call), True


def list_fm_calls(session: Session, *, role: str | None, cursor: str | None, limit: int) -> dict[str, Any]:
    """One page of the recorded FM calls (of one role, if given), oldest first, with the
    cursor of the next page."""
    query = select(FMCall)
    if role is not None:
        query = query.where(FMCall.role == role)
    return keyset_page(session, query, FMCall.id, cursor, limit, s.FMCallPublic.model_validate)
