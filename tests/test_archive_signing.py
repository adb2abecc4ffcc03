"""Signed writes (issue 39, point 3): a relay that forwards the typed client's bytes both
ways captures nothing it can use again; a replayed or altered write, and one signed with a
clock beyond the window, is refused with a clear reason; the bearer token still works by hand."""

import re
import socket
import threading
import time

import httpx
import pytest
from archive_data import add_seed, skill
from conftest import AUTH, TOKEN, live_archive, new_database

from codesharp.clients.archive import ArchiveClient, ArchiveError
from codesharp.clients.signing import SIGNATURE_HEADER, SignatureError, signature, signing_key, verify


class Relay:
    """A TCP relay on its own port that forwards bytes both ways and keeps a copy of
    what the client sent."""

    def __init__(self, port: int):
        self.target = port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.sent = bytearray()
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target))
            for source, sink, keep in ((client, upstream, True), (upstream, client, False)):
                threading.Thread(target=self._pump, args=(source, sink, keep), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket, keep: bool) -> None:
        try:
            while data := source.recv(65536):
                if keep:
                    self.sent.extend(data)
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for end in (source, sink):
                try:
                    end.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self) -> None:
        self.listener.close()


def send_raw(port: int, request: bytes) -> tuple[int, bytes]:
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(request)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), body


@pytest.fixture
def sqlite_url(tmp_path, request):
    yield from new_database("sqlite", tmp_path, request)


def test_a_relay_captures_nothing_it_can_use_again(sqlite_url):
    with live_archive(sqlite_url) as server:
        relay = Relay(server.port)
        try:
            with ArchiveClient(f"http://127.0.0.1:{relay.port}", TOKEN, attempts=2) as client:
                add_seed(client)  # the client's own writes, through the relay
        finally:
            relay.close()
        captured = bytes(relay.sent)
        assert TOKEN.encode() not in captured and b"authorization" not in captured.lower()
        assert captured.count(SIGNATURE_HEADER.encode()) == 3  # the three seed skills, each signed
        # Each captured write, sent again byte for byte, is refused: its nonce is used.
        first = captured[captured.index(b"POST ") :]
        first = first[: first.index(b"\r\n\r\n") + 4 + int(re.search(rb"content-length: (\d+)", first, re.I)[1])]
        status, body = send_raw(server.port, first.replace(b"Connection: keep-alive", b"Connection: close"))
        assert status == 401 and b"sent before" in body and b"replayed request is refused" in body
        # Changed on the way (another body under the captured signature): refused too.
        altered = first.replace(b'"FindTree"', b'"FindTreX"').replace(b"Connection: keep-alive", b"Connection: close")
        status, body = send_raw(server.port, altered)
        assert status == 401 and b"does not match this request" in body
        names = [s["name"] for s in httpx.get(f"{server.url}/v1/skills", timeout=30).json()["items"]]
    assert names == ["FindTree", "FindLake", "FindCow"]


def test_a_clock_beyond_the_window_is_refused_with_the_reason(sqlite_url):
    key = signing_key(TOKEN)
    with (
        live_archive(sqlite_url, signature_window_s=60) as server,
        httpx.Client(base_url=server.url, timeout=30) as http,
    ):
        body = skill("FindTree").model_dump_json().encode()
        headers = {"Content-Type": "application/json"}
        for skew, expected in ((-600, 401), (600, 401), (-30, 201)):
            signed = signature(key, "POST", b"/v1/skills", body, int(time.time()) + skew)
            answer = http.post("/v1/skills", content=body, headers={**headers, SIGNATURE_HEADER: signed})
            assert answer.status_code == expected, answer.text
            if expected == 401:
                assert "clocks disagree" in answer.json()["detail"] and "window of 60 s" in answer.json()["detail"]
        unsigned = http.post("/v1/skills", content=body, headers=headers)
        assert unsigned.status_code == 401 and "needs a signature" in unsigned.json()["detail"]
        wrong_key = signature(signing_key("another-run-token-0123456789abcdef"), "POST", b"/v1/skills", body)
        assert (
            http.post("/v1/skills", content=body, headers={**headers, SIGNATURE_HEADER: wrong_key}).status_code == 401
        )
        malformed = http.post("/v1/skills", content=body, headers={**headers, SIGNATURE_HEADER: "t=1,s=zz"})
        assert malformed.status_code == 401 and "malformed" in malformed.json()["detail"]
        by_hand = http.post("/v1/skills", json=skill("FindLake").model_dump(mode="json"), headers=AUTH)
        assert by_hand.status_code == 201  # the bearer token, for people calling the API by hand


