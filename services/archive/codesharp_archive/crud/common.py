"""What every part of the archive's data layer shares: the errors a request gets, the
archive revision, cursors and keyset paging, and idempotent records by client key."""

import base64
import binascii
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from codesharp_archive.models import (
    ArchiveMeta,
    utcnow,
)

DEFAULT_PAGE_SIZE = 100


class ArchiveError(Exception):
    status_code = 400

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class NotFound(ArchiveError):
    status_code = 404


class Conflict(ArchiveError):
    status_code = 409


class Invalid(ArchiveError):
    status_code = 422


# ------------------------------------------------------------------- revision, time


def bump_revision(session: Session) -> None:
    """Start a write: take the meta row's lock and advance the revision."""
    session.execute(update(ArchiveMeta).where(ArchiveMeta.id == 1).values(revision=ArchiveMeta.revision + 1))


REVISION = select(ArchiveMeta.revision).where(ArchiveMeta.id == 1)  # the archive's one meta row


def revision(session: Session) -> int:
    return session.scalar(REVISION) or 0


def as_utc(moment: datetime | None) -> datetime | None:
    if moment is None or moment.tzinfo is not None:
        return moment
    return moment.replace(tzinfo=UTC)


# ------------------------------------------------------------------------- cursors


def encode_cursor(position: int) -> str:
    return base64.urlsafe_b64encode(orjson.dumps({"after": position})).decode().rstrip("=")


class BadCursor(ArchiveError):
    """A list cursor that no page of this archive gave (400)."""


def decode_cursor(cursor: str | None) -> int | None:
    """The position a ``next_cursor`` stands for: a 64-bit integer (a row's index or id)."""
    if not cursor:
        return None
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        value = orjson.loads(base64.urlsafe_b64decode(padded.encode()))["after"]
    except (binascii.Error, ValueError, KeyError, TypeError, orjson.JSONDecodeError):
        value = None
    if isinstance(value, bool) or not isinstance(value, int) or not -(2**63) <= value < 2**63:
        raise BadCursor("invalid cursor: pass back the next_cursor of the previous page unchanged")
    return value


def keyset_page(
    session: Session,
    query,
    key,
    cursor: str | None,
    limit: int,
    item: Callable[[Any], Any],
    *,
    newest_first: bool = False,
    rows: bool = False,
) -> dict[str, Any]:
    """One page, ``{"items", "next_cursor"}``, of ``query`` in the order of the column ``key``
    (descending when ``newest_first``), after the position a previous page's ``next_cursor``
    names. ``item`` renders each ORM object, or with ``rows`` each result row, whose first
    entity carries ``key``."""
    query = query.order_by(key.desc() if newest_first else key).limit(limit + 1)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(key < after if newest_first else key > after)
    found = list(session.execute(query).all()) if rows else list(session.scalars(query).unique())
    next_cursor = None
    if len(found) > limit:
        found = found[:limit]
        last = found[-1][0] if rows else found[-1]
        next_cursor = encode_cursor(getattr(last, key.key))
    return {"items": [item(found_row) for found_row in found], "next_cursor": next_cursor}


def by_client_key(session: Session, model, key: str | None):
    """The row of ``model`` written under client key ``key`` (the idempotency key of a
    retried write); None when there is none or ``key`` is None."""
    if key is None:
        return None
    return session.scalar(select(model).where(model.client_key == key))


def history_entry(status: str, **details: Any) -> dict[str, Any]:
    """One step of a proposal's history: its status, when, and the details that are set."""
    entry = {"status": status, "at": utcnow().isoformat()}
    entry.update({k: v for k, v in details.items() if v is not None})
    return entry
