"""The third round's probe of the archive, as an attacker who can reach it would try it, on
a real server over loopback (SQLite and PostgreSQL): reads that fill its memory, cursors
and payloads that made it answer 500, and stored rows it could not read back."""

import base64
import json

import httpx
import pytest
from archive_data import add_seed, version
from conftest import AUTH, TOKEN

from codesharp.localserver import ThreadedServer
from codesharp.schemas import archive as s


@pytest.fixture
def served(db_url):
    """(app, raw HTTP, typed client) of a live archive on a fresh database."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    app = create_app(ArchiveSettings(db=db_url, token=TOKEN, bearer=True))
    with (
        ThreadedServer(app) as server,
        httpx.Client(base_url=server.url, timeout=60) as http,
        ArchiveClient(server.url, TOKEN, attempts=2) as client,
    ):
        yield app, http, client


def test_junk_parameters_and_artifact_pages_do_not_fill_the_read_cache(served):
    app, http, client = served
    artifact = "A" * (1024 * 1024)
    for n in range(4):
        client.create_skill(_heavy(f"Heavy{n}", artifact))
    store = app.state.store
    for n in range(40):  # each with a parameter the route ignores: one answer, one entry
        assert http.get("/v1/skills", params={"junk": n, "limit": 10}).status_code == 200
    assert store.cached[0] == 1
    for n in range(10):  # 4 MiB pages: answered, never kept
        page = http.get("/v1/skills", params={"artifacts": "true", "junk": n})
        assert page.status_code == 200 and len(page.json()["items"][0]["artifact"]) == len(artifact)
        assert http.get("/v1/skills/Heavy0/versions", params={"artifacts": "true", "x": n}).status_code == 200
    entries, size = store.cached
    assert entries == 1 and size < 64 * 1024
    etag = http.get("/v1/skills", params={"limit": 10}).headers["ETag"]
    assert http.get("/v1/skills", params={"limit": 10, "other": 1}, headers={"If-None-Match": etag}).status_code == 304


def _heavy(name: str, artifact: str) -> s.SkillCreate:
    """A skill whose version carries a large artifact."""
    code = f"class Skill:  # {name}\n    pass\n"
    return s.SkillCreate(name=name, category="Crafting", version=version(code, artifact=artifact))


def test_the_cache_is_bounded_by_bytes_as_well_as_entries():
    from codesharp.lru import LRUCache

    cache = LRUCache(entries=100, max_bytes=10)
    cache.put("a", b"12345")
    cache.put("b", b"1234")
    assert (len(cache), cache.bytes) == (2, 9)
    cache.put("c", b"123")  # over the bound: the least recently used goes
    assert cache.get("a") is None and cache.get("b") == b"1234" and cache.bytes == 7
    cache.put("huge", b"x" * 11)  # larger than the whole bound: not kept
    assert cache.get("huge") is None and cache.bytes == 7
    cache.put("b", b"1")  # replacing a value counts its new size
    assert cache.bytes == 4 and len(LRUCache(entries=1)) == 0


def _cursor(after) -> str:
    return base64.urlsafe_b64encode(json.dumps({"after": after}).encode()).decode().rstrip("=")


def test_a_cursor_no_page_gave_is_a_400_on_every_list_route(served):
    _, http, _ = served
    spec = http.get("/openapi.json").json()["paths"]
    listed = [
        path
        for path, ops in spec.items()
        if "get" in ops and any(p["name"] == "cursor" for p in ops["get"].get("parameters", []))
    ]
    assert len(listed) >= 5
    for path in listed:
        path = path.replace("{name}", "FindTree")
        for bad in (_cursor(True), _cursor(2**70), _cursor(-(2**64)), _cursor("1"), _cursor(1.5), "!!!"):
            answer = http.get(path, params={"cursor": bad})
            assert answer.status_code in (400, 404), (path, bad, answer.text)
            if answer.status_code == 400:
                assert "invalid cursor" in answer.json()["detail"], (path, answer.text)


def _nested(depth: int) -> dict:
    value: dict = {"leaf": 1}
    for _ in range(depth):
        value = {"deeper": value}
    return value


BAD_PAYLOADS = [
    (_nested(350), "nests deeper than 32"),
    ({"note": "half a pair \ud800"}, "lone surrogates"),
    ({"\udfff": 1}, "lone surrogates"),
    ({"list": ["ok", "\x00"]}, "NUL"),
    ({"big": "x" * (300 * 1024)}, "at most"),
]


@pytest.mark.parametrize("payload, reason", BAD_PAYLOADS, ids=["deep", "surrogate", "surrogate-key", "nul", "big"])
def test_a_payload_no_answer_could_carry_is_refused_before_it_is_stored(served, payload, reason):
    _, http, client = served
    add_seed(client)
    for path, body in (
        ("/v1/proposals", {"iteration": 1, "name": "P", "payload": payload}),
        ("/v1/mutations", {"iteration": 1, "skill": "FindTree", "parent_version": 1, "heuristic": "Hyperparameters"}),
        ("/v1/runs", {"client_key": "r", "config": payload}),
    ):
        if path == "/v1/mutations":
            body = {**body, "payload": payload}
        answer = http.post(path, content=json.dumps(body), headers={"Content-Type": "application/json", **AUTH})
        assert answer.status_code == 422 and reason in answer.json()["detail"], (path, answer.text)
    name = http.post(
        "/v1/proposals",
        content=json.dumps({"iteration": 1, "name": "half \ud800"}),
        headers={"Content-Type": "application/json", **AUTH},
    )
    assert name.status_code == 422 and name.json()["detail"].startswith("name:")  # pydantic's own str refuses it
    for listing in ("/v1/proposals", "/v1/mutations"):
        assert http.get(listing).status_code == 200 and http.get(listing).json()["items"] == []
    assert http.get("/v1/runs").json() == []


def test_a_stored_row_from_before_the_checks_is_still_answered(served, db_url):
    """Rows written before requests were checked (here straight into the database) never
    make a list answer 500: what no JSON can carry is answered in a form it can."""
    from sqlalchemy import create_engine, text

    _, http, client = served
    record = client.create_proposal(s.ProposalCreate(iteration=1, name="Old", payload={"fine": True}))
    stored: dict = {"deep": _nested(300)}
    sqlite = db_url.startswith("sqlite")
    if sqlite:  # PostgreSQL's json type itself refuses a lone surrogate and NaN
        stored.update(text="half \ud800", nan=float("nan"))
    engine = create_engine(db_url)
    with engine.begin() as connection:
        connection.execute(
            text(f"UPDATE proposals SET payload = {':payload' if sqlite else 'CAST(:payload AS json)'} WHERE id = :id"),
            {"payload": json.dumps(stored), "id": record.id},
        )
    engine.dispose()
    client.create_proposal(s.ProposalCreate(iteration=1, name="New"))  # a write: the cached page is stale
    answer = http.get("/v1/proposals")
    assert answer.status_code == 200, answer.text
    payload = answer.json()["items"][0]["payload"]
    assert "(nested too deeply)" in json.dumps(payload) and json.dumps(payload).count("deeper") < 40
    if sqlite:
        assert payload["nan"] is None and payload["text"] == "half \ufffd"


def test_writes_by_hand_with_the_token_are_off_unless_the_server_allows_them(db_url):
    from conftest import live_archive

    body = {"name": "ByHand", "category": "Crafting", "version": {"code": "x", "success_condition": "y"}}
    with live_archive(db_url, bearer=False) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        refused = http.post("/v1/skills", json=body, headers=AUTH)
        assert refused.status_code == 401 and "CODESHARP_ARCHIVE_BEARER=1" in refused.json()["detail"]
        assert http.get("/v1/skills").json()["items"] == []
    with live_archive(db_url, bearer=True) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        assert http.post("/v1/skills", json=body, headers=AUTH).status_code == 201


def test_one_host_header_nosniff_no_third_party_docs_and_float32_embeddings(served, db_url):
    import socket
    from urllib.parse import urlsplit

    from conftest import live_archive

    app, http, client = served
    address = urlsplit(str(http.base_url))
    with socket.create_connection((address.hostname, address.port), timeout=10) as raw:
        raw.sendall(b"GET /v1/skills HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n")
        answer = b""
        while chunk := raw.recv(65536):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 400") and b"more than one Host header" in answer
    listed = http.get("/v1/skills")
    assert listed.headers["x-content-type-options"] == "nosniff"
    assert http.get("/v1/skills/Nope").headers["x-content-type-options"] == "nosniff"  # errors too
    assert http.get("/docs").status_code == 404 and http.get("/redoc").status_code == 404
    assert http.get("/openapi.json").status_code == 200
    with live_archive(db_url, docs=True) as server, httpx.Client(base_url=server.url, timeout=30) as docs:
        assert docs.get("/docs").status_code == 200
    add_seed(client)
    for huge in (1e308, -3.5e38):
        put = http.put("/v1/skills/FindTree/embedding", json={"model": "m", "vector": [0.5, huge]}, headers=AUTH)
        assert put.status_code == 422 and "float32" in put.json()["detail"], put.text
    assert (
        http.put("/v1/skills/FindTree/embedding", json={"model": "m", "vector": [3.4e38]}, headers=AUTH).status_code
        == 200
    )
