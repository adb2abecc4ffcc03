"""End to end: ``codesharp run`` on real Ray, the real archive process and real Craftax,
at tiny scale, killed with SIGKILL at several points and resumed.

One run (2 iterations) serves both tests, to keep CI short:

1. while the first sandbox check runs, its sandbox worker is killed, and during iteration
   1's learnability test, the evaluator running it (Ray restarts both and retries the
   interrupted call); while iteration 2's discovery starts, every FM actor process is
   killed (Ray restarts them and retries their calls; the run goes on);
2. once iteration 2 has archived its candidates and its training epoch has begun, the
   driver itself is killed (its archive process and local Ray go with it);
3. ``--resume --run-dir`` continues; right after it starts, the archive process is killed
   (the run's watchdog restarts it on the same port; the clients ride it out), and then
   stopped (SIGSTOP) for longer than the clients' retries last (the run says so, waits,
   and goes on);
4. while the resumed run trains, the learner process is killed (Ray restarts it from its
   latest checkpoint and the epoch goes on to the same end).

The archive is queried over REST throughout. Only processes under the run's own process
are ever killed.
"""

import contextlib
import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from run_setup import (
    COMPILE_WAIT_S,
    RUN_MODULE_TIMEOUT_S,
    TINY_RUN,
    Poller,
    Run,
    all_gone,
    archive_state,
    checkpoint_steps,
    descendants,
    kill_all,
    listening_addresses,
    offline_archive,
    pause,
    quarantined,
    ray_join,
    write_forged_skill,
)
from tensorboard_events import tensorboard_tags

FORGED = "ForgedWithoutSandbox"

# The shared run is set up inside the first test's time: on 2 busy cores with an empty compile
# cache it has taken over 30 minutes (see COMPILE_WAIT_S).
pytestmark = [pytest.mark.slow, pytest.mark.timeout(RUN_MODULE_TIMEOUT_S)]


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    config, run_dir, log_path = tmp / "tiny.toml", tmp / "run", tmp / "stderr.log"
    config.write_text(TINY_RUN)
    with contextlib.ExitStack() as runs:  # a failing setup stops the runs it started
        first = runs.enter_context(
            Run("--config", str(config), "--run-dir", str(run_dir), "--iterations", "2", log_path=log_path)
        )
        started = first.wait_for(event="started")
        url = started["archive_url"]
        page = httpx.get(started["page_url"], timeout=30)  # the archive's page, at the URL the run prints
        poller = Poller(url)
        poller.start()
        runs.callback(poller.stop.set)

        # Most steps wait on compiles, many minutes on a cold compile cache: the first check on the sandbox's
        # batch of Craftax states (generated once per machine), discovery on the learner's first archive
        # program, learnability on the evaluator's training programs.
        sandbox_killed = kill_all(first.process.pid, "ray::SandboxWorker.check", timeout_s=COMPILE_WAIT_S)  # mid-check
        first.wait_for(event="phase", iteration=1, phase="discovery", timeout_s=COMPILE_WAIT_S)
        listening = listening_addresses(first.process.pid)
        joined = [ray_join(first.process.pid), ray_join(first.process.pid, "f" * 64)]  # no token, a wrong one
        evaluator_killed = kill_all(first.process.pid, "ray::EvaluatorActor.learnability", timeout_s=COMPILE_WAIT_S)
        first.wait_for(event="phase", iteration=2, phase="discovery", timeout_s=COMPILE_WAIT_S)
        fm_killed = kill_all(first.process.pid, "ray::FMActor")
        first.wait_for(event="iteration", iteration=2, timeout_s=COMPILE_WAIT_S)
        left = descendants(first.process.pid)
        os.kill(first.process.pid, signal.SIGKILL)
        first.finish()
        orphans_gone = all_gone(left)
        before, steps_before = archive_state(sqlite(run_dir)), checkpoint_steps(run_dir)
        write_forged_skill(sqlite(run_dir), FORGED)  # a bad row the resumed run must survive

        second = runs.enter_context(Run("--resume", "--run-dir", str(run_dir), log_path=log_path))
        url = second.wait_for(event="started")["archive_url"]
        poller.url = url
        resumed = second.wait_for(event="resumed", timeout_s=COMPILE_WAIT_S)
        archive_killed = kill_all(second.process.pid, f"archive serve --db sqlite:///{run_dir}")
        second.wait_for(event="phase", iteration=2, phase="discovery", timeout_s=COMPILE_WAIT_S)
        archive_paused = pause(second.process.pid, f"archive serve --db sqlite:///{run_dir}", seconds=20)
        kill_all(second.process.pid, "ray::LearnerActor.train_epoch", timeout_s=COMPILE_WAIT_S)
        steps_at_learner_kill = checkpoint_steps(run_dir)
        code = second.finish(timeout_s=COMPILE_WAIT_S)
        for name, events in (("first", first.events), ("resumed", second.events)):  # shown with -s or on failure
            print(name, [(e["_at"], e["event"], e.get("iteration"), e.get("phase")) for e in events])
        return {
            "run_dir": run_dir,
            "log": log_path,
            "code": code,
            "first": first.events,
            "second": second.events,
            "answered": poller.answered,
            "fm_killed": fm_killed,
            "archive_killed": archive_killed,
            "orphans_gone": orphans_gone,
            "before": before,
            "steps_before": steps_before,
            "resumed": resumed,
            "steps_at_learner_kill": steps_at_learner_kill,
            "after": archive_state(sqlite(run_dir)),
            "quarantined": quarantined(sqlite(run_dir)),
            "listening": listening,
            "joined": joined,
            "sandbox_killed": sandbox_killed,
            "evaluator_killed": evaluator_killed,
            "archive_paused": archive_paused,
            "page": (page.status_code, page.headers.get("content-security-policy", ""), page.text),
        }


