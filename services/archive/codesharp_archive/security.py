"""Write authentication and body-size limits, enforced before any route sees the request.

This is a plain ASGI middleware so that a write without the bearer token is refused before
its body is read or parsed, and an oversize body is refused before it is buffered whole.
"""

import hmac

import orjson
from starlette.exceptions import HTTPException

WRITE_METHODS = {"POST", "PUT", "PATCH", "DELETE"}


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


def token_matches(header: str | None, token: str) -> bool:
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[len("Bearer "):].encode(), token.encode())


class GuardMiddleware:
    """Checks the bearer token of every write and caps request bodies."""

    def __init__(self, app, *, token: str | None, max_body: int, max_import_body: int):
        self.app = app
        self.token = token
        self.max_body = max_body
        self.max_import_body = max_import_body

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        if scope["method"] in WRITE_METHODS and self.token is not None:
            auth = headers.get(b"authorization", b"").decode("latin-1")
            if not token_matches(auth, self.token):
                return await _send_json(
                    send,
                    401,
                    "this write needs the header 'Authorization: Bearer <CODESHARP_ARCHIVE_TOKEN>'",
                    [(b"www-authenticate", b"Bearer")],
                )
        limit = self.max_import_body if scope["path"].endswith("/import") else self.max_body
        declared = headers.get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return await _send_json(send, 413, f"request body over the limit of {limit} bytes")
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
