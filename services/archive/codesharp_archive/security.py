"""Write authentication and body-size limits, enforced before any route sees the request.

This is a plain ASGI middleware, so that a write without a valid signature or the bearer
token is refused before any route parses it, and an oversize body is refused before it is
buffered whole. A signed write (:mod:`codesharp.clients.signing`: what our own components
send) is checked against its body, its timestamp and the nonces already seen
(:class:`NonceLedger`); the bearer token is for people calling the API by hand.
"""

import hmac
import time

import anyio
import orjson
from sqlalchemy import delete
from sqlalchemy.exc import IntegrityError, OperationalError
from starlette.exceptions import HTTPException

from codesharp.clients.signing import SIGNATURE_HEADER, WINDOW_S, WRITE_METHODS, SignatureError, signing_key, verify
from codesharp_archive.models import SeenNonce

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
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[len("Bearer ") :].encode(), token.encode())


class NonceLedger:
    """The nonces of the signed writes whose timestamps are still inside the window, in the
    database (so every server process of one archive refuses a replay)."""

    def __init__(self, store, window_s: float = WINDOW_S):
        self.store, self.window_s = store, window_s
        self._writes = 0

    async def first_use(self, nonce: str, signed_at: int) -> bool:
        """Record ``nonce``; False when it was already recorded (a replayed request)."""
        return await anyio.to_thread.run_sync(self._record, nonce, signed_at)

    def _record(self, nonce: str, signed_at: int) -> bool:

        self._writes += 1
        forget = self._writes % 256 == 1  # the nonces no valid signature can carry any more

        def record(session) -> None:
            if forget:
                session.execute(delete(SeenNonce).where(SeenNonce.signed_at < time.time() - 2 * self.window_s))
            session.add(SeenNonce(nonce=nonce, signed_at=signed_at))

        try:
            self.store.write(record)
        except IntegrityError:
            return False
        return True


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
        self, app, *, token: str | None, bearer: bool = False, max_body: int, max_import_body: int, nonces: NonceLedger
    ):
        self.app = app
        self.token = token
        self.bearer = bearer
        self.key = signing_key(token) if token is not None else None
        self.nonces = nonces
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
        with self.nonces.store.writing():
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
        if signed:
            body = await _whole_body(receive, limit)
            if body is None:
                return await _send_json(send, 413, f"request body over the limit of {limit} bytes")
            try:
                refused = await self._refused(scope, headers[_SIGNATURE].decode("latin-1"), body)
            except OperationalError:  # the nonce could not be recorded: as the routes answer it
                return await _send_json(
                    send, 503, "the database is busy or unreachable; retry shortly", [(b"retry-after", b"1")]
                )
            if refused is not None:
                return await _send_json(send, 401, refused, [(b"www-authenticate", b"Bearer")])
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

        await self.app(scope, limited_receive, send)

    async def _refused(self, scope, header: str, body: bytes) -> str | None:
        """Why the signed write is refused, or None."""
        target = scope.get("raw_path") or scope["path"].encode()
        if scope.get("query_string"):
            target += b"?" + scope["query_string"]
        try:
            signed_at, nonce = verify(
                self.key, scope["method"], target, body, header, time.time(), self.nonces.window_s
            )
        except SignatureError as error:
            return str(error)
        if not await self.nonces.first_use(nonce, signed_at):
            return "this signed write was sent before (its nonce is used): a replayed request is refused"
        return None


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
