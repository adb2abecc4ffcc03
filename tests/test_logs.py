"""Log lines of the components: text, or JSON lines with the event's context."""

import io
import json
import os
import signal
import subprocess
import sys
import time

from codesharp.logs import configure, logger


def test_json_lines_carry_the_component_and_the_context(monkeypatch):
    monkeypatch.setenv("CODESHARP_LOG_FORMAT", "json")
    stream = io.StringIO()
    configure("loop", stream=stream)
    logger("loop").info("accepted %s", "MineWood", extra={"run": "r1", "iteration": 3, "skill": "MineWood"})
    logger("loop").debug("not shown at INFO")
    (line,) = stream.getvalue().splitlines()
    record = json.loads(line)
    assert (
        record["message"] == "accepted MineWood" and record["level"] == "INFO" and record["logger"] == "codesharp.loop"
    )
    assert (record["component"], record["run"], record["iteration"], record["skill"]) == ("loop", "r1", 3, "MineWood")


def test_text_lines_show_the_context(monkeypatch):
    monkeypatch.delenv("CODESHARP_LOG_FORMAT", raising=False)
    stream = io.StringIO()
    configure("run", stream=stream)
    logger("run").warning("the archive service exited (%s)", -9, extra={"iteration": 2})
    assert stream.getvalue().rstrip().endswith("WARNING codesharp.run: the archive service exited (-9) [iteration=2]")


def test_the_archive_service_logs_json_lines(tmp_path):
    port_file = tmp_path / "archive.port"
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "archive",
            "serve",
            "--db",
            f"sqlite:///{tmp_path}/a.db",
            "--port",
            "0",
            "--port-file",
            str(port_file),
            "--log-level",
            "info",
        ],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "CODESHARP_LOG_FORMAT": "json", "CODESHARP_ARCHIVE_TOKEN": "t" * 24},
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not port_file.exists():
            assert server.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        import httpx

        httpx.get(f"http://127.0.0.1:{int(port_file.read_text())}/healthz", timeout=10)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    records = [json.loads(line) for line in server.stderr.read().splitlines() if line.strip()]
    assert records and all(r["component"] == "archive" for r in records)
    assert any(r["message"].startswith("serving sqlite:///") for r in records)
    assert any("GET /healthz" in r["message"] for r in records)  # uvicorn's access log, through the same handler
