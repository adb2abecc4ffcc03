"""The typed client: bounded retries over real HTTP, the async variant, clear errors."""

import asyncio

import pytest
from starlette.applications import Starlette
from starlette.responses import JSONResponse
from starlette.routing import Route

from archive_data import SEED_NAMES, add_seed, skill
from codesharp.clients.archive import ArchiveClient, ArchiveError, ArchiveUnavailable, AsyncArchiveClient
from codesharp.localserver import ThreadedServer as LiveServer
from conftest import TOKEN, free_port


def flaky_app(failures: int, status: int = 503):
    """A fake server: answers ``status`` to the first ``failures`` requests, then 200."""
    seen = {"n": 0}

    async def health(_request):
        seen["n"] += 1
        if seen["n"] <= failures:
            return JSONResponse({"detail": "busy"}, status_code=status, headers={"Retry-After": "0"})
        return JSONResponse({"status": "ok"})

    app = Starlette(routes=[Route("/healthz", health)])
    app.state.seen = seen
    return app


def test_transient_errors_are_retried_then_succeed():
    app = flaky_app(failures=3)
    with LiveServer(app) as server, ArchiveClient(server.url, attempts=5, max_wait=0.05) as client:
        assert client.health().status == "ok"
    assert app.state.seen["n"] == 4


def test_retries_are_bounded():
    app = flaky_app(failures=100, status=502)
    with LiveServer(app) as server, ArchiveClient(server.url, attempts=3, max_wait=0.05) as client:
        with pytest.raises(ArchiveUnavailable) as error:
            client.health()
    assert app.state.seen["n"] == 3 and error.value.status_code == 502


def test_client_errors_are_not_retried():
    app = flaky_app(failures=100, status=400)
    with LiveServer(app) as server, ArchiveClient(server.url, attempts=5) as client:
        with pytest.raises(ArchiveError) as error:
            client.health()
    assert app.state.seen["n"] == 1 and error.value.detail == "busy"


def test_unreachable_server_is_a_clear_error():
    with ArchiveClient(f"http://127.0.0.1:{free_port()}", attempts=2, max_wait=0.05, timeout=2) as client:
        with pytest.raises(ArchiveUnavailable, match="ConnectError"):
            client.get_skill("FindTree")


def test_async_client_against_the_live_archive(archive, client):
    add_seed(client)

    async def use():
        async with AsyncArchiveClient(archive.url, TOKEN) as aclient:
            created = await aclient.create_skill(skill("MineWood", "FindTree"))
            names = [s.name async for s in aclient.iter_skills()]
            found = await asyncio.gather(*(aclient.get_skill(n) for n in names))
            return created, names, found, await aclient.find_skill("Nope")

    created, names, found, missing = asyncio.run(use())
    assert created.prerequisites == ["FindTree"]
    assert names == [*SEED_NAMES, "MineWood"] and [f.name for f in found] == names and missing is None