def test_a_signature_covers_method_target_body_time_and_nonce():
    key, body = signing_key(TOKEN), b'{"a": 1}'
    header = signature(key, "PATCH", b"/v1/proposals/3?x=1", body, 1_000, "ab" * 16)
    assert verify(key, "PATCH", b"/v1/proposals/3?x=1", body, header, 1_010) == (1_000, "ab" * 16)
    for method, target, changed in (
        ("POST", b"/v1/proposals/3?x=1", body),
        ("PATCH", b"/v1/proposals/4?x=1", body),
        ("PATCH", b"/v1/proposals/3?x=2", body),
        ("PATCH", b"/v1/proposals/3?x=1", b"{}"),
    ):
        with pytest.raises(SignatureError, match="does not match"):
            verify(key, method, target, changed, header, 1_010)
    with pytest.raises(SignatureError, match="does not match"):
        verify(key, "PATCH", b"/v1/proposals/3?x=1", body, header.replace("n=" + "ab" * 16, "n=" + "cd" * 16), 1_010)


def test_the_typed_client_signs_and_retries_with_a_fresh_nonce(sqlite_url):
    with live_archive(sqlite_url) as server, ArchiveClient(server.url, TOKEN, attempts=2) as client:
        add_seed(client)
        first = client.create_skill(skill("MineWood", "FindTree"))
        again = client.create_skill(skill("MineWood", "FindTree"))  # the same write, signed anew: idempotent
        assert first.name == again.name == "MineWood"
    with (
        live_archive(sqlite_url) as server,
        ArchiveClient(server.url, "another-run-token-0123456789abcdef", attempts=1) as other,
    ):
        with pytest.raises(ArchiveError):
            other.create_skill(skill("CraftTable", "MineWood"))


def test_a_nonce_the_database_cannot_record_is_a_retryable_503(sqlite_url, monkeypatch):
    import sqlite3

    from codesharp_archive import db

    monkeypatch.setattr(db, "SQLITE_BUSY_TIMEOUT_MS", 50)
    key, body = signing_key(TOKEN), skill("FindTree").model_dump_json().encode()
    with live_archive(sqlite_url) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        locker = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), isolation_level=None)
        locker.execute("BEGIN EXCLUSIVE")  # another writer holds the database
        try:
            busy = http.post(
                "/v1/skills",
                content=body,
                headers={
                    "Content-Type": "application/json",
                    SIGNATURE_HEADER: signature(key, "POST", b"/v1/skills", body),
                },
            )
        finally:
            locker.execute("ROLLBACK")
            locker.close()
        assert (
            busy.status_code == 503 and busy.headers["retry-after"] == "1" and "retry shortly" in busy.json()["detail"]
        )
        retried = http.post(
            "/v1/skills",
            content=body,
            headers={"Content-Type": "application/json", SIGNATURE_HEADER: signature(key, "POST", b"/v1/skills", body)},
        )
        assert retried.status_code == 201


def test_a_signed_write_commits_with_its_nonce_in_one_transaction(db_url):
    """Each signed write is one committed transaction holding its nonce; a signed request
    that wrote nothing (a conflict) has its nonce recorded before its answer; either sent
    again is refused as a replay and changes nothing."""
    from sqlalchemy import event, func, select

    from codesharp.localserver import ThreadedServer
    from codesharp_archive.app import create_app
    from codesharp_archive.models import SeenNonce, Skill
    from codesharp_archive.settings import ArchiveSettings

    app = create_app(ArchiveSettings(db=db_url, token=TOKEN))
    commits: list[int] = []
    event.listen(app.state.engine, "commit", lambda _connection: commits.append(1))
    store, key = app.state.store, signing_key(TOKEN)

    def counted(model) -> int:
        return store.read(lambda session: session.scalar(select(func.count()).select_from(model)))

    def signed(body: bytes) -> dict[str, str]:
        return {"Content-Type": "application/json", SIGNATURE_HEADER: signature(key, "POST", b"/v1/skills", body)}

    with ThreadedServer(app) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        body = skill("FindTree").model_dump_json().encode()
        headers = signed(body)
        before = len(commits)
        assert http.post("/v1/skills", content=body, headers=headers).status_code == 201
        assert len(commits) - before == 1 and counted(SeenNonce) == 1
        replayed = http.post("/v1/skills", content=body, headers=headers)
        assert replayed.status_code == 401 and "replayed request is refused" in replayed.json()["detail"]
        assert replayed.headers["www-authenticate"] == "Bearer" and counted(Skill) == 1

        body = skill("FindTree", code="class Skill:  # other code\n    pass\n").model_dump_json().encode()
        headers = signed(body)
        conflict = http.post("/v1/skills", content=body, headers=headers)
        assert conflict.status_code == 409 and counted(SeenNonce) == 2  # recorded before the refusal was sent
        again = http.post("/v1/skills", content=body, headers=headers)
        assert again.status_code == 401 and "replayed request is refused" in again.json()["detail"]
        assert counted(Skill) == 1 and counted(SeenNonce) == 2
