"""Write authentication and body-size limits, enforced before any route sees the request.

This is a plain ASGI middleware, so that a write without a valid signature or the bearer
token is refused before any route parses it, and an oversize body is refused before it is
buffered whole. A signed write (:mod:`codesharp.clients.signing`: what our own components
send) is checked against its body, its timestamp and the nonces already seen
(:class:`NonceLedger`); the bearer token is for people calling the API by hand.

A signed write's nonce is recorded in the write's own transaction (:meth:`Store.write
<codesharp_archive.store.Store.write>`, before the route's changes), so a write and the
record that it happened commit together or not at all; a signed request that wrote nothing
(refused, invalid) has its nonce recorded before its answer is sent.
"""

import hmac
import logging
import time
from contextvars import ContextVar
from dataclasses import dataclass

import anyio
import orjson
from sqlalchemy import delete
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from starlette.exceptions import HTTPException

from codesharp.clients.signing import SIGNATURE_HEADER, WINDOW_S, WRITE_METHODS, SignatureError, signing_key, verify
from codesharp_archive.crud.common import ArchiveError
from codesharp_archive.models import SeenNonce

_log = logging.getLogger(__name__)

_SIGNATURE = SIGNATURE_HEADER.lower().encode("latin-1")


async def _send_json(send, status: int, detail: str, headers: list[tuple[bytes, bytes]] = ()) -> None:
    body = orjson.dumps({"detail": detail})
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *headers],
        }
    )
    await send({"type": "http.response.body", "body": body})


_AUTHENTICATED = "codesharp.write_authenticated"


def authenticated_write(scope) -> bool:
    """Whether the guard checked this request's signature or bearer token and let it pass."""
    return bool((scope.get("extensions") or {}).get(_AUTHENTICATED))


def token_matches(header: str | None, token: str) -> bool:
    """Whether ``header`` (an Authorization header) is ``Bearer <token>``, compared in
    constant time."""
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[len("Bearer ") :].encode(), token.encode())


REPLAYED = "this signed write was sent before (its nonce is used): a replayed request is refused"


class Replayed(ArchiveError):
    """A signed write whose nonce was recorded before (401)."""

    status_code = 401


@dataclass
class PendingNonce:
    """The nonce of the signed write being served, until a transaction records it."""

    nonce: str
    signed_at: int
    recorded: bool = False


PENDING_NONCE: ContextVar[PendingNonce | None] = ContextVar("codesharp_pending_nonce", default=None)
"""The signed write this request is, set by the guard for the route's call (worker threads
get a copy of the context, holding the same :class:`PendingNonce`)."""


class NonceLedger:
    """The nonces of the signed writes whose timestamps are still inside the window, in the
    database (so every server process of one archive refuses a replay)."""

    def __init__(self, window_s: float = WINDOW_S):
        self.window_s = window_s
        self._writes = 0

    def record(self, session, pending: PendingNonce) -> None:
        """Add ``pending``'s nonce to the write transaction of ``session`` (now, before the
        write's own changes); :class:`Replayed` when it is recorded already. Every 256th
        call also forgets the nonces no valid signature can carry any more."""
        self._writes += 1
        if self._writes % 256 == 1:
            session.execute(delete(SeenNonce).where(SeenNonce.signed_at < time.time() - 2 * self.window_s))
        session.add(SeenNonce(nonce=pending.nonce, signed_at=pending.signed_at))
        try:
            session.flush()
        except IntegrityError:
            raise Replayed(REPLAYED) from None

    async def record_unwritten(self, store, pending: PendingNonce) -> None:
        """Record the nonce of a signed request that wrote nothing (refused or invalid), so
        it cannot be sent again either; a failure here is logged, the answer still sent."""
        if pending.recorded:
            return
        token = PENDING_NONCE.set(pending)
        try:
            await anyio.to_thread.run_sync(store.write, lambda _session: None)
        except Replayed:
            pass
        except SQLAlchemyError as error:
            _log.warning("the nonce of a signed request that wrote nothing was not recorded: %s", error)
        finally:
            PENDING_NONCE.reset(token)


def _no_sniffing(send):
    """``send`` with ``X-Content-Type-Options: nosniff`` on every answer: a browser takes
    each answer as the type it names, never guesses one (a JSON answer is not a page)."""

    async def sending(message):
        if message["type"] == "http.response.start":
            message = {**message, "headers": [*message.get("headers", []), (b"x-content-type-options", b"nosniff")]}
        await send(message)

    return sending


