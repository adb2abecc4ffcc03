"""Running ``codesharp run`` from the tests: a tiny configuration, the run as a subprocess
whose JSON events are collected, process kills, and the archive read back afterwards."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

# How long a test waits for a step of a run that compiles on the way. With an empty compile cache and
# the other test worker compiling too (2 cores), the learner's first archive programs took 11 minutes
# and the evaluator's learnability programs over 10 (settle 161 s, learn 79 s); with a warm cache
# these steps take seconds, and every wait returns as soon as its event comes.
COMPILE_WAIT_S = 1800
# A module that runs one of these runs (and resumes it) may take this long in all on an empty cache.
RUN_MODULE_TIMEOUT_S = 5400

TINY_RUN = """
[network]
num_layers = 1
num_heads = 2
d_model = 32
qkv_dim = 32
mlp_dim = 32
memory = 8
[ppo]
rollout = 16
minibatches = 2
epochs = 1
[env]
num_envs = 16
episode_length = 64
target_timeout = 48
reset_pool = 2
[learner]
checkpoint_every = 4
learnability_episodes = 2
learnability_timeout = 48
learnability_measure_episodes = 16
zero_shot_episodes = 16
zero_shot_max_steps = 32
tau_learn = 0.0
[loop]
proposals = 4
mutation_start = 2
mutations = 2
training_episodes = 2
archive_attempts = 3
archive_timeout_s = 2.0
[evaluation]
eval_every = 2
benchmarks = ["crafting"]
episodes = 4
max_steps = 32
"""


class Run:
    """``codesharp run --json ARGS`` (or ``command``, a whole command line) in a subprocess;
    its events are collected as they come."""

    def __init__(self, *args: str, log_path: Path, command: list[str] | None = None, env: dict | None = None):
        self.log = open(log_path, "a")  # noqa: SIM115 - closed in finish()
        self.log_path = log_path
        self.started = time.monotonic()
        self.process = subprocess.Popen(
            command or [sys.executable, "-m", "codesharp.cli", "run", "--json", *args],
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env=env,
        )
        self.events: list[dict] = []  # each with "_at": seconds since the start
        self.arrived = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            if line.startswith("{"):
                with self.arrived:
                    self.events.append({**json.loads(line), "_at": round(time.monotonic() - self.started, 1)})
                    self.arrived.notify_all()

    def wait_for(self, timeout_s: float = 300, **fields) -> dict:
        """The first event with these fields (waiting for it)."""

        def match():
            return next((e for e in self.events if all(e.get(k) == v for k, v in fields.items())), None)

        with self.arrived:
            self.arrived.wait_for(lambda: match() or self.process.poll() is not None, timeout_s)
        if not match():
            raise AssertionError(
                f"no event {fields} (exit {self.process.poll()}); log: {self.log_path.read_text()[-4000:]}"
            )
        return match()

    def finish(self, timeout_s: float = 600) -> int:
        code = self.process.wait(timeout_s)
        self.log.close()
        return code

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc: object) -> None:
        """A run still going (its test failed) is stopped as a user would: SIGTERM, which
        takes its archive process and local Ray down with it; SIGKILL after 60 s."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()


def descendants(root: int) -> list:
    """The processes under ``root`` (a run: its archive process, its local Ray and actors)."""
    import psutil

    with contextlib.suppress(psutil.Error):
        return psutil.Process(root).children(recursive=True)
    return []


def matching(root: int, pattern: str) -> list:
    """The processes under ``root`` whose command line (Ray's process title) holds ``pattern``."""
    import psutil

    found = []
    for process in descendants(root):
        with contextlib.suppress(psutil.Error):
            if pattern in " ".join(process.cmdline()):
                found.append(process)
    return found


def kill_all(root: int, pattern: str, timeout_s: float = 120) -> list[int]:
    """SIGKILL every process under ``root`` matching ``pattern`` (waiting for one to
    exist); never a process this test did not start."""
    import psutil

    deadline = time.monotonic() + timeout_s
    while not (found := matching(root, pattern)):
        assert time.monotonic() < deadline, f"no process under {root} matches {pattern!r}"
        time.sleep(0.1)
    for process in found:
        with contextlib.suppress(psutil.Error):
            process.kill()  # psutil checks the PID still names the process it found
    return [process.pid for process in found]


