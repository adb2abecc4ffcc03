"""The compose deployment without a Docker engine: each service of docker-compose.yml (as
``docker-compose config`` resolves it, with the environment a user's .env gives) runs as a
local process with its own command line and environment, the service host names mapped to
127.0.0.1. What differs from containers, and only that:

- the ``postgres`` service is this machine's PostgreSQL server (a fresh database);
- each published or internal port is a free port of this machine (two tests may run at
  once), ``0.0.0.0`` is 127.0.0.1 (nothing listens beyond loopback), ``/runs`` a temporary
  directory;
- the two Ray nodes share one machine, so each gets its own temporary directory, node
  address 127.0.0.1 and free ports for its per-node agents (``ray start`` options);
- the FM is the fake OpenAI-compatible server, as ``--profile vllm`` would serve one
  (``CODESHARP_FM=openai`` and its URL, set as in .env), scripted to also write gibberish.

Then: the ``run`` service's command grows the archive (queried over REST) on the Ray
cluster (its dashboard answering), is killed and restarted with the same command, which
resumes; a Ray job submitted to the head's job API with a deterministic submission id
resumes the same run for one more iteration, a second submission with that id is refused,
and the job's status and logs are read back through the job API. Every healthcheck the
file declares for these services passes. Only processes this test started are stopped.
"""

import contextlib
import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import pytest
import yaml
from conftest import new_database
from run_setup import COMPILE_WAIT_S, RUN_MODULE_TIMEOUT_S, TINY_RUN, Run, archive_state, start_service, stop_group
from test_deploy import compose_config

from codesharp.fm.fake_server import FakeFM, Step
from codesharp.localserver import ThreadedServer, free_port
from codesharp.sharp.library import library_by_name

pytestmark = [pytest.mark.slow, pytest.mark.timeout(RUN_MODULE_TIMEOUT_S)]

BIN = Path(sys.executable).parent
RUN_NAME = "compose-test"
JOB_ID = f"codesharp-{RUN_NAME}"
SEED_INDICES = {"FindTree": 0, "FindLake": 1, "FindCow": 2}
PROPOSAL = """</proposal_start>
"Skill Name": "MineWood",
"Skill Type": "Resource Gathering",
"Skill Description": "Collect wood from a tree.",
"Assigned Reward": "1",
"Success Condition": "cur.inventory.wood > prev.inventory.wood",
"Starting Conditions": {"Condition 1": ["is_near_block(cur, BlockType.TREE.value)", "FindTree"]}
</proposal_end>"""
# MineWood again with a 2^18-element int32 constant: a certified 1.4 MB artifact, over the
# archive's 1 MiB request limit in this stack, so its write is refused (issue 39, point 2).
PROPOSAL_BIG = PROPOSAL.replace('"MineWood"', '"MineWoodBig"')
BIG_SUCCESS = (
    "(cur.inventory.wood > prev.inventory.wood) & "
    "(jnp.asarray(list(range(262144)), dtype=jnp.int32)[cur.inventory.wood] >= 0)"
)
ARCHIVE_LIMIT = 1 << 20


def judge(prompt: str) -> str:
    """Keeps every candidate."""
    picks = [
        {"Skill Names": name, "Proposal Index": int(i), "Decision Reason": "Wood unlocks crafting."}
        for i, name in re.findall(r"^Candidate (\d+): (\w+) \(", prompt, re.M)
    ]
    return f"</decision_start>\n{json.dumps(picks)}\n</decision_end>"


def implementation(index: int, name: str) -> str:
    code = library_by_name()["MineWood"].to_code(index, SEED_INDICES)
    if name == "MineWoodBig":
        code = code.replace("success = cur.inventory.wood > prev.inventory.wood", f"success = {BIG_SUCCESS}")
    return (
        f'</start_proposal>\n"Skill Name": "{name}",\n"Skill Index": "{index}",\n'
        f'"Skill Description": "Collect wood.",\n"Skill Function": ```python\n{code}```\n</end_proposal>'
    )


