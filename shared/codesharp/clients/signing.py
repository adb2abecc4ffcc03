"""Signed writes: our own components prove to the archive that they hold its write token
without the token, or anything that can be used again, ever crossing the wire.

Each write carries ``X-Codesharp-Signature: t=<unix seconds>,n=<nonce>,s=<hex>``, where
``s`` is the HMAC-SHA256, under a key derived from the token (:func:`signing_key`), of
the method, the request target (path and query), the SHA-256 of the body, the timestamp
and the nonce. The archive refuses a signature that does not match, a timestamp outside
its window (both clocks must agree to within it) and a nonce it has seen, so a relay
that forwards the bytes of a signed write can neither change it nor send it again. The
bearer token stays for people calling the API by hand (``Authorization: Bearer``), on a
server started with ``CODESHARP_ARCHIVE_BEARER=1``; beyond loopback, serve the archive
behind TLS for those.
"""

import hashlib
import hmac
import re
import secrets
import time

import httpx

SIGNATURE_HEADER = "X-Codesharp-Signature"
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
WINDOW_S = 120
"""How far a write's timestamp may lie from the archive's clock, either way."""
SIGNING_PURPOSE = b"codesharp archive request signing:"
_FORMAT = re.compile(r"t=(\d{1,12}),n=([0-9a-f]{32}),s=([0-9a-f]{64})")


class SignatureError(ValueError):
    """A write whose signature the archive refuses; the message says why."""


def signing_key(token: str) -> bytes:
    """The key writes are signed with: derived from the token, for this purpose only (the
    identity proof uses the token under another purpose)."""
    return hmac.new(token.encode(), SIGNING_PURPOSE, hashlib.sha256).digest()


def _digest(key: bytes, method: str, target: bytes, body: bytes, timestamp: int, nonce: str) -> str:
    message = b"\n".join(
        [
            method.upper().encode("ascii"),
            target,
            hashlib.sha256(body).hexdigest().encode("ascii"),
            str(timestamp).encode("ascii"),
            nonce.encode("ascii"),
        ]
    )
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def signature(
    key: bytes, method: str, target: bytes, body: bytes, timestamp: int | None = None, nonce: str | None = None
) -> str:
    """The signature header's value for one request (now, with a fresh nonce, by default)."""
    timestamp = int(time.time()) if timestamp is None else timestamp
    nonce = nonce or secrets.token_hex(16)
    return f"t={timestamp},n={nonce},s={_digest(key, method, target, body, timestamp, nonce)}"


def verify(
    key: bytes, method: str, target: bytes, body: bytes, header: str, now: float, window_s: float = WINDOW_S
) -> tuple[int, str]:
    """(timestamp, nonce) of a valid signature ``header``; raises :class:`SignatureError`
    naming what is wrong. Whether the nonce was seen before is the caller's to check."""
    found = _FORMAT.fullmatch(header.strip())
    if found is None:
        raise SignatureError(
            f"the {SIGNATURE_HEADER} header is malformed; expected t=<unix seconds>,n=<32 hex>,s=<64 hex>"
        )
    timestamp, nonce, given = int(found[1]), found[2], found[3]
    if abs(now - timestamp) > window_s:
        raise SignatureError(
            f"the write was signed {timestamp - now:+.0f} s from the archive's clock, beyond its window "
            f"of {window_s:g} s: the two machines' clocks disagree (synchronise them, e.g. with NTP), "
            "or this is an old request sent again"
        )
    if not hmac.compare_digest(given, _digest(key, method, target, body, timestamp, nonce)):
        raise SignatureError(
            "the signature does not match this request under the archive's key (another run's token, "
            "or a request changed on the way)"
        )
    return timestamp, nonce


def request_target(url: httpx.URL) -> bytes:
    """What a signature covers of a request's URL: its path and query as sent."""
    return url.raw_path


class RequestSigner(httpx.Auth):
    """httpx authentication that signs every write (reads go unsigned: they are open)."""

    requires_request_body = True

    def __init__(self, token: str):
        self._key = signing_key(token)

    def auth_flow(self, request: httpx.Request):
        if request.method in WRITE_METHODS:
            request.headers[SIGNATURE_HEADER] = signature(
                self._key, request.method, request_target(request.url), request.content
            )
        yield request
