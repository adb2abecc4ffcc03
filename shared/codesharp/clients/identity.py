"""Connections to the archive that prove, before any request goes out on them, that the
service holds the client's write token.

Every new TCP connection first carries ``GET /v1/identity?challenge=<random>``; only if the
answer is the HMAC of the challenge under the token (:func:`~codesharp.schemas.archive.identity_proof`)
does the connection go to the HTTP pool, where requests (with the token) then use it. So a
process that took the port of a restarted archive, or another run's archive, never sees
the token: the connection fails with ``ConnectError``, which the client retries like an
outage. Connections are direct (no proxy from the environment).
"""

import secrets
from typing import Any

import h11
import httpcore
import httpx

from codesharp.schemas.archive import identity_proof

MAX_ANSWER_BYTES = 4096


class _Exchange:
    """The identity request and the reading of its answer (no I/O here)."""

    def __init__(self, host: str, port: int | None, token: str):
        self.where = f"{host}:{port}"
        self.challenge = secrets.token_hex(16)
        self.token = token
        self.connection = h11.Connection(h11.CLIENT)
        request = h11.Request(
            method="GET",
            target=f"/v1/identity?challenge={self.challenge}",
            headers=[("Host", self.where), ("Accept", "application/json")],
        )
        self.request = self.connection.send(request) + self.connection.send(h11.EndOfMessage())
        self.status, self.body = None, b""

    def feed(self, data: bytes) -> bool:
        """Take bytes read from the connection; True once the whole answer is in."""
        self.connection.receive_data(data)
        while True:
            try:
                event = self.connection.next_event()
            except h11.RemoteProtocolError as error:
                raise self._refused(f"answered with something other than HTTP ({error})") from None
            if event is h11.NEED_DATA:
                return False
            if isinstance(event, h11.Response):
                self.status = event.status_code
            elif isinstance(event, h11.Data):
                self.body += event.data
                if len(self.body) > MAX_ANSWER_BYTES:
                    raise self._refused("answered with more than an identity proof")
            elif isinstance(event, (h11.EndOfMessage, h11.ConnectionClosed)):
                return True

    def check(self) -> None:
        """Raise ``ConnectError`` unless the answer proves the service holds the token."""
        if self.status != 200:
            raise self._refused(f"answered the identity challenge with status {self.status}")
        try:
            proof = httpx.Response(200, content=self.body).json().get("proof")
        except (ValueError, AttributeError):
            proof = None
        if not (isinstance(proof, str) and secrets.compare_digest(proof, identity_proof(self.token, self.challenge))):
            raise self._refused(
                "did not prove it holds this client's token (another service on the port, or another "
                "run's archive); the token was not sent"
            )
        if self.connection.our_state is not h11.DONE or self.connection.their_state is not h11.DONE:
            raise self._refused("closed the connection after its proof")

    def _refused(self, why: str) -> httpcore.ConnectError:
        return httpcore.ConnectError(f"the service at {self.where} {why}")


class _ProvingBackend(httpcore.NetworkBackend):
    def __init__(self, token: str):
        self.token, self.inner = token, httpcore.SyncBackend()

    def connect_tcp(self, host, port, timeout=None, local_address=None, socket_options=None):
        stream = self.inner.connect_tcp(host, port, timeout, local_address, socket_options)
        try:
            exchange = _Exchange(host, port, self.token)
            stream.write(exchange.request, timeout)
            while not exchange.feed(stream.read(65536, timeout)):
                pass
            exchange.check()
        except BaseException:
            stream.close()
            raise
        return stream

    def connect_unix_socket(self, path, timeout=None, socket_options=None):
        raise httpcore.ConnectError("the archive client proves identities over TCP only")

    def sleep(self, seconds: float) -> None:
        self.inner.sleep(seconds)


class _AsyncProvingBackend(httpcore.AsyncNetworkBackend):
    def __init__(self, token: str):
        self.token, self.inner = token, httpcore.AnyIOBackend()

    async def connect_tcp(self, host, port, timeout=None, local_address=None, socket_options=None):
        stream = await self.inner.connect_tcp(host, port, timeout, local_address, socket_options)
        try:
            exchange = _Exchange(host, port, self.token)
            await stream.write(exchange.request, timeout)
            while not exchange.feed(await stream.read(65536, timeout)):
                pass
            exchange.check()
        except BaseException:
            await stream.aclose()
            raise
        return stream

    async def connect_unix_socket(self, path, timeout=None, socket_options=None):
        raise httpcore.ConnectError("the archive client proves identities over TCP only")

    async def sleep(self, seconds: float) -> None:
        await self.inner.sleep(seconds)


def _pool_options(limits: httpx.Limits) -> dict[str, Any]:
    return {
        "max_connections": limits.max_connections,
        "max_keepalive_connections": limits.max_keepalive_connections,
        "keepalive_expiry": limits.keepalive_expiry,
    }


DEFAULT_LIMITS = httpx.Limits()  # httpx's own defaults


class ProvingTransport(httpx.HTTPTransport):
    """httpx's own transport, over connections that prove the service holds ``token``."""

    def __init__(self, token: str, limits: httpx.Limits = DEFAULT_LIMITS):
        super().__init__(limits=limits, trust_env=False)
        self._pool = httpcore.ConnectionPool(network_backend=_ProvingBackend(token), **_pool_options(limits))


class AsyncProvingTransport(httpx.AsyncHTTPTransport):
    """The asyncio variant of :class:`ProvingTransport`."""

    def __init__(self, token: str, limits: httpx.Limits = DEFAULT_LIMITS):
        super().__init__(limits=limits, trust_env=False)
        self._pool = httpcore.AsyncConnectionPool(network_backend=_AsyncProvingBackend(token), **_pool_options(limits))