def sqlite(run_dir: Path) -> str:
    return f"sqlite:///{run_dir / 'archive.db'}"


def _gone(find, timeout_s: float = 60) -> bool:
    deadline = time.monotonic() + timeout_s
    while find():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.5)
    return True


def test_the_demo_run_grows_the_archive_and_answers_rest_while_running(killed_and_resumed):
    run = killed_and_resumed
    assert run["code"] == 0, run["log"].read_text()[-5000:]
    finished = run["second"][-1]
    assert finished["event"] == "finished" and run["answered"] > 0
    status, policy, html = run["page"]
    assert status == 200 and "script-src 'self'" in policy and "<title>codesharp archive</title>" in html
    assert finished["skills_after"] > 3  # the three seeds, and what the loop added
    events = {e["event"] for e in run["first"] + run["second"]}
    assert {"started", "phase", "iteration", "trained", "resumed"} <= events
    run_dir, after = run["run_dir"], run["after"]
    assert checkpoint_steps(run_dir) and after["checkpoint"] is not None
    assert any((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    statuses = {p.status.value for p in after["proposals"]}
    assert "accepted" in statuses and len(statuses) >= 3, statuses
    assert after["fm_calls"] and after["mutations"]  # refinement ran in iteration 2
    assert all(certified for name, (*_, certified) in after["skills"].items() if name != FORGED)
    # Every compilation is an event; an iteration compiles at most one archive program (the
    # learner finds it in the persistent cache), and the summary has the totals.
    everything = run["first"] + run["second"]
    compiles = [e for e in everything if e["event"] == "compile"]
    assert compiles and all({"program", "seconds", "cache_hit", "process"} <= set(e) for e in compiles)
    assert any(e["program"] == "jit(evaluate_step)" and e["process"] == "learner" and e["cache_hit"] for e in compiles)
    totals = [e for e in everything if e["event"] == "compiles"]
    assert totals and all(e["archive_programs"] <= 1 for e in totals), totals
    assert finished["compile_s_total"] > 0 and set(finished["compile_s"]) == set(finished["archive_programs"])
    assert {"compile/seconds", "compile/archive_programs"} <= tensorboard_tags(run_dir / "tensorboard" / "loop")
    # Where each iteration's time went: a times event per trained iteration, the run's totals.
    times = [e for e in everything if e["event"] == "times"]
    assert times and all(e["training"] > 0 and e["fm_and_sandbox"] > 0 and "learner_idle" in e for e in times)
    assert any(e.get("learnability", 0) > 0 for e in times)  # iteration 1's (the resumed run's candidates were decided)
    assert {"training", "fm_and_sandbox", "archive_calls"} <= set(finished["time_s"])
    assert set(finished["time_s_by_iteration"]) and finished["time_s"]["training"] > 0
    assert {"time/training", "time_total/training"} <= tensorboard_tags(run_dir / "tensorboard" / "loop")


def test_the_run_listens_on_loopback_only_and_its_ray_wants_the_token(killed_and_resumed):
    run = killed_and_resumed
    assert run["listening"] and run["listening"] <= {"127.0.0.1", "::ffff:127.0.0.1", "::1"}, run["listening"]
    for joined in run["joined"]:
        assert joined.returncode != 0 and "joined" not in joined.stdout and "token" in joined.stderr.lower()
    run_dir = run["run_dir"]
    assert (run_dir / "ray_token").stat().st_mode & 0o777 == 0o600 and (run_dir / "archive.port").exists()


def test_a_version_no_sandbox_checked_is_quarantined_and_the_run_goes_on(killed_and_resumed):
    run = killed_and_resumed
    assert run["code"] == 0, run["log"].read_text()[-5000:]
    events = [e for e in run["second"] if e["event"] == "quarantined"]
    assert [e["skill"] for e in events] == [FORGED] and "certificate" in events[0]["reason"]  # reported once
    assert "certificate" in run["quarantined"][FORGED]
    assert all(reason is None for name, reason in run["quarantined"].items() if name != FORGED)


def test_killed_processes_lose_and_duplicate_nothing(killed_and_resumed):
    run = killed_and_resumed
    assert run["code"] == 0, run["log"].read_text()[-5000:]
    assert run["fm_killed"] and run["archive_killed"] and run["sandbox_killed"] and run["evaluator_killed"]
    outages = [e for e in run["second"] if e["event"] == "archive_unavailable"]
    assert run["archive_paused"] and outages and all(e["waited_s"] < 60 for e in outages)
    assert run["orphans_gone"], "the killed driver left its archive process or Ray behind"
    before, after = run["before"], run["after"]
    # Every skill archived before the kill is still there, unchanged or improved, once.
    for name, (index, version, _, _) in before["skills"].items():
        assert after["skills"][name][0] == index and after["skills"][name][1] >= version
    accepted = [p for p in after["proposals"] if p.status.value == "accepted"]
    assert sorted(p.skill for p in accepted) == sorted(
        set(after["skills"]) - {"FindTree", "FindLake", "FindCow", FORGED}
    )
    assert len({p.client_key for p in after["proposals"]}) == len(after["proposals"])
    assert after["iterations"] == [(1, "completed"), (2, "completed")]
    # The resumed run starts at the interrupted iteration, the learner at its last checkpoint.
    assert run["resumed"]["iteration"] == 2
    assert run["resumed"]["learner_restored_from"] == run["steps_before"][-1]
    restarted = [e for e in run["second"] if e["event"] == "learner_restarted"]
    assert restarted and run["second"][-1]["learner_restored_from"] == run["steps_at_learner_kill"][-1]
    decided = {
        p.client_key: p.status.value for p in before["proposals"] if p.status.value in ("accepted", "judged_out")
    }
    assert all({p.client_key: p.status.value for p in after["proposals"]}[k] == v for k, v in decided.items())


def _codesharp(*args: str, timeout_s: float = COMPILE_WAIT_S, env: dict | None = None):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env={**os.environ, **(env or {})},
    )


def test_the_run_is_evaluated_on_benchmarks_during_and_after_it(killed_and_resumed, tmp_path):
    import json

    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    run = killed_and_resumed
    assert run["code"] == 0, run["log"].read_text()[-5000:]
    run_dir = run["run_dir"]
    # During the run: evaluation.eval_every = 2 evaluated the agent after epoch 2.
    evaluated = [e for e in run["second"] if e["event"] == "evaluated"]
    assert [(e["iteration"], e["benchmark"]) for e in evaluated] == [(2, "crafting")]
    # After it: codesharp eval on the latest checkpoint (the same agent), then a report.
    out = _codesharp(
        "eval", "--run-dir", str(run_dir), "--benchmarks", "crafting", "--episodes", "4", "--max-steps", "32", "--json"
    )
    assert out.returncode == 0, out.stderr[-4000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    crafting = summary["benchmarks"]["crafting"]
    assert summary["checkpoint"] == max(checkpoint_steps(run_dir)) and crafting["episodes"] == 4
    assert [m["name"] for m in crafting["milestones"]] == [
        "craft_wood_pickaxe",
        "craft_stone_pickaxe",
        "craft_iron_pickaxe",
        "craft_iron_sword",
        "craft_iron_armour",
    ]
    assert all(0 <= m["low"] <= m["rate"] <= m["high"] <= 1 for m in crafting["milestones"])
    assert crafting["score"] >= crafting["score_unfloored"] >= 0
    app = create_app(ArchiveSettings(db=sqlite(run_dir), token="t"))
    with ThreadedServer(app) as server, ArchiveClient(server.url) as client:
        records = client.list_evaluations(benchmark="crafting").items
        runs = client.list_runs()
        (tmp_path / "archive.json").write_text(json.dumps(client.export(), default=str))
    # The latest checkpoint is the one iteration 2 wrote: the record after the run says so too.
    assert [r.iteration for r in records] == [2, 2] and all(r.run_id == runs[-1].id for r in records)
    during, after = records
    assert after.checkpoint_step == summary["checkpoint"] and "class BenchmarkSolver" in after.solver_code
    assert after.solver_certificate and after.planner["backend"] == "offline"
    assert during.solver_code == after.solver_code  # the same archive and agent: the same plan
    assert [c.milestone for c in after.coverage][0] == "craft_wood_pickaxe"
    assert any((run_dir / "tensorboard" / "evaluation").glob("events.out.tfevents.*"))
    report = _codesharp("report", "--run-dir", str(run_dir), "-o", str(tmp_path / "report"), "--json")
    assert report.returncode == 0, report.stderr[-4000:]
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert "| crafting |" in markdown and (tmp_path / "report" / "dag.png").exists()
    # The same evaluation from an archive export and the checkpoint directory gives the same numbers.
    settings = json.loads((run_dir / "run.json").read_text())
    exported = _codesharp(
        "eval",
        "--archive-file",
        str(tmp_path / "archive.json"),
        "--checkpoints",
        str(run_dir / "checkpoints"),
        "--config",
        settings["config_file"],
        "--benchmarks",
        "crafting",
        "--episodes",
        "4",
        "--max-steps",
        "32",
        "--json",
        env={"CODESHARP_SANDBOX_KEY": settings["key"]},
    )
    assert exported.returncode == 0, exported.stderr[-4000:]
    assert json.loads(exported.stdout.strip().splitlines()[-1]) == summary
    # Bad input: a clear error, exit 2, nothing written.
    # A missing checkpoint among several fails before any is evaluated.
    missing = _codesharp("eval", "--run-dir", str(run_dir), "--checkpoint", "latest,999999", "--json")
    assert missing.returncode == 2 and "no checkpoint 999999" in missing.stderr and not missing.stdout.strip()
    with offline_archive(sqlite(run_dir)) as client:
        assert len(client.list_evaluations(benchmark="crafting").items) == len(records)
    unknown = _codesharp("eval", "--run-dir", str(run_dir), "--benchmarks", "cooking")
    assert unknown.returncode == 2 and "unknown benchmark" in unknown.stderr
