"""End to end: ``codesharp run`` on real Ray, the real archive process and real Craftax,
at tiny scale; the archive is queried over REST while the run goes."""

import json
import subprocess
import sys
import threading
import time

import httpx
import pytest

pytestmark = pytest.mark.slow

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
learnability_episodes = 3
zero_shot_episodes = 16
zero_shot_max_steps = 32
tau_learn = 0.0
[loop]
proposals = 4
mutation_start = 2
mutations = 2
training_episodes = 1
"""


def run_codesharp(*args: str, log) -> subprocess.Popen:
    """``codesharp run --json``; stderr (Ray's and the libraries' chatter) goes to ``log``."""
    return subprocess.Popen([sys.executable, "-m", "codesharp.cli", "run", "--json", *args],
                            stdout=subprocess.PIPE, stderr=log, text=True)


def read_events(process, events: list, started: threading.Event) -> None:
    for line in process.stdout:
        if line.startswith("{"):
            event = json.loads(line)
            events.append(event)
            if event.get("event") == "started":
                started.set()


def test_demo_run_grows_the_archive_and_answers_rest_while_running(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_RUN)
    run_dir = tmp_path / "run"
    log_path = tmp_path / "stderr.log"
    log = open(log_path, "w")  # noqa: SIM115 - closed with the process
    process = run_codesharp("--config", str(config), "--run-dir", str(run_dir), "--iterations", "2", log=log)
    events, started = [], threading.Event()
    reader = threading.Thread(target=read_events, args=(process, events, started), daemon=True)
    reader.start()
    assert started.wait(300), log_path.read_text()[-3000:]
    url = events[0]["archive_url"]
    answered = 0
    while process.poll() is None:
        try:
            answered += httpx.get(f"{url}/v1/skills", timeout=10).status_code == 200
        except httpx.TransportError:  # the run is shutting its archive down, or died (checked below)
            process.wait(120)
            break
        time.sleep(2)
    reader.join(30)
    log.close()
    assert process.returncode == 0, log_path.read_text()[-5000:]
    finished = events[-1]
    assert finished["event"] == "finished" and answered > 0
    assert finished["skills_after"] > finished["skills_before"] == 3
    assert {"phase", "iteration", "trained"} <= {e["event"] for e in events}
    assert (run_dir / "archive.db").exists() and any((run_dir / "checkpoints").iterdir())
    assert any((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    check_records(run_dir)


def check_records(run_dir) -> None:
    """Every outcome is in the archive file (read back through a fresh archive process)."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    app = create_app(ArchiveSettings(db=f"sqlite:///{run_dir / 'archive.db'}", token="t"))
    with ThreadedServer(app) as server, ArchiveClient(server.url) as client:
        statuses = {p.status.value for p in client.list_proposals(limit=500).items}
        assert "accepted" in statuses and len(statuses) >= 3, statuses
        assert client.list_fm_calls(limit=10).items
        assert [i.status.value for i in client.list_iterations().items] == ["completed", "completed"]
        assert client.latest_checkpoint() is not None
        assert client.list_mutations().items  # refinement ran from iteration 2
        skills = client.list_skills(limit=500).items
        assert all(s.certificate for s in skills)
