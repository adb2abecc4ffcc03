"""``codesharp run`` on the deployment's parts instead of the embedded ones: an FM server
speaking the OpenAI protocol over HTTP (``--fm openai``; the fake server, scripted like
a model that also writes gibberish), an archive service already running on PostgreSQL
(``--archive-url``, its token in the environment), and a Ray cluster started beforehand
with ``ray start`` (``--ray-address``)."""

import contextlib
import json
import os
import re
import shutil
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from codesharp.fm.fake_server import Step
from codesharp.sharp.library import library_by_name
from conftest import new_database
from run_setup import TINY_RUN, archive_state

pytestmark = pytest.mark.slow

SEED_INDICES = {"FindTree": 0, "FindLake": 1, "FindCow": 2}
PROPOSAL = """</proposal_start>
"Skill Name": "MineWood",
"Skill Type": "Resource Gathering",
"Skill Description": "Collect wood from a tree.",
"Assigned Reward": "1",
"Success Condition": "cur.inventory.wood > prev.inventory.wood",
"Starting Conditions": {"Condition 1": ["is_near_block(cur, BlockType.TREE.value)", "FindTree"]}
</proposal_end>"""
JUDGE = """</decision_start>
[{"Skill Names": "MineWood", "Proposal Index": 0, "Decision Reason": "Wood unlocks crafting."}]
</decision_end>"""


def implementation(index: int) -> str:
    code = library_by_name()["MineWood"].to_code(index, SEED_INDICES)
    return (f'</start_proposal>\n"Skill Name": "MineWood",\n"Skill Index": "{index}",\n'
            f'"Skill Description": "Collect wood.",\n"Skill Function": ```python\n{code}```\n</end_proposal>')


class ScriptedModel:
    """Answers by role, as a model would: the first proposal is MineWood, later ones gibberish."""

    def __init__(self):
        self.proposals = 0

    def __call__(self, body: dict) -> Step:
        prompt = body["messages"][1]["content"]  # after the system message
        if prompt.startswith("You teach an agent"):
            self.proposals += 1
            return Step(content=PROPOSAL if self.proposals == 1 else "I like trains. </proposal_start> {{{")
        if prompt.startswith("You are a JAX programmer"):
            return Step(content=implementation(int(re.search(r"Use index (\d+)", prompt).group(1))))
        if prompt.startswith("You decide which new skills"):
            return Step(content=JUDGE)
        return Step(content="no idea")


@pytest.fixture
def postgres_url(request, tmp_path):
    yield from new_database("postgresql", tmp_path, request)


@pytest.fixture
def ray_cluster(tmp_path):
    """A Ray head started with ``ray start --head --block`` in a session of its own, and
    stopped by its PID (its daemons die with it; whatever is left of its process group is
    killed): never ``ray stop``, which would stop every Ray on the machine. Its temporary
    directory is its own (short: Ray's socket paths have a length limit), so the address
    file ``ray start`` writes there does not make later ``ray.init()`` calls join it. Its
    authentication token is its own too (a file in the test's directory; ``ray start`` makes
    none, and ``~/.ray/auth_token`` may not exist yet): yields the address and the
    environment a driver needs to join it."""
    from codesharp.localserver import free_port

    port, log_path, token_path = free_port(), tmp_path / "ray-head.log", tmp_path / "ray_token"
    token_path.write_text(secrets.token_hex(32))
    token_path.chmod(0o600)
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_path)}
    env.pop("RAY_AUTH_TOKEN", None)
    temp_dir = tempfile.mkdtemp(prefix="cs-ray-")
    with log_path.open("w") as log:
        head = subprocess.Popen([Path(sys.executable).parent / "ray", "start", "--head", f"--port={port}", "--num-cpus=2",
                                 "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp_dir}",
                                 "--block"], stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    _wait_started(head, lambda: "Ray runtime started" in log_path.read_text(), log_path, "ray start --head")
    yield f"127.0.0.1:{port}", env
    _stop_group(head)
    shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.fixture
def archive_service(postgres_url, tmp_path):
    """``codesharp archive serve`` on the PostgreSQL database (migrations, then serving),
    as the compose file runs it: yields its URL and write token."""
    token, port_file, log_path = secrets.token_hex(24), tmp_path / "archive.port", tmp_path / "archive.log"
    with log_path.open("w") as log:
        server = subprocess.Popen([sys.executable, "-m", "codesharp.cli", "archive", "serve", "--db", postgres_url,
                                   "--port", "0", "--port-file", str(port_file)],
                                  env={**os.environ, "CODESHARP_ARCHIVE_TOKEN": token}, stdout=log, stderr=subprocess.STDOUT,
                                  start_new_session=True)
    _wait_started(server, port_file.exists, log_path, "the archive service")
    yield f"http://127.0.0.1:{int(port_file.read_text())}", token
    _stop_group(server)


def _wait_started(process: subprocess.Popen, ready, log_path: Path, what: str) -> None:
    """Until ``ready()``; a process that exits or takes over 120 s fails the test with its log."""
    deadline = time.monotonic() + 120
    while not ready():
        if process.poll() is not None or time.monotonic() > deadline:
            _stop_group(process)
            pytest.fail(f"{what} did not start:\n{log_path.read_text()[-4000:]}")
        time.sleep(0.3)


def _stop_group(head: subprocess.Popen) -> None:
    if head.poll() is None:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(head.pid, signal.SIGKILL)
    head.wait(timeout=30)


def test_a_run_on_an_openai_server_a_running_archive_and_an_existing_ray_cluster(fake, postgres_url, archive_service,
                                                                                 ray_cluster, tmp_path):
    fake.responder = ScriptedModel()
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_RUN.replace("proposals = 4", "proposals = 2").replace("mutation_start = 2", "mutation_start = 5"))
    run_dir, (address, env), (archive_url, token) = tmp_path / "run", ray_cluster, archive_service
    done = subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "run", "--json", "--config", str(config), "--run-dir", str(run_dir),
         "--iterations", "1", "--fm", "openai", "--fm-base-url", fake.url, "--fm-model", "fake-model",
         "--archive-url", archive_url, "--ray-address", address], capture_output=True, text=True, timeout=600,
        env={**env, "CODESHARP_ARCHIVE_TOKEN": token})
    assert done.returncode == 0, done.stderr[-5000:]
    finished = json.loads(done.stdout.strip().splitlines()[-1])
    state = archive_state(postgres_url)
    assert (finished["skills_before"], finished["skills_after"]) == (3, 4)
    assert not (run_dir / "archive.db").exists() and not (run_dir / "archive.port").exists()  # no archive of its own
    assert json.loads((run_dir / "run.json").read_text())["token"] is None  # the service's token stays in the env
    assert state["skills"]["MineWood"][0] == 3 and state["iterations"] == [(1, "completed")]
    outcomes = sorted(p.status.value for p in state["proposals"])
    assert outcomes == ["accepted", "implement_failed"]  # MineWood, and the gibberish kept with its error
    assert state["fm_calls"] >= 4 and fake.requests  # proposer x2, implementor, judge: over HTTP
    assert (run_dir / "fm-cache.sqlite").exists()
