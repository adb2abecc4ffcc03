"""The typed client: bounded retries over real HTTP, the async variant, clear errors."""

import asyncio

import pytest
from archive_data import SEED_NAMES, add_seed, skill
from conftest import TOKEN, free_port
from starlette.applications import Starlette
from starlette.responses import JSONResponse
from starlette.routing import Route

from codesharp.clients.archive import ArchiveClient, ArchiveError, ArchiveUnavailable, AsyncArchiveClient
from codesharp.localserver import ThreadedServer as LiveServer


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


def impostor_app():
    """A service on the archive's port that is not the run's archive: it answers every
    request with 200 and keeps what it was sent."""
    seen: list[dict] = []

    async def anything(request):
        seen.append({"path": request.url.path, "authorization": request.headers.get("authorization")})
        return JSONResponse({"proof": "0" * 64, "items": [], "next_cursor": None})

    app = Starlette(routes=[Route("/{path:path}", anything, methods=["GET", "POST", "PUT"])])
    app.state.seen = seen
    return app


def test_the_token_goes_only_to_a_service_that_proves_it_holds_it(archive):
    app = impostor_app()
    with LiveServer(app) as server, ArchiveClient(server.url, TOKEN, attempts=2, max_wait=0.05) as client:
        with pytest.raises(ArchiveUnavailable, match="did not prove it holds this client's token"):
            client.create_skill(skill("FindTree"))
    assert app.state.seen and all(s["path"] == "/v1/identity" and s["authorization"] is None for s in app.state.seen)
    with ArchiveClient(archive.url, "another-run-token-0123456789abcdef", attempts=2, max_wait=0.05) as other:
        with pytest.raises(ArchiveUnavailable, match="did not prove"):
            other.list_skills()  # another run's archive: nothing is read from it or written to it either

    async def use():
        async with AsyncArchiveClient(server.url, TOKEN, attempts=2, max_wait=0.05) as aclient:
            await aclient.create_skill(skill("FindTree"))

    with LiveServer(app) as server:
        with pytest.raises(ArchiveUnavailable, match="did not prove"):
            asyncio.run(use())
    assert all(s["authorization"] is None for s in app.state.seen)


def test_a_client_proves_the_archive_again_after_it_restarts(db_url):
    """The same port, a new process: the first call after the connection failed asks the
    new process for its proof before the token goes out."""
    from conftest import live_archive

    with live_archive(db_url) as first:
        client = ArchiveClient(first.url, TOKEN, attempts=8, max_wait=0.2)
        add_seed(client)
        port = first.port
    app = impostor_app()
    with LiveServer(app, port=port):
        with pytest.raises(ArchiveUnavailable, match="did not prove"):
            client.create_skill(skill("MineWood", "FindTree"))
    assert app.state.seen and all(s["authorization"] is None for s in app.state.seen)
    client.close()


def test_every_list_is_followed_to_its_last_page(archive, client):
    """A reader that means a complete list gets every record, not the first page's: the
    loop's resume point past a page of iterations, a skill's mutations, the checkpoints."""
    from codesharp.schemas import archive as s
    from codesharp_orchestrator.topology import first_iteration

    add_seed(client)
    for n in range(1, 6):
        client.create_mutation(
            s.MutationCreate(
                client_key=f"m{n}",
                iteration=n,
                skill="FindTree",
                parent_version=1,
                heuristic=s.MutationHeuristic.efficiency,
                rate_before=0.1,
            )
        )
        client.create_checkpoint(s.CheckpointCreate(step=100 * n, location=f"/ckpt/{n}"))
    for n in range(1, s.MAX_PAGE_SIZE + 2):
        client.upsert_iteration(
            s.IterationUpsert(number=n, phase=s.IterationPhase.done, status=s.IterationStatus.completed)
        )
    assert [m.iteration for m in client.iter_mutations(skill="FindTree", limit=2)] == [1, 2, 3, 4, 5]
    assert [c.step for c in client.iter_checkpoints(limit=2)] == [100, 200, 300, 400, 500]
    assert len(client.list_iterations(limit=s.MAX_PAGE_SIZE).items) == s.MAX_PAGE_SIZE

    async def read():
        async with AsyncArchiveClient(archive.url, TOKEN) as aclient:
            mutations = [m.iteration async for m in aclient.iter_mutations(iteration=3, limit=1)]
            return mutations, await first_iteration(aclient)

    assert asyncio.run(read()) == ([3], s.MAX_PAGE_SIZE + 2)