def pause(root: int, pattern: str, seconds: float, timeout_s: float = 120) -> int:
    """SIGSTOP the process under ``root`` matching ``pattern`` for ``seconds``, then SIGCONT."""
    deadline = time.monotonic() + timeout_s
    while not (found := matching(root, pattern)):
        assert time.monotonic() < deadline, f"no process under {root} matches {pattern!r}"
        time.sleep(0.1)
    found[0].suspend()
    try:
        time.sleep(seconds)
    finally:
        found[0].resume()
    return found[0].pid


def all_gone(processes: list, timeout_s: float = 60) -> bool:
    """Whether every one of ``processes`` (psutil) has exited within ``timeout_s``."""
    import psutil

    _, alive = psutil.wait_procs(processes, timeout=timeout_s)
    return not alive


class Poller(threading.Thread):
    """GET /v1/skills every 2 s while the run goes; counts the answers."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.answered, self.stop = url, 0, threading.Event()

    def run(self) -> None:
        while not self.stop.wait(2):
            try:
                self.answered += httpx.get(f"{self.url}/v1/skills", timeout=10).status_code == 200
            except httpx.TransportError:
                pass  # the archive is being restarted, or the run is stopping


@contextlib.contextmanager
def offline_archive(db: str):
    """A client of a fresh archive server on a run's database (the run itself stopped)."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    with (
        ThreadedServer(create_app(ArchiveSettings(db=db, token="t"))) as server,
        ArchiveClient(server.url, "t") as client,
    ):
        yield client


def archive_state(db: str) -> dict:
    """What a run's archive database holds, read through a fresh archive server on it."""
    with offline_archive(db) as client:
        return {
            "skills": {
                k.name: (k.index, k.version, k.content_hash, bool(k.certificate))
                for k in client.list_skills(limit=500).items
            },
            "proposals": client.list_proposals(limit=500).items,
            "iterations": [(i.number, i.status.value) for i in client.list_iterations().items],
            "fm_calls": len(client.list_fm_calls(limit=500).items),
            "mutations": client.list_mutations(limit=500).items,
            "checkpoint": client.latest_checkpoint(),
        }


def write_forged_skill(db: str, name: str) -> None:
    """A skill version written straight into a run's archive, as no sandbox checked it:
    no certificate, no artifact."""
    from codesharp.schemas import archive as s

    with offline_archive(db) as client:
        client.create_skill(
            s.SkillCreate(
                name=name,
                category="Navigation",
                version=s.VersionCreate(code="class Skill:\n    pass\n", success_condition="cur.inventory.wood >= 1"),
            )
        )


def quarantined(db: str) -> dict[str, str | None]:
    """Each skill's elite quarantine reason."""
    with offline_archive(db) as client:
        return {k.name: k.quarantine_reason for k in client.list_skills(limit=500).items}


def listening_addresses(pid: int) -> set[str]:
    """The addresses the processes under ``pid`` (a run: its archive, its local Ray) listen on."""
    import psutil

    found = set()
    for process in psutil.Process(pid).children(recursive=True):
        with contextlib.suppress(psutil.Error):
            found |= {c.laddr.ip for c in process.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    return found


def ray_join(pid: int, token: str | None = None) -> subprocess.CompletedProcess:
    """A driver joining the run's local Ray (its GCS port) with ``token`` (None: none),
    on loopback like the run."""
    import psutil

    gcs = next(p for p in psutil.Process(pid).children(recursive=True) if p.name().startswith("gcs_server"))
    port = next(c.laddr.port for c in gcs.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    if token is not None:
        env.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token)
    return subprocess.run(
        [sys.executable, "-c", f"import ray; ray.init(address='127.0.0.1:{port}'); print('joined')"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def checkpoint_steps(run_dir: Path) -> list[int]:
    return sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())


def start_service(command: list[str], log_path: Path, ready, what: str, env: dict | None = None) -> subprocess.Popen:
    """``command`` in a session of its own (so :func:`stop_group` stops all it started),
    its output in ``log_path``, once ``ready()``; a process that exits or is not ready in
    120 s fails the test with its log."""
    import pytest

    with log_path.open("a") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    deadline = time.monotonic() + 120
    while not ready():
        if process.poll() is not None or time.monotonic() > deadline:
            stop_group(process)
            pytest.fail(f"{what} did not start:\n{log_path.read_text()[-4000:]}")
        time.sleep(0.3)
    return process


def stop_group(process: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL whatever is left of the process's own session (never any other)."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=60)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
