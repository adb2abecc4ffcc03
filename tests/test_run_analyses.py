"""The analyses of a CODE-SHARP run, at tiny scale on real Craftax: ``codesharp ablate`` (the
archive replayed in discovery order, the variants' switches, every agent evaluated with the
same solvers), ``codesharp eval --over-time`` (every kept checkpoint, planned over the
archive it was trained on) and ``codesharp eval --refinement`` (first version against elite)."""

import json
import os
import sqlite3
import subprocess
import sys

import pytest
from archived_run import LEARNT, REFINED_RATE, make_run
from learner_setup import KEY
from run_setup import COMPILE_WAIT_S


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ablate") / "run"
    return run_dir, make_run(run_dir)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A run whose learner trained two epochs of one update on the archive as it grew, each
    epoch's checkpoint kept (``evaluation.eval_every = 1``) and recorded with its iteration."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp.config import load_config
    from codesharp.localserver import ThreadedServer
    from codesharp.sharp.certified import vet_archive
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings
    from codesharp_learner.learner import Learner
    from codesharp_orchestrator.history import ArchiveHistory

    run_dir = tmp_path_factory.mktemp("trained") / "run"
    settings = make_run(run_dir, evaluate_every=1)
    config = load_config("demo", settings["config_file"])
    app = create_app(ArchiveSettings(db=settings["db"], token=settings["token"]))
    with ThreadedServer(app) as server, ArchiveClient(server.url, settings["token"]) as client:
        history = ArchiveHistory.of(client.export())
        learner = Learner(config, run_dir, settings["key"])
        for iteration in (1, 2):
            skills, goals = history.archive_at(iteration)
            kept, _ = vet_archive(skills, settings["key"], config.env.step_rows)
            learner.set_archive(kept, goals[[skills.index(k) for k in kept]])
            learner.train_epoch(iteration, iteration, client)
        learner.close()
    return run_dir, settings


def _export(run_dir, token):
    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    app = create_app(ArchiveSettings(db=f"sqlite:///{run_dir / 'archive.db'}", token=token))
    with ThreadedServer(app) as server, ArchiveClient(server.url, token) as client:
        return client.export()


def test_the_archive_is_replayed_as_it_grew_and_was_refined(run):
    from codesharp_orchestrator.history import ArchiveHistory

    run_dir, settings = run
    history = ArchiveHistory.of(_export(run_dir, settings["token"]))
    assert history.iterations == 2
    at = {t: [(k.name, k.version) for k in history.archive_at(t)[0]] for t in (0, 1, 2)}
    assert at[0] == [("FindTree", 1), ("FindLake", 1)]
    assert at[1] == [("FindTree", 1), ("FindLake", 1), ("MineWood", 1)]
    assert at[2] == [("FindTree", 1), ("FindLake", 1), ("MineWood", 2), ("PlaceCraftingTable", 1)]
    skills, goals = history.archive_at(2)
    assert goals.shape == (4, 384) and skills[2].code != history.archive_at(1)[0][2].code
    assert [(skill["name"], first, elite) for skill, first, elite in history.refined()] == [("MineWood", 1, 2)]
    # replayed versions start where the run measured them: learnability after training, the mutation's zero-shot
    certificates = {(k.name, k.version): (k.index, k.certificate) for t in (1, 2) for k in history.archive_at(t)[0]}
    assert history.measured(zero_shot_trials=8) == {
        certificates[("MineWood", 1)]: LEARNT["MineWood"],
        certificates[("MineWood", 2)]: (round(REFINED_RATE * 8), 8),
        certificates[("PlaceCraftingTable", 1)]: LEARNT["PlaceCraftingTable"],
    }


def test_steps_spread_over_the_iterations_and_the_switches_of_each_variant():
    from codesharp.config import load_config
    from codesharp_orchestrator.commands.ablate import VARIANTS, schedule, variant_config

    assert schedule(10, 3) == [3, 3, 4] and schedule(2, 2) == [1, 1] and sum(schedule(7, 4)) == 7
    demo = load_config("demo")
    switches = {
        v: (c.env.open_ended, c.env.reward_scaling, c.env.opportunistic_sampling, c.ppo.total_updates)
        for v, c in ((v, variant_config(demo, v, 12)) for v in VARIANTS)
    }
    assert switches == {
        "full": (True, True, True, 12),
        "no-os": (True, True, False, 12),
        "no-sr-os": (True, False, False, 12),
        "no-oe-sr-os": (False, False, False, 12),
    }


def _codesharp(command: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", command, *args],
        capture_output=True,
        text=True,
        timeout=COMPILE_WAIT_S,
        env=os.environ,
    )


def _ablate(*args: str) -> subprocess.CompletedProcess:
    return _codesharp("ablate", *args)


def _eval(*args: str) -> subprocess.CompletedProcess:
    return _codesharp("eval", *args)