class ScriptedModel:
    """Answers by role, as a model would: the first proposals are MineWood and MineWoodBig,
    later ones gibberish."""

    def __init__(self):
        self.proposals = 0

    def __call__(self, body: dict) -> Step:
        prompt = body["messages"][1]["content"]  # after the system message
        if prompt.startswith("You teach an agent"):
            self.proposals += 1
            return Step(
                content={1: PROPOSAL, 2: PROPOSAL_BIG}.get(self.proposals, "I like trains. </proposal_start> {{{")
            )
        if prompt.startswith("You are a JAX programmer"):
            name = "MineWoodBig" if "MineWoodBig" in prompt else "MineWood"
            return Step(content=implementation(int(re.search(r"Use index (\d+)", prompt).group(1)), name))
        if prompt.startswith("You decide which new skills"):
            return Step(content=judge(prompt))
        return Step(content="no idea")


class Localised:
    """Maps a compose service's command and environment onto this machine (the module
    docstring says how): ``ports`` maps (service, container port) to a local port."""

    def __init__(self, runs: Path):
        self.runs = runs
        self.ports = {("archive", 8600): free_port(), ("ray-head", 6379): free_port(), ("ray-head", 8265): free_port()}

    def word(self, word: str, service: str, previous: str = "") -> str:
        for (host, port), local in self.ports.items():
            names = f"(?:{host}|127\\.0\\.0\\.1)" if host == service else host  # its own port, from inside
            word = re.sub(rf"\b{names}:{port}(?!\d)", f"127.0.0.1:{local}", word)
        own = re.fullmatch(r"(--[a-z-]*port=)(\d+)", word)
        if own and (service, int(own.group(2))) in self.ports:
            word = own.group(1) + str(self.ports[service, int(own.group(2))])
        if previous == "--port" and word.isdigit() and (service, int(word)) in self.ports:
            word = str(self.ports[service, int(word)])
        word = word.replace("0.0.0.0", "127.0.0.1").replace("$$", "$")  # config keeps $$; a container gets $
        return str(self.runs) + word[len("/runs") :] if word.startswith("/runs") else word

    def command(self, service: str, words: list[str]) -> list[str]:
        return [self.word(w, service, words[i - 1] if i else "") for i, w in enumerate(words)]

    def env(self, service: dict, name: str) -> dict:
        base = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "CODESHARP_"))}
        given = {k: self.word("" if v is None else str(v), name) for k, v in (service.get("environment") or {}).items()}
        return {**base, **given, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


def _ray_node_options(temp_dir: str) -> list[str]:
    """What two Ray nodes on one machine need apart: their own temporary directory, the
    loopback address, and free ports for the per-node agents."""
    return [
        f"--temp-dir={temp_dir}",
        "--node-ip-address=127.0.0.1",
        f"--dashboard-agent-listen-port={free_port()}",
        f"--dashboard-agent-grpc-port={free_port()}",
        f"--metrics-export-port={free_port()}",
        f"--runtime-env-agent-port={free_port()}",
    ]


def _healthy(service: dict, local: Localised, name: str) -> subprocess.CompletedProcess:
    test = service["healthcheck"]["test"]
    if test[0] == "CMD":
        command = local.command(name, test[1:])
    else:  # CMD-SHELL
        command = ["sh", "-c", local.word(test[1], name).replace(" /runs/", f" {local.runs}/")]
    return subprocess.run(command, capture_output=True, text=True, timeout=60, env=local.env(service, name))


def _job(local: Localised, env: dict, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    address = f"http://127.0.0.1:{local.ports['ray-head', 8265]}"
    return subprocess.run(
        [str(BIN / "ray"), "job", *args[:1], "--address", address, *args[1:]],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _job_info(local: Localised, token: str) -> httpx.Response:
    """The job as the dashboard shows it (its job API, with the cluster's token)."""
    return httpx.get(
        f"http://127.0.0.1:{local.ports['ray-head', 8265]}/api/jobs/{JOB_ID}",
        timeout=30,
        headers={"Authorization": f"Bearer {token}"},
    )


@pytest.fixture(scope="module")
def stack(tmp_path_factory, request):
    """The services of docker-compose.yml as local processes; yields what the tests read."""
    tmp = tmp_path_factory.mktemp("compose")
    runs = tmp / "runs"
    runs.mkdir()
    fm = FakeFM()
    fm.responder = ScriptedModel()
    tokens = {
        "CODESHARP_ARCHIVE_TOKEN": secrets.token_hex(24),
        "CODESHARP_DB_PASSWORD": secrets.token_hex(12),
        "CODESHARP_RAY_TOKEN": secrets.token_hex(32),
    }
    with ThreadedServer(fm.app()) as fm_server:
        user_env = {
            **tokens,
            "CODESHARP_FM": "openai",
            "CODESHARP_FM_BASE_URL": fm_server.url + "/v1",
            "CODESHARP_FM_MODEL": "fake-model",
            "CODESHARP_RUN_NAME": RUN_NAME,
            "CODESHARP_CONFIG": "/runs/tiny.toml",
        }
        resolved = compose_config(user_env)
        assert resolved.returncode == 0, resolved.stderr
        services = yaml.safe_load(resolved.stdout)["services"]
        (runs / "tiny.toml").write_text(
            TINY_RUN.replace("proposals = 4", "proposals = 2").replace(
                "mutation_start = 2", "mutation_start = 5\niterations = 2"
            )
        )
        database = new_database("postgresql", tmp, request)
        db_url = next(database)
        local = Localised(runs)
        started, temp_dirs = [], [tempfile.mkdtemp(prefix="cs-rh-"), tempfile.mkdtemp(prefix="cs-rw-")]
        try:
            archive_env = {
                **local.env(services["archive"], "archive"),
                "CODESHARP_ARCHIVE_DB": db_url,
                "CODESHARP_ARCHIVE_MAX_BODY_BYTES": str(ARCHIVE_LIMIT),
            }
            archive_url = f"http://127.0.0.1:{local.ports['archive', 8600]}"

            def archive_ready() -> bool:
                try:
                    return httpx.get(f"{archive_url}/readyz", timeout=2).status_code == 200
                except httpx.TransportError:
                    return False

            started.append(
                start_service(
                    local.command("archive", services["archive"]["command"]),
                    tmp / "archive.log",
                    archive_ready,
                    "the archive service",
                    env=archive_env,
                )
            )
            head_log, worker_log = tmp / "ray-head.log", tmp / "ray-worker.log"
            head_env = local.env(services["ray-head"], "ray-head")
            started.append(
                start_service(
                    local.command("ray-head", services["ray-head"]["command"])
                    + _ray_node_options(temp_dirs[0])
                    + [f"--ray-client-server-port={free_port()}"],
                    head_log,
                    lambda: "Ray runtime started" in head_log.read_text(),
                    "the Ray head",
                    env=head_env,
                )
            )
            started.append(
                start_service(
                    local.command("ray-worker", services["ray-worker"]["command"]) + _ray_node_options(temp_dirs[1]),
                    worker_log,
                    lambda: "Ray runtime started" in worker_log.read_text(),
                    "the Ray worker",
                    env=local.env(services["ray-worker"], "ray-worker"),
                )
            )
            yield {
                "services": services,
                "local": local,
                "fm": fm,
                "archive_url": archive_url,
                "db": db_url,
                "tokens": tokens,
                "tmp": tmp,
                "runs": runs,
                "head_env": head_env,
            }
        finally:
            for process in reversed(started):
                stop_group(process)
            for path in temp_dirs:
                shutil.rmtree(path, ignore_errors=True)
            next(database, None)


@pytest.fixture(scope="module")
def compose_run(stack):
    """The ``run`` service's command: killed with SIGKILL once iteration 1's training epoch
    has completed (iteration 2 under way), then restarted with the same command, which
    resumes at iteration 2 and finishes the run."""
    services, local = stack["services"], stack["local"]
    command, env = local.command("run", services["run"]["command"]), local.env(services["run"], "run")
    log_path = stack["tmp"] / "run.log"
    with contextlib.ExitStack() as runs:  # a failing setup stops the runs it started
        first = runs.enter_context(Run(log_path=log_path, command=command, env=env))
        started = first.wait_for(event="started")
        first.wait_for(event="trained", iteration=1, timeout_s=COMPILE_WAIT_S)
        os.kill(first.process.pid, signal.SIGKILL)  # at once: a tiny iteration 2 takes only seconds
        first.finish()
        skills_mid_run = httpx.get(f"{stack['archive_url']}/v1/skills", timeout=30).json()  # the services outlive it
        dashboard = httpx.get(
            f"http://127.0.0.1:{local.ports['ray-head', 8265]}/api/version",
            timeout=30,
            headers={"Authorization": f"Bearer {stack['tokens']['CODESHARP_RAY_TOKEN']}"},
        )
        nodes = _job(local, env, "list")  # the job API answers (no job yet)
        second = runs.enter_context(Run(log_path=log_path, command=command, env=env))
        code = second.finish(timeout_s=COMPILE_WAIT_S)
        return {
            "command": command,
            "started": started,
            "first": first.events,
            "second": second.events,
            "code": code,
            "log": log_path,
            "skills_mid_run": skills_mid_run,
            "dashboard": dashboard,
            "nodes": nodes,
            "health": {
                name: _healthy(stack["services"][name], local, name)
                for name in ("archive", "ray-head", "ray-worker", "run")
            },
        }


def test_the_run_service_grows_the_archive_and_resumes_when_restarted(stack, compose_run):
    run = compose_run
    assert run["code"] == 0, run["log"].read_text()[-5000:]
    assert run["started"]["archive_url"] == stack["archive_url"] and run["started"]["fm"] == "openai"
    assert run["dashboard"].status_code == 200 and "ray_version" in run["dashboard"].json()
    assert run["nodes"].returncode == 0, run["nodes"].stderr
    resumed = next(e for e in run["second"] if e["event"] == "resumed")
    assert resumed["iteration"] == 2
    finished = run["second"][-1]
    assert finished["event"] == "finished" and finished["first_iteration"] == 2 and finished["skills_after"] == 4
    skills = httpx.get(f"{stack['archive_url']}/v1/skills", timeout=30).json()["items"]
    assert {s["name"] for s in skills} == {"FindTree", "FindLake", "FindCow", "MineWood"}  # grown, over REST
    assert len(run["skills_mid_run"]["items"]) == 4  # MineWood was accepted in iteration 1
    for name, health in run["health"].items():
        assert health.returncode == 0, (name, health.stdout[-2000:], health.stderr[-2000:])


def test_a_deployed_run_keeps_no_archive_or_token_of_its_own(stack, compose_run):
    assert compose_run["code"] == 0
    run_dir = stack["runs"] / RUN_NAME
    assert not (run_dir / "archive.db").exists() and not (run_dir / "archive.port").exists()
    assert "token" not in json.loads((run_dir / "run.json").read_text())  # the service's token stays in the env
    assert (run_dir / "fm-cache.sqlite").exists()
    state = archive_state(stack["db"])
    assert state["iterations"] == [(1, "completed"), (2, "completed")]
    outcomes = sorted(p.status.value for p in state["proposals"])
    assert outcomes.count("accepted") == 1 and set(outcomes) == {"accepted", "archive_refused", "implement_failed"}
    refused = next(p for p in state["proposals"] if p.status.value == "archive_refused")  # the run went on, and resumed
    assert refused.name == "MineWoodBig" and refused.error == (
        f"the archive refused the write (413): request body over the limit of {ARCHIVE_LIMIT} bytes"
    )
    assert state["fm_calls"] >= 4 and stack["fm"].requests  # proposer, implementor, judge: over HTTP


def test_a_ray_job_with_a_deterministic_id_resumes_the_run_and_is_never_submitted_twice(stack, compose_run):
    assert compose_run["code"] == 0
    local, env = stack["local"], stack["head_env"]
    entrypoint = [*compose_run["command"], "--iterations", "3"]  # the same run, one more iteration
    submitted = _job(local, env, "submit", "--submission-id", JOB_ID, "--no-wait", "--", *entrypoint)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    again = _job(local, env, "submit", "--submission-id", JOB_ID, "--no-wait", "--", *entrypoint)
    token, deadline = stack["tokens"]["CODESHARP_RAY_TOKEN"], time.monotonic() + 900
    while (status := _job_info(local, token).json()["status"]) in (
        "PENDING",
        "RUNNING",
    ) and time.monotonic() < deadline:
        time.sleep(5)
    logs = _job(local, env, "logs", JOB_ID).stdout
    assert status == "SUCCEEDED", logs[-5000:]
    described = _job(local, env, "status", JOB_ID)
    assert described.returncode == 0 and "succeeded" in described.stdout.lower()
    assert again.returncode != 0 and "already exists" in (again.stderr + again.stdout)
    lines = [json.loads(line) for line in logs.splitlines() if line.startswith("{")]
    events = [line for line in lines if "logger" not in line]  # stdout's events, not stderr's log records
    assert [e["iteration"] for e in events if e["event"] == "resumed"] == [3]
    assert events[-1]["event"] == "finished" and events[-1]["iterations"] == 3
    assert _job_info(local, "f" * 64).status_code in (401, 403)  # the job API wants the cluster's token
    assert archive_state(stack["db"])["iterations"] == [(1, "completed"), (2, "completed"), (3, "completed")]
