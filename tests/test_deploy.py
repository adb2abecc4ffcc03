"""The compose topology, validated with docker-compose (no Docker engine runs here)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def compose_config(env):
    binary = shutil.which("docker-compose")
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose is missing in CI; .ci/run installs Debian's package")
        pytest.skip("docker-compose is not installed (apt-get install docker-compose)")
    return subprocess.run([binary, "-f", str(ROOT / "docker-compose.yml"), "config"], capture_output=True, text=True,
                          env={k: v for k, v in {**os.environ, **env}.items() if v is not None}, timeout=60)


def test_compose_file_is_valid_and_wires_the_archive_to_postgres():
    result = compose_config({"CODESHARP_ARCHIVE_TOKEN": "t0ken"})
    assert result.returncode == 0, result.stderr
    assert "postgresql+psycopg://codesharp:codesharp@postgres:5432/codesharp" in result.stdout
    assert "service_healthy" in result.stdout and "/readyz" in result.stdout


def test_compose_refuses_to_start_without_a_write_token():
    result = compose_config({"CODESHARP_ARCHIVE_TOKEN": None})
    assert result.returncode != 0 and "CODESHARP_ARCHIVE_TOKEN" in result.stderr
