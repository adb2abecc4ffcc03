"""Dependencies shared by the routes."""

import functools
import zlib
from collections.abc import Callable, Iterable
from typing import Annotated, Any, TypeVar

from fastapi import Depends, HTTPException, Query, Request, Response
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from pydantic import TypeAdapter

from codesharp.clients.signing import SIGNATURE_HEADER
from codesharp.schemas.archive import MAX_PAGE_SIZE, VersionCreate
from codesharp_archive.crud import common
from codesharp_archive.crud.common import DEFAULT_PAGE_SIZE
from codesharp_archive.security import authenticated_write
from codesharp_archive.store import Store

T = TypeVar("T")
_bearer = HTTPBearer(auto_error=False, description="CODESHARP_ARCHIVE_TOKEN, for writes by hand")
_signature = APIKeyHeader(
    name=SIGNATURE_HEADER,
    auto_error=False,
    description="the typed client's signature of the write (codesharp.clients.signing)",
)


async def get_store(request: Request) -> Store:  # async: no worker thread for a lookup
    return request.app.state.store


def require_writer(
    request: Request,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    _signed: Annotated[str | None, Depends(_signature)],
) -> None:
    """Declares the two ways to write in the OpenAPI spec; the guard middleware already
    checked the one the request used, and said so."""
    if request.app.state.token is not None and not authenticated_write(request.scope):
        raise HTTPException(401, "this write needs a signature or 'Authorization: Bearer <token>'")


StoreDep = Annotated[Store, Depends(get_store)]
Writer = [Depends(require_writer)]
Cursor = Annotated[str | None, Query(max_length=200, description="next_cursor of the previous page")]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE_SIZE)]
DEFAULT_LIMIT = DEFAULT_PAGE_SIZE


def require_certificates(
    request: Request, versions: Iterable[VersionCreate], which: Callable[[VersionCreate], str] = lambda _version: ""
) -> None:
    """With ``require_key_id`` configured, every version must carry an artifact and a
    sandbox certificate under that key id (else 422, naming the version by ``which``)."""
    key_id = request.app.state.required_key_id
    if not key_id:
        return
    for version in versions:
        if not (version.certificate.startswith(f"{key_id}:") and version.artifact):
            raise common.Invalid(
                f"this archive accepts only versions with an artifact and a sandbox certificate under "
                f"key id {key_id}{which(version)}; check the code with the run's sandbox first"
            )


def created(response: Response, content: T, was_created: bool) -> T:
    """201 for a new record, 200 when an idempotent retry found the existing one."""
    response.status_code = 201 if was_created else 200
    return content


async def cached_json(
    request: Request, store: Store, model: Any, fn: Callable[..., Any], *args: Any, **kwargs: Any
) -> Response:
    """Answer a read from the revision-keyed cache, with an ETag (304 when unchanged): the
    answer of ``fn`` validated as ``model`` and rendered as JSON.

    The calling route is ``async``: a cached answer is served without a worker thread."""
    adapter = _adapter(model)
    return await cached_body(
        request, store, lambda data: adapter.dump_json(adapter.validate_python(data)), fn, *args, **kwargs
    )


async def cached_body(
    request: Request, store: Store, render: Callable[[Any], bytes], fn: Callable[..., Any], *args: Any, **kwargs: Any
) -> Response:
    """:func:`cached_json` for an answer that ``render`` turns into the JSON body.

    The cache key is what the answer depends on: the route and the validated parameters
    passed to ``fn`` (plain values; helpers such as the rendered-skill cache are not
    parameters), never the raw query, so parameters it ignores cannot fill the cache.
    An answer with artifacts (``artifacts=True``: several MiB a page) is rendered each
    time and not kept."""
    params = tuple(a for a in args if _plain(a)) + tuple(sorted((k, v) for k, v in kwargs.items() if _plain(v)))
    key = (request.url.path, fn.__qualname__, params)
    revision, body = await store.read_cached(key, render, fn, *args, keep=not kwargs.get("artifacts", False), **kwargs)
    etag = f'W/"{revision}-{zlib.crc32(repr(key).encode()):08x}"'
    if etag in request.headers.get("if-none-match", ""):
        return Response(status_code=304, headers={"ETag": etag})
    return Response(body, media_type="application/json", headers={"ETag": etag})


def _plain(value: Any) -> bool:
    return value is None or isinstance(value, str | int | float | bool)


@functools.cache
def _adapter(model: Any) -> TypeAdapter:
    return TypeAdapter(model)
