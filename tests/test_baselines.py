"""``codesharp baseline`` at tiny scale on real Craftax: PPO on Craftax's rewards and a task
expert train as runs of their own (run.json, checkpoints, TensorBoard, an archive with the
run's record), resume, and are scored by ``codesharp eval`` acting on their own."""

import json
import os
import sqlite3
import stat
import subprocess
import sys

import pytest
from run_setup import COMPILE_WAIT_S, TINY_RUN
from tensorboard_events import tensorboard_tags

pytestmark = [pytest.mark.slow, pytest.mark.timeout(3 * COMPILE_WAIT_S)]

STEPS = 4 * 16 * 16  # 4 updates of 16 environments x 16 steps


def codesharp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", *args],
        capture_output=True,
        text=True,
        timeout=COMPILE_WAIT_S,
        env=os.environ,
    )


def events(out: subprocess.CompletedProcess) -> list[dict]:
    assert out.returncode == 0, out.stderr[-4000:]
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "tiny.toml"
    path.write_text(TINY_RUN)
    return path


@pytest.fixture(scope="module")
def craftax_run(tmp_path_factory, config):
    run_dir = tmp_path_factory.mktemp("baseline") / "craftax"
    first = events(
        codesharp(
            "baseline",
            "craftax-rewards",
            "--config",
            str(config),
            "--steps",
            str(STEPS),
            "--run-dir",
            str(run_dir),
            "--json",
        )
    )
    return run_dir, first


def test_ppo_on_craftax_rewards_writes_a_run_directory(craftax_run):
    run_dir, first = craftax_run
    finished = first[-1]
    assert finished["event"] == "finished" and finished["agent"] == "craftax-rewards"
    assert finished["updates"] == 4 and finished["env_steps"] == STEPS and finished["restored_from"] is None
    assert [e["updates"] for e in first if e["event"] == "trained"] == [4]  # checkpoint_every = 4
    settings = json.loads((run_dir / "run.json").read_text())
    assert settings["agent"] == "craftax-rewards" and settings["steps"] == STEPS
    assert stat.S_IMODE((run_dir / "run.json").stat().st_mode) == 0o600
    assert sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()) == [4]
    tags = tensorboard_tags(run_dir / "tensorboard")
    assert {"sps", "reward/mean", "return/mean", "learning_rate"} <= tags
    with sqlite3.connect(run_dir / "archive.db") as db:
        ((name, config, status),) = db.execute("SELECT name, config, status FROM runs").fetchall()
    assert name == "craftax-rewards" and status == "completed" and json.loads(config)["agent"] == "craftax-rewards"
    assert json.loads(config)["config"]["env"]["reward"] == "craftax"


def test_a_baseline_resumes_to_a_longer_budget_and_refuses_bad_input(craftax_run, config, tmp_path):
    run_dir, _ = craftax_run
    resumed = events(
        codesharp(
            "baseline", "craftax-rewards", "--run-dir", str(run_dir), "--resume", "--steps", str(2 * STEPS), "--json"
        )
    )
    assert resumed[0] == {"event": "started", "updates": 8, "restored_from": 4}
    assert resumed[-1]["updates"] == 8 and resumed[-1]["env_steps"] == 2 * STEPS
    for args, message in (
        (
            ("craftax-rewards", "--resume", "--run-dir", str(tmp_path)),
            "--resume needs --run-dir of an earlier baseline",
        ),
        (("task-expert", "--benchmark", "crafting", "--resume", "--run-dir", str(run_dir)), "holds craftax-rewards"),
        (("craftax-rewards", "--run-dir", str(run_dir)), "holds a run already"),
        (("craftax-rewards", "--steps", "0", "--run-dir", str(tmp_path / "x")), "--steps must be at least 1"),
    ):
        out = codesharp("baseline", *args)
        assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr
    unknown = codesharp("baseline", "task-expert", "--benchmark", "cooking")
    assert unknown.returncode == 2 and "invalid choice" in unknown.stderr


def test_a_baseline_is_evaluated_acting_on_its_own(craftax_run):
    run_dir, _ = craftax_run
    (summary,) = events(codesharp("eval", "--run-dir", str(run_dir), "--benchmarks", "crafting", "--json"))
    latest = max(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert summary["agent"] == "craftax-rewards" and summary["checkpoint"] == latest
    crafting = summary["benchmarks"]["crafting"]
    assert crafting["episodes"] == 4 and crafting["max_steps"] == 32 and len(crafting["milestones"]) == 5
    with sqlite3.connect(run_dir / "archive.db") as db:
        ((agent, benchmark, solver, planner),) = db.execute(
            "SELECT agent, benchmark, solver_code, planner FROM evaluations"
        ).fetchall()
    assert (agent, benchmark, solver, json.loads(planner)) == ("craftax-rewards", "crafting", "", {"backend": "none"})
    report = codesharp("report", "--run-dir", str(run_dir), "--run-dir", str(run_dir), "-o", str(run_dir / "report"))
    assert report.returncode == 0, report.stderr[-3000:]
    table = json.loads((run_dir / "report" / "report.json").read_text())["table1"]
    assert table["crafting"]["craftax-rewards (demo)"]["runs"] == 2  # one column, each run a seed of it


def test_a_task_expert_trains_on_its_milestones_and_is_scored_on_its_benchmark(config, tmp_path):
    run_dir = tmp_path / "expert"
    trained = events(
        codesharp(
            "baseline",
            "task-expert",
            "--benchmark",
            "crafting",
            "--config",
            str(config),
            "--steps",
            str(STEPS),
            "--run-dir",
            str(run_dir),
            "--json",
        )
    )
    assert trained[-1]["agent"] == "task-expert:crafting"
    assert json.loads((run_dir / "run.json").read_text())["agent"] == "task-expert:crafting"
    (summary,) = events(codesharp("eval", "--run-dir", str(run_dir), "--json"))  # its own benchmark by default
    assert summary["agent"] == "task-expert:crafting" and list(summary["benchmarks"]) == ["crafting"]
    other = codesharp("eval", "--run-dir", str(run_dir), "--benchmarks", "dungeon")
    assert other.returncode == 2 and "scored on its own benchmark only" in other.stderr