@pytest.mark.slow
@pytest.mark.timeout(2 * COMPILE_WAIT_S)
def test_each_variant_trains_on_the_replayed_archive_and_meets_the_same_solver(run):
    run_dir, _ = run
    out = _ablate(
        "--run-dir",
        str(run_dir),
        "--variants",
        "full,no-oe-sr-os",
        "--steps",
        "512",
        "--benchmarks",
        "crafting",
        "--episodes",
        "4",
        "--max-steps",
        "32",
        "--json",
    )
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert list(result["variants"]) == ["full", "no-oe-sr-os"] and result["steps"] == 512
    assert result["solvers"] == {"crafting": "ok"}
    for variant in result["variants"].values():
        crafting = variant["benchmarks"]["crafting"]
        assert crafting["episodes"] == 4 and len(crafting["milestones"]) == 5 and crafting["score"] >= 0
    for variant in ("full", "no-oe-sr-os"):
        steps = sorted(
            int(p.name) for p in (run_dir / "ablations" / variant / "checkpoints").iterdir() if p.name.isdigit()
        )
        assert steps[-1] == 2  # 512 steps: 2 updates of 16 environments x 16 steps, one per iteration
    with sqlite3.connect(run_dir / "archive.db") as db:
        records = db.execute("SELECT agent, benchmark, solver_code FROM evaluations ORDER BY id").fetchall()
    assert [(a, b) for a, b, _ in records] == [("ablation:full", "crafting"), ("ablation:no-oe-sr-os", "crafting")]
    assert records[0][2] == records[1][2] and "class BenchmarkSolver" in records[0][2]  # the same solver code


def test_bad_ablations_are_refused_with_a_reason(run, tmp_path):
    run_dir, _ = run
    for args, message in (
        (("--variants", "full,no-oe"), "unknown variants ['no-oe']"),
        (("--steps", "0"), "at least 1"),
        (("--benchmarks", "cooking"), "unknown benchmark"),
    ):
        out = _ablate("--run-dir", str(run_dir), *args)
        assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr
    baseline = tmp_path / "ppo"
    baseline.mkdir()
    (baseline / "run.json").write_text(json.dumps({"agent": "craftax-rewards", "run_dir": str(baseline), "key": KEY}))
    out = _ablate("--run-dir", str(baseline))
    assert out.returncode == 2 and "holds the baseline craftax-rewards" in out.stderr
    for broken, problem in (
        ("{not json", "the file: Invalid JSON"),
        (json.dumps({"run_dir": "x"}), "key: Field required"),
    ):
        (baseline / "run.json").write_text(broken)
        out = _ablate("--run-dir", str(baseline))
        assert out.returncode == 2 and problem in out.stderr and "Traceback" not in out.stderr, out.stderr
    out = _ablate("--run-dir", str(tmp_path / "nothing"))
    assert out.returncode == 2 and "not a run directory" in out.stderr


@pytest.mark.slow
@pytest.mark.timeout(2 * COMPILE_WAIT_S)
def test_over_time_every_kept_checkpoint_is_planned_over_its_own_archive(trained):
    run_dir, _ = trained
    out = _eval(
        "--run-dir",
        str(run_dir),
        "--over-time",
        "--benchmarks",
        "crafting",
        "--episodes",
        "4",
        "--max-steps",
        "32",
        "--json",
    )
    assert out.returncode == 0, out.stderr[-4000:]
    lines = [json.loads(line) for line in out.stdout.strip().splitlines() if line.startswith("{")]
    assert [line["checkpoint"] for line in lines] == [1, 2]
    with sqlite3.connect(run_dir / "archive.db") as db:
        records = db.execute(
            "SELECT checkpoint_step, iteration, skills, planner FROM evaluations ORDER BY id"
        ).fetchall()
    assert [(step, iteration, skills) for step, iteration, skills, _ in records] == [(1, 1, 3), (2, 2, 4)]
    assert all(isinstance(json.loads(planner)["prerequisites"], list) for *_, planner in records)
    wrong = _eval("--run-dir", str(run_dir), "--over-time", "--checkpoint", "1")
    assert wrong.returncode == 2 and "leave out --checkpoint" in wrong.stderr


@pytest.mark.slow
@pytest.mark.timeout(2 * COMPILE_WAIT_S)
def test_refinement_compares_each_refined_skills_first_version_with_its_elite(trained):
    run_dir, _ = trained
    out = _eval("--run-dir", str(run_dir), "--refinement", "--episodes", "8", "--max-steps", "16", "--json")
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["checkpoint"] == 2 and result["agent"] == "codesharp"
    (row,) = result["refinement"]["skills"]
    assert (row["skill"], row["first_version"], row["elite_version"]) == ("MineWood", 1, 2)
    assert row["first"]["trials"] == row["elite"]["trials"] == 8
    assert 0 <= row["first"]["low"] <= row["first"]["rate"] <= row["first"]["high"] <= 1
    assert row["gain"] == pytest.approx(row["elite"]["rate"] - row["first"]["rate"])
    assert result["refinement"]["mean_gain"] == pytest.approx(row["gain"])
    assert result["refinement"]["mean_first"] == row["first"]["rate"]
    assert result["refinement"]["mean_elite"] == row["elite"]["rate"]
    with sqlite3.connect(run_dir / "archive.db") as db:
        ((kind, step, payload),) = db.execute("SELECT kind, checkpoint_step, payload FROM analyses").fetchall()
    assert (kind, step) == ("refinement", 2) and json.loads(payload) == result["refinement"]
