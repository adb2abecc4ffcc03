"""The ``codesharp archive`` and ``codesharp bench archive`` commands as real processes."""

import json
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest
from archive_data import add_seed, skill
from conftest import TOKEN, free_port

from codesharp.clients.archive import ArchiveClient, ArchiveUnavailable

pytestmark = pytest.mark.slow
CLI = [sys.executable, "-m", "codesharp.cli"]


def codesharp(*args, env=None, timeout=120):
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})}
    )


class Served:
    def __init__(self, db, token=TOKEN, host="127.0.0.1"):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = (
            {**os.environ, "CODESHARP_ARCHIVE_TOKEN": token}
            if token
            else {k: v for k, v in os.environ.items() if k != "CODESHARP_ARCHIVE_TOKEN"}
        )
        self.proc = subprocess.Popen(
            [*CLI, "archive", "serve", "--db", db, "--host", host, "--port", str(self.port)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )

    def wait_ready(self):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.proc.stderr.read().decode()
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.TransportError:
                time.sleep(0.1)
        raise AssertionError("server never ready")

    def kill(self, sig=signal.SIGTERM):
        os.killpg(self.proc.pid, sig)
        self.proc.wait(timeout=30)


def test_serve_migrates_then_answers(tmp_path):
    server = Served(f"sqlite:///{tmp_path}/new.db").wait_ready()
    try:
        assert httpx.get(server.url + "/v1/skills").json() == {"items": [], "next_cursor": None}
        assert httpx.post(server.url + "/v1/skills", json={}).status_code == 401
    finally:
        server.kill()


def test_serve_binds_its_own_port_and_proves_it_holds_the_token(tmp_path):
    from codesharp.schemas.archive import identity_proof

    port_file = tmp_path / "archive.port"
    proc = subprocess.Popen(
        [*CLI, "archive", "serve", "--db", f"sqlite:///{tmp_path}/a.db", "--port", "0", "--port-file", str(port_file)],
        env={**os.environ, "CODESHARP_ARCHIVE_TOKEN": TOKEN},
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not port_file.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read().decode()
            time.sleep(0.1)
        url = f"http://127.0.0.1:{int(port_file.read_text())}"
        assert httpx.get(url + "/readyz", timeout=5).status_code == 200
        proof = httpx.get(url + "/v1/identity", params={"challenge": "ab" * 16}, timeout=5).json()["proof"]
        assert proof == identity_proof(TOKEN, "ab" * 16)
        assert httpx.get(url + "/v1/identity", params={"challenge": "not hex"}, timeout=5).status_code == 422
        with ArchiveClient(url, TOKEN) as client:
            client.create_skill(skill("FindTree"))
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    assert f"on {url}" in proc.stderr.read().decode()


def test_an_outage_longer_than_the_retries_is_waited_out_and_said(tmp_path):
    """The archive process is stopped (SIGSTOP) for longer than the client's retries last:
    a patient client says so, waits, and its write lands once when the archive answers."""
    import threading

    server = Served(f"sqlite:///{tmp_path}/a.db").wait_ready()
    outages: list[float] = []
    try:
        with ArchiveClient(
            server.url,
            TOKEN,
            attempts=2,
            max_wait=0.05,
            timeout=0.5,
            patience_s=120,
            on_outage=lambda _error, waited: outages.append(waited),
        ) as client:
            client.ready()
            os.killpg(server.proc.pid, signal.SIGSTOP)
            threading.Timer(4.0, os.killpg, (server.proc.pid, signal.SIGCONT)).start()
            started = time.monotonic()
            created = client.create_skill(skill("FindTree"))
            assert time.monotonic() - started >= 3.5 and outages and created.name == "FindTree"
            assert [k.name for k in client.list_skills().items] == ["FindTree"]
        with ArchiveClient(server.url, TOKEN, attempts=2, max_wait=0.05, timeout=0.5, patience_s=1.5) as impatient:
            os.killpg(server.proc.pid, signal.SIGSTOP)
            try:
                with pytest.raises(ArchiveUnavailable):
                    impatient.list_skills()  # patience spent: the error reaches the caller
            finally:
                os.killpg(server.proc.pid, signal.SIGCONT)
    finally:
        server.kill()


def test_serve_refuses_public_bind_without_token(tmp_path):
    result = codesharp(
        "archive",
        "serve",
        "--db",
        f"sqlite:///{tmp_path}/a.db",
        "--host",
        "0.0.0.0",
        env={"CODESHARP_ARCHIVE_TOKEN": ""},
    )
    assert result.returncode == 2 and "CODESHARP_ARCHIVE_TOKEN" in result.stderr


def test_serve_explains_a_bad_database_url():
    result = codesharp("archive", "serve", "--db", "mysql://x@y/z")
    assert result.returncode == 2 and "unsupported database" in result.stderr


def test_kill_9_loses_no_committed_write(tmp_path):
    db = f"sqlite:///{tmp_path}/k.db"
    server = Served(db).wait_ready()
    with ArchiveClient(server.url, TOKEN) as client:
        add_seed(client)
    server.kill(signal.SIGKILL)
    again = Served(db).wait_ready()
    try:
        with ArchiveClient(again.url, TOKEN) as client:
            assert len(client.list_skills().items) == 3
            client.create_skill(skill("MineWood", "FindTree"))
    finally:
        again.kill()


def test_export_and_import_commands(tmp_path):
    source = f"sqlite:///{tmp_path}/src.db"
    server = Served(source).wait_ready()
    try:
        with ArchiveClient(server.url, TOKEN) as client:
            add_seed(client)
            client.create_skill(skill("MineWood", "FindTree"))
        out = tmp_path / "archive.json"
        assert codesharp("archive", "export", "--url", server.url, "-o", str(out)).returncode == 0
    finally:
        server.kill()
    assert [sk["name"] for sk in json.loads(out.read_text())["skills"]] == [
        "FindTree",
        "FindLake",
        "FindCow",
        "MineWood",
    ]
    target = f"sqlite:///{tmp_path}/dst.db"
    first = codesharp("archive", "import", str(out), "--db", target)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["skills_created"] == 4
    assert json.loads(codesharp("archive", "import", str(out), "--db", target).stdout)["skills_created"] == 0
    exported = codesharp("archive", "export", "--db", target)
    assert [sk["name"] for sk in json.loads(exported.stdout)["skills"]][-1] == "MineWood"
    (tmp_path / "junk.json").write_text('{"skills": "nope"}')
    junk = codesharp("archive", "import", str(tmp_path / "junk.json"), "--db", target)
    assert junk.returncode == 2 and "not an archive document" in junk.stderr


def test_bench_archive_prints_json_figures(tmp_path):
    result = codesharp(
        "bench",
        "archive",
        "--db",
        f"sqlite:///{tmp_path}/b.db",
        "--skills",
        "10",
        "--versions",
        "2",
        "--seconds",
        "1",
        "--readers",
        "2",
        "--workers",
        "1",
        "--json",
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert {"rps", "p50_ms", "p99_ms", "errors"} <= set(figures)
    assert figures["rps"] > 0 and figures["errors"] == 0 and figures["skills"] == 10
    assert figures["writes"] > 0 and figures["write_errors"] == 0  # signed, as the run signs them