class GuardMiddleware:
    """Checks every write's signature (or, by hand, the bearer token) and caps request bodies."""

    def __init__(
        self,
        app,
        *,
        token: str | None,
        bearer: bool = False,
        max_body: int,
        max_import_body: int,
        store,
    ):
        self.app = app
        self.store = store
        self.token = token
        self.bearer = bearer
        self.key = signing_key(token) if token is not None else None
        self.nonces: NonceLedger = store.nonces
        self.max_body = max_body
        self.max_import_body = max_import_body

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        send = _no_sniffing(send)
        if sum(name == b"host" for name, _ in scope["headers"]) > 1:
            return await _send_json(send, 400, "more than one Host header: send exactly one")
        if scope["method"] not in WRITE_METHODS:
            return await self._guard(scope, receive, send)
        with self.store.writing():
            return await self._guard(scope, receive, send)

    async def _guard(self, scope, receive, send):
        headers = dict(scope["headers"])
        limit = self.max_import_body if scope["path"].endswith("/import") else self.max_body
        declared = headers.get(b"content-length")
        guarded = scope["method"] in WRITE_METHODS and self.token is not None
        signed = guarded and _SIGNATURE in headers
        if (
            guarded
            and not signed
            and not (self.bearer and token_matches(headers.get(b"authorization", b"").decode("latin-1"), self.token))
        ):
            by_hand = (
                "or, by hand, the header 'Authorization: Bearer <CODESHARP_ARCHIVE_TOKEN>'"
                if self.bearer
                else "(a write by hand with 'Authorization: Bearer <CODESHARP_ARCHIVE_TOKEN>' needs a server "
                "started with CODESHARP_ARCHIVE_BEARER=1)"
            )
            return await _send_json(
                send,
                401,
                f"this write needs a signature (the typed client signs with CODESHARP_ARCHIVE_TOKEN) {by_hand}",
                [(b"www-authenticate", b"Bearer")],
            )
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return await _send_json(send, 413, f"request body over the limit of {limit} bytes")
        pending = None
        if signed:
            body = await _whole_body(receive, limit)
            if body is None:
                return await _send_json(send, 413, f"request body over the limit of {limit} bytes")
            try:
                pending = self._verified(scope, headers[_SIGNATURE].decode("latin-1"), body)
            except SignatureError as refused:
                return await _send_json(send, 401, str(refused), [(b"www-authenticate", b"Bearer")])
            receive = _replaying(body, receive)
        if guarded:
            scope = {**scope, "extensions": {**(scope.get("extensions") or {}), _AUTHENTICATED: True}}
        received = 0

        async def limited_receive():
            # Bodies sent without a Content-Length (chunked) are counted as they arrive;
            # FastAPI turns this HTTPException into the response.
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise HTTPException(413, f"request body over the limit of {limit} bytes")
            return message

        if pending is None:
            return await self.app(scope, limited_receive, send)
        answered = False

        async def send_once_recorded(message):
            # A request that wrote nothing has its nonce recorded before its answer leaves.
            nonlocal answered
            if message["type"] == "http.response.start":
                answered = True
                await self.nonces.record_unwritten(self.store, pending)
            await send(message)

        token = PENDING_NONCE.set(pending)
        try:
            await self.app(scope, limited_receive, send_once_recorded)
        finally:
            PENDING_NONCE.reset(token)
            if not answered:
                await self.nonces.record_unwritten(self.store, pending)

    def _verified(self, scope, header: str, body: bytes) -> PendingNonce:
        """The signed write's nonce, to be recorded with the write (a replay is refused
        there, when its nonce is found recorded); SignatureError when the signature does
        not hold."""
        target = scope.get("raw_path") or scope["path"].encode()
        if scope.get("query_string"):
            target += b"?" + scope["query_string"]
        signed_at, nonce = verify(self.key, scope["method"], target, body, header, time.time(), self.nonces.window_s)
        return PendingNonce(nonce, signed_at)


async def _whole_body(receive, limit: int) -> bytes | None:
    """The request's body, or None past ``limit`` bytes."""
    chunks, size = [], 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return b"".join(chunks)
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks)


def _replaying(body: bytes, receive):
    """A ``receive`` that hands the already-read body to the app, then the connection's
    own messages (a disconnect)."""
    sent = False

    async def replay():
        nonlocal sent
        if sent:
            return await receive()
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return replay
