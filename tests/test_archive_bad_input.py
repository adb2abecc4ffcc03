"""Bad input gets a clear 4xx and leaves nothing behind; writes need the token."""

import pytest
from archive_data import add_seed, skill
from conftest import AUTH, live_archive

WRITE_METHODS = {"post", "put", "patch", "delete"}


def _write_routes(http):
    paths = http.get("/openapi.json").json()["paths"]
    return [
        (
            method.upper(),
            path.replace("{name}", "FindTree")
            .replace("{proposal_id}", "1")
            .replace("{mutation_id}", "1")
            .replace("{run_id}", "1"),
        )
        for path, ops in paths.items()
        for method in ops
        if method in WRITE_METHODS
    ]


def test_every_write_needs_the_token_before_the_body_is_read(http):
    routes = _write_routes(http)
    assert len(routes) >= 15
    for method, path in routes:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "test-token"}):
            # A malformed body: a 422 here would mean the body was parsed before auth.
            response = http.request(
                method, path, content=b"{not json", headers={"Content-Type": "application/json", **headers}
            )
            assert response.status_code == 401, (method, path, headers, response.text)
            assert "Bearer" in response.json()["detail"]


def test_openapi_declares_bearer_auth_on_writes(http):
    spec = http.get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if method in WRITE_METHODS:
                assert op.get("security"), (method, path)


def test_reads_are_open(http, client):
    add_seed(client)
    for path in (
        "/v1/skills",
        "/v1/skills/FindTree",
        "/v1/skills/FindTree/versions",
        "/v1/graph",
        "/v1/proposals",
        "/v1/iterations",
        "/v1/fm-calls",
        "/v1/export",
        "/v1/mutations",
        "/v1/runs",
        "/v1/checkpoints",
        "/v1/embeddings",
        "/healthz",
        "/readyz",
    ):
        assert http.get(path).status_code == 200, path


@pytest.mark.parametrize(
    "body, fragment",
    [
        (b"{not json", "JSON"),
        (b'{"name": 5, "category": "C", "version": {"code": "x", "success_condition": "y"}}', "name"),
        (b'{"name": "Bad Name", "category": "C", "version": {"code": "x", "success_condition": "y"}}', "name"),
        (b'{"name": "A", "category": "C", "version": {"code": "", "success_condition": "y"}}', "version.code"),
        (
            b'{"name": "A", "category": "C", "version": {"code": "x", "success_condition": "y", '
            b'"assigned_reward": "NaN"}}',
            "assigned_reward",
        ),
        (b'{"name": "A", "category": "C", "version": {"code": "x", "success_condition": "y"}, "typo": 1}', "typo"),
        (b'{"name": "A", "category": "C", "index": -3, "version": {"code": "x", "success_condition": "y"}}', "index"),
        (b"[]", "body"),
    ],
)
def test_malformed_skill_bodies_are_422_with_the_field(http, body, fragment):
    response = http.post("/v1/skills", content=body, headers={"Content-Type": "application/json", **AUTH})
    assert response.status_code == 422, response.text
    assert fragment.lower() in response.json()["detail"].lower()
    assert http.get("/v1/skills").json()["items"] == []


def test_unknown_records_are_404(http):
    headers = {"Content-Type": "application/json", **AUTH}
    assert http.get("/v1/skills/Nope").status_code == 404
    assert http.get("/v1/skills/Nope/versions").status_code == 404
    assert (
        http.post("/v1/skills/Nope/versions", json={"code": "x", "success_condition": "y"}, headers=headers).status_code
        == 404
    )
    assert http.patch("/v1/proposals/77", json={"status": "accepted"}, headers=headers).status_code == 404
    assert http.patch("/v1/runs/3", json={"status": "completed"}, headers=headers).status_code == 404
    assert http.get("/v1/checkpoints/latest").status_code == 404


def test_bad_query_parameters_are_422(http):
    assert http.get("/v1/skills", params={"limit": 0}).status_code == 422
    assert http.get("/v1/skills", params={"limit": 10_000}).status_code == 422
    bad_cursor = http.get("/v1/skills", params={"cursor": "!!!"})
    assert bad_cursor.status_code == 400 and "cursor" in bad_cursor.json()["detail"]
    assert http.get("/v1/proposals", params={"status": "nonsense"}).status_code == 422


