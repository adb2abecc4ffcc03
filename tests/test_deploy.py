"""The compose topology, validated with Debian's docker-compose (no Docker engine runs
here), and the commands its services and images run, checked against the CLIs they call."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SECRETS = {"CODESHARP_ARCHIVE_TOKEN": "t0ken", "CODESHARP_DB_PASSWORD": "pw", "CODESHARP_RAY_TOKEN": "r" * 64}
PROFILES = {
    "": {"postgres", "archive", "ray-head", "ray-worker", "run", "tensorboard"},
    "gpu": {"ray-worker-gpu"},
    "vllm": {"ray-worker-gpu", "vllm"},
    "ollama": {"ollama"},
}


def compose_config(env, *args: str):
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.fail("docker-compose is missing: apt-get install docker-compose (.ci/run installs it)", pytrace=False)
    return subprocess.run(
        [binary, "-f", str(ROOT / "docker-compose.yml"), *args, "config"],
        capture_output=True,
        text=True,
        env={k: v for k, v in {**os.environ, **env}.items() if v is not None},
        timeout=60,
        cwd=ROOT,
    )


def _port(port) -> tuple[str, int]:
    """(host address, container port) of a published port, in either syntax compose writes."""
    if isinstance(port, dict):
        return port.get("host_ip", "0.0.0.0"), int(port["target"])
    parts = str(port).split(":")
    return (parts[0] if len(parts) == 3 else "0.0.0.0"), int(parts[-1].split("/")[0])


def resolved(profile: str = "") -> dict:
    result = compose_config(SECRETS, *(("--profile", profile) if profile else ()))
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_is_valid_and_wires_the_services(profile):
    services = resolved(profile)["services"]
    assert PROFILES[""] | PROFILES[profile] <= set(services)
    archive = services["archive"]["environment"]
    assert archive["CODESHARP_ARCHIVE_DB"] == "postgresql+psycopg://codesharp:pw@postgres:5432/codesharp"
    assert services["archive"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    run = services["run"]
    command = " ".join(run["command"])
    assert "--archive-url http://archive:8600 --ray-address ray-head:6379" in command
    assert "--resume-if-exists --run-dir /runs/compose" in command and run["restart"] == "on-failure"
    assert run["environment"]["RAY_AUTH_TOKEN"] == services["ray-head"]["environment"]["RAY_AUTH_TOKEN"] == "r" * 64
    for name, service in services.items():  # every long-running service restarts and says whether it is healthy
        assert service.get("restart") in ("unless-stopped", "on-failure"), name
        assert service.get("healthcheck", {}).get("test"), name
        for port in service.get("ports", []):  # nothing listens beyond the host's loopback
            assert _port(port)[0] == "127.0.0.1", (name, port)
    if profile in ("gpu", "vllm"):
        for name in ("ray-worker-gpu", *(("vllm",) if profile == "vllm" else ())):
            (device,) = services[name]["deploy"]["resources"]["reservations"]["devices"]
            assert device["driver"] == "nvidia" and "gpu" in device["capabilities"]
    for name in {"ray-worker", "ray-worker-gpu"} & set(services):  # where the sandbox checks run
        worker = services[name]
        assert worker["read_only"] and worker["cap_drop"] == ["ALL"] and worker["mem_limit"]
        assert "no-new-privileges:true" in worker["security_opt"]
        assert any(o.replace(":", "=", 1) == "seccomp=./deploy/seccomp/sandbox.json" for o in worker["security_opt"])
        assert any(t.startswith("/tmp:") for t in worker["tmpfs"])
    runtime_images = {services[n]["image"] for n in ("ray-head", "ray-worker", "run", "tensorboard")}
    assert runtime_images == {"codesharp-runtime:0.1.0"}  # one runtime, so one Python and one Ray everywhere


def test_the_ray_gcs_port_stays_inside_and_the_dashboard_on_loopback():
    services = resolved()["services"]
    published = [p for s in services.values() for p in s.get("ports", [])]
    assert {_port(p)[1] for p in published} == {8600, 8265, 6006}  # archive, dashboard + job API, TensorBoard
    assert "--dashboard-host=0.0.0.0" in services["ray-head"]["command"]  # inside the network; published on loopback


@pytest.mark.parametrize("missing", sorted(SECRETS))
def test_compose_refuses_to_start_without_each_secret(missing):
    result = compose_config({**SECRETS, missing: None})
    assert result.returncode != 0 and missing in result.stderr


def test_env_example_names_every_variable_the_compose_file_reads():
    text = (ROOT / "docker-compose.yml").read_text()
    read = set(re.findall(r"(?<!\$)\$\{([A-Z_][A-Z0-9_]*)", text))
    named = {
        line.split("=", 1)[0]
        for line in (ROOT / ".env.example").read_text().splitlines()
        if line and not line.startswith("#")
    }
    assert read <= named, read - named


def _commands() -> list[list[str]]:
    """Every codesharp and ray command line the compose file and the Dockerfiles run."""
    found = []
    for service in resolved("vllm")["services"].values():
        command = service.get("command")
        if isinstance(command, list):
            found.append(command)
        test = service.get("healthcheck", {}).get("test", [])
        if test[:1] == ["CMD"]:
            found.append(test[1:])
    for dockerfile in (ROOT / "deploy").glob("*.Dockerfile"):
        for line in dockerfile.read_text().splitlines():
            if line.startswith("CMD ["):
                found.append(json.loads(line[4:]))
    return [c for c in found if c and c[0] in ("codesharp", "ray")]


def _help(command: list[str]) -> str:
    words = [w for w in command if not w.startswith("-")]
    sub = words[:3] if words[:2] == ["codesharp", "archive"] else words[:2]
    binary = (
        [sys.executable, "-m", "codesharp.cli"] if sub[0] == "codesharp" else [str(Path(sys.executable).parent / "ray")]
    )
    result = subprocess.run([*binary, *sub[1:], "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, (command, result.stderr[-2000:])
    return result.stdout


def test_every_command_the_services_and_images_run_exists_with_its_options():
    commands = _commands()
    assert {tuple(c[:3]) for c in commands} >= {
        ("codesharp", "archive", "serve"),
        ("ray", "start", "--head"),
        ("codesharp", "run", "--json"),
        ("ray", "health-check", "--address"),
    }
    for command in commands:
        text = _help(command)
        for option in (w.split("=", 1)[0] for w in command if w.startswith("--")):
            assert option in text, (command, option)