def test_oversize_bodies_are_413(db_url):
    import httpx

    with live_archive(db_url, max_body_bytes=4096) as server, httpx.Client(base_url=server.url) as http:
        big = {"name": "A", "category": "C", "version": {"code": "x" * 10_000, "success_condition": "y"}}
        declared = http.post("/v1/skills", json=big, headers=AUTH)
        assert declared.status_code == 413 and "4096" in declared.json()["detail"]

        def chunks():
            yield b'{"name": "A", "category": "C", "version": {"code": "'
            for _ in range(10):
                yield b"x" * 1000
            yield b'", "success_condition": "y"}}'

        chunked = http.post("/v1/skills", content=chunks(), headers={"Content-Type": "application/json", **AUTH})
        assert chunked.status_code == 413
        assert http.get("/v1/skills").json()["items"] == []


def test_no_token_or_a_short_one_means_loopback_only():
    from codesharp_archive.settings import ArchiveSettings

    ArchiveSettings(db="sqlite://", host="127.0.0.1").check_bind()
    ArchiveSettings(db="sqlite://", host="::1").check_bind()
    for host in ("0.0.0.0", "192.168.1.4", "archive.example"):
        with pytest.raises(ValueError, match="CODESHARP_ARCHIVE_TOKEN"):
            ArchiveSettings(db="sqlite://", host=host, token="  ").check_bind()
        with pytest.raises(ValueError, match="fewer than 32 characters"):
            ArchiveSettings(db="sqlite://", host=host, token="secret").check_bind()
    ArchiveSettings(db="sqlite://", host="0.0.0.0", token="s" * 32).check_bind()
    short = ArchiveSettings(db="sqlite://", host="127.0.0.1", token="secret")
    short.check_bind()
    assert "loopback only" in short.warnings()[0] and not ArchiveSettings(db="sqlite://", token="s" * 32).warnings()


def test_only_trusted_host_names_are_answered(db_url):
    """DNS rebinding: a page on another site that resolves its name to 127.0.0.1 sends
    its own name in the Host header, and is refused."""
    import httpx

    with live_archive(db_url) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        assert http.get("/v1/skills").status_code == 200
        assert http.get("/v1/skills", headers={"Host": "localhost"}).status_code == 200
        for host in ("evil.example", "evil.example:8600", "127.0.0.1.evil.example"):
            assert http.get("/v1/skills", headers={"Host": host}).status_code == 400
    with (
        live_archive(db_url, trusted_hosts="archive, 127.0.0.1") as server,
        httpx.Client(base_url=server.url, timeout=30) as http,
    ):
        assert http.get("/healthz", headers={"Host": "archive:8600"}).status_code == 200
        assert http.get("/healthz", headers={"Host": "localhost"}).status_code == 400


def test_an_absolute_target_is_judged_by_the_host_it_names(db_url):
    """``GET http://evil.example/v1/skills`` with ``Host: 127.0.0.1``: the target's
    authority is the request's host (RFC 9112 §3.2.2), so it is refused like that Host."""
    import socket

    def status(server, target: str, host: str = "127.0.0.1") -> int:
        with socket.create_connection(("127.0.0.1", server.port), timeout=30) as sock:
            sock.sendall(f"GET {target} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
            answer = b""
            while chunk := sock.recv(65536):
                answer += chunk
        return int(answer.split(b" ", 2)[1])

    with live_archive(db_url) as server:
        assert status(server, "/v1/skills") == 200
        assert status(server, f"http://127.0.0.1:{server.port}/v1/skills", host="evil.example") == 200
        for target in (
            "http://evil.example/v1/skills",
            "http://evil.example:8600/v1/skills",
            "http://127.0.0.1.evil.example/v1/skills",
            "evil.example:443",
        ):
            assert status(server, target) == 400, target


def test_without_a_token_loopback_writes_are_open(db_url):
    import httpx

    with live_archive(db_url, token=None) as server, httpx.Client(base_url=server.url) as http:
        body = skill("FindTree").model_dump(mode="json")
        assert http.post("/v1/skills", json=body).status_code == 201


def test_a_failed_write_leaves_no_partial_state(client, http):
    add_seed(client)
    document = client.export()
    document["skills"].append(
        {
            "index": 9,
            "name": "Broken",
            "category": "C",
            "versions": [
                {
                    "number": 1,
                    "code": "x",
                    "success_condition": "y",
                    "conditions": [{"condition": "c", "prerequisite": "Ghost"}],
                }
            ],
        }
    )
    response = http.post("/v1/import", json=document, headers=AUTH)
    assert response.status_code == 422 and "Ghost" in response.json()["detail"]
    assert [i["name"] for i in http.get("/v1/skills").json()["items"]] == ["FindTree", "FindLake", "FindCow"]
