"""``codesharp report`` on an archive with skills, success-rate history and evaluations."""

import json
import subprocess
import sys

import pytest
from archive_data import add_seed, skill
from test_archive_evaluations import evaluation

from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev


@pytest.fixture
def filled(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree", category="Resource Gathering", iteration=1))
    client.create_skill(skill("PlaceCraftingTable", "MineWood", iteration=2))
    for step, value in ((1000, 0.2), (2000, 0.5), (3000, 0.7)):
        client.record_success_rates([s.SuccessRateIn(skill="MineWood", value=value, episodes=10, env_step=step)])
    client.create_evaluation(evaluation("crafting", rates=(0.05, 0.05), checkpoint_step=10, env_step=1000))
    client.create_evaluation(evaluation("crafting", rates=(0.2, 0.2), checkpoint_step=20, env_step=2000))
    client.create_evaluation(evaluation("dungeon", rates=(0.01, 0.01), checkpoint_step=20, env_step=2000))
    return client


def test_report_writes_markdown_figures_and_every_number(filled, tmp_path):
    from codesharp_orchestrator.commands.report import write_report

    data = write_report(filled.export(), tmp_path)
    assert set(data["figures"]) == {"milestones", "scores", "dag", "growth", "success_rates"}
    for file in data["figures"].values():
        assert (tmp_path / file).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["latest"]["crafting"]["score"] == pytest.approx(20.0)  # equal rates r: the score is 100 r
    assert saved["latest"]["dungeon"]["score"] == pytest.approx(1.0)
    assert [e["score"] for e in saved["evaluations"] if e["benchmark"] == "crafting"] == pytest.approx([5.0, 20.0])
    levels = {k["name"]: k["level"] for k in saved["skills"]}
    assert levels == {"FindTree": 0, "FindLake": 0, "FindCow": 0, "MineWood": 1, "PlaceCraftingTable": 2}
    assert saved["growth"] == [
        {"iteration": 0, "skills": 3},
        {"iteration": 1, "skills": 4},
        {"iteration": 2, "skills": 5},
    ]
    assert [p["value"] for p in saved["success_rates"]["MineWood"]] == [0.2, 0.5, 0.7]
    markdown = (tmp_path / "report.md").read_text()
    assert "| crafting | 20.00 |" in markdown and "| craft_wood_pickaxe | 20.0% | 0.0-40.0 |" in markdown
    assert "![The skill DAG](dag.png)" in markdown


def test_report_cli_on_an_export_and_on_bad_input(filled, tmp_path):
    export = tmp_path / "archive.json"
    export.write_text(json.dumps(filled.export(), default=str))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "report",
            "--archive-file",
            str(export),
            "-o",
            str(tmp_path / "report"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["skills"] == 5 and summary["evaluations"] == 3 and (tmp_path / "report" / "report.md").exists()
    missing = subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "report", "--run-dir", str(tmp_path), "-o", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert missing.returncode == 2 and "not a run directory" in missing.stderr


def _run(name: str, agent: str, seed: int, scores: dict[str, tuple[float, float]]):
    """(settings, export) of a run whose agent scored ``benchmark: (rate, rate)`` on two milestones."""
    records = [
        {**evaluation(b, rates=rates, agent=agent, checkpoint_step=10).model_dump(mode="json"), "id": i}
        for i, (b, rates) in enumerate(scores.items())
    ]
    from codesharp.run_settings import RunSettings

    settings = RunSettings(
        run_dir=f"/runs/{name}", key="k" * 64, agent=agent if agent != "codesharp" else None, preset="demo", seed=seed
    )
    return settings, {"skills": [], "evaluations": records}


def test_several_runs_make_table_1_with_seeds_as_mean_min_max_and_the_relative_gain(tmp_path):
    from codesharp_orchestrator.analysis.comparison import paper_gain
    from codesharp_orchestrator.commands.report import write_report

    runs = [
        _run("cs0", "codesharp", 0, {"crafting": (0.3, 0.3), "dungeon": (0.5, 0.5)}),
        _run("cs1", "codesharp", 1, {"crafting": (0.1, 0.1), "dungeon": (0.3, 0.3)}),
        _run("ppo", "craftax-rewards", 0, {"crafting": (0.1, 0.1), "dungeon": (0.1, 0.1)}),
        _run("expert", "task-expert:crafting", 0, {"crafting": (0.05, 0.05)}),
    ]
    data = write_report(runs[0][1], tmp_path, runs=runs)
    crafting = data["table1"]["crafting"]
    assert list(crafting) == ["codesharp (demo)", "craftax-rewards (demo)", "task-expert (demo)"]
    assert crafting["codesharp (demo)"] == pytest.approx(
        {"mean": 20.0, "min": 10.0, "max": 30.0, "runs": 2, "method": "codesharp"}
    )
    assert (
        crafting["task-expert (demo)"]["mean"] == pytest.approx(5.0)
        and "task-expert (demo)" not in data["table1"]["dungeon"]
    )
    gain = data["relative_gain"]
    # the task expert has no Dungeon score: every method is averaged over Crafting alone
    assert gain["best_baseline"] == "craftax-rewards (demo)" and gain["benchmarks"] == ["crafting"]
    assert gain["left_out"] == {"dungeon": ["task-expert (demo)"]}
    assert gain["means"] == pytest.approx(
        {"codesharp (demo)": 20.0, "craftax-rewards (demo)": 10.0, "task-expert (demo)": 5.0}
    )
    assert gain["gain_percent"] == pytest.approx(100 * (20 - 10) / 10)
    assert data["milestone_tables"]["dungeon"]["codesharp (demo)"]["craft_wood_pickaxe"] == pytest.approx(0.4)
    markdown = (tmp_path / "report.md").read_text()
    assert "| crafting | 20.00 (10.00, 30.00) | 10.00 | 5.00 | 66.52 (1.68, 93.29) |" in markdown
    assert f"(the paper's Table 1 gives {paper_gain():+.1f} %)" in markdown and round(paper_gain(), 1) == 133.8
    assert "Left out of every average, as a method has no score there: dungeon (no score for task-expert (demo))." in (
        markdown
    )
    assert "table1" in data["figures"] and (tmp_path / "table1.png").exists()


def test_the_report_shows_ablations_scores_over_time_and_the_refinement_gain(filled, tmp_path):
    from codesharp_orchestrator.commands.report import write_report

    for variant, rates in (("full", (0.5, 0.5)), ("no-os", (0.2, 0.2)), ("no-oe-sr-os", (0.1, 0.1))):
        filled.create_evaluation(evaluation("crafting", rates=rates, agent=f"ablation:{variant}"))
    for iteration, rates in ((1, (0.1, 0.1)), (2, (0.3, 0.3))):
        filled.create_evaluation(
            evaluation(
                "dungeon",
                rates=rates,
                iteration=iteration,
                checkpoint_step=30 + iteration,
                env_step=3000 + iteration,
                planner={"prerequisites": [3, 4]},
            )
        )
    payload = {
        "skills": [
            {
                "skill": "MineWood",
                "first_version": 1,
                "elite_version": 2,
                "first": {"rate": 0.25, "low": 0.1, "high": 0.5, "successes": 2, "trials": 8},
                "elite": {"rate": 0.5, "low": 0.2, "high": 0.8, "successes": 4, "trials": 8},
                "gain": 0.25,
            }
        ],
        "episodes": 8,
        "max_steps": 16,
        "seed": 0,
    }
    filled.create_analysis(ev.AnalysisCreate(kind="refinement", checkpoint_step=20, payload=payload))
    data = write_report(filled.export(), tmp_path)
    # Table 9: the run's own agent is the CODE-SHARP row, the replayed full agent a control beside it, all
    # averaged over the benchmarks every row has (the ablations were scored on Crafting only)
    table9 = data["ablations"]
    assert table9["reference"] == "codesharp" and table9["benchmarks"] == ["crafting"]
    assert table9["left_out"] == {"dungeon": ["full", "no-os", "no-oe-sr-os"]}
    rows = table9["rows"]
    assert list(rows) == ["codesharp", "full", "no-os", "no-oe-sr-os"]
    assert rows["codesharp"]["average"] == pytest.approx(20.0) and rows["codesharp"]["paper_average"] == 50.55
    assert rows["full"]["decrease"] == pytest.approx(30.0) and rows["no-oe-sr-os"]["decrease"] == pytest.approx(-10.0)
    dungeon = data["over_time"]["benchmarks"]["dungeon"]
    assert [(p["iteration"], round(p["score"], 6)) for p in dungeon] == [(1, 10.0), (2, 30.0)]
    assert dungeon[1]["solver_complexity"] == pytest.approx((2 + 3) / 2)  # MineWood (2), PlaceCraftingTable (3)
    assert data["over_time"]["complexity"][-1] == {
        "iteration": 2,
        "average": pytest.approx((1 + 1 + 1 + 2 + 3) / 5),
        "skills": 5,
    }
    means = {"mean_first": 0.25, "mean_elite": 0.5, "mean_gain": 0.25, "relative_gain_percent": 100.0}
    assert data["refinement"] == {**payload, **means}
    markdown = (tmp_path / "report.md").read_text()
    assert "| CODE-SHARP (the run's own agent) | 20.00 | — | 50.55 | 20.00 | 30.00 |" in markdown
    assert "| full (replayed: the control) | 50.00 | +30.00 | - | 50.00 | - |" in markdown
    assert "| no-oe-sr-os | 10.00 | -10.00 | 13.50 | 10.00 | - |" in markdown
    assert (
        "Mean success of the first versions 25.00 %, of the elites 50.00 %: +25.00 percentage points, a relative "
        "gain of +100.0 % (the paper, §4: 24.30 % to 41.02 %, +68.8 %)." in markdown
    )
    assert "| MineWood | v1: 25.0% [10.0, 50.0] | v2: 50.0% [20.0, 80.0] | +25.0 |" in markdown
    assert {"ablations", "over_time"} <= set(data["figures"])


def test_table_9_without_the_runs_own_scores_measures_from_the_replayed_full_agent(filled):
    from codesharp_orchestrator.commands.report import ablation_table

    for variant, rates in (("full", (0.5, 0.5)), ("no-os", (0.2, 0.2))):
        filled.create_evaluation(evaluation("crafting", rates=rates, agent=f"ablation:{variant}"))
    ablations = [e for e in filled.export()["evaluations"] if e["agent"].startswith("ablation:")]
    table = ablation_table(ablations, {})
    assert table["reference"] == "full" and table["left_out"] == {}
    assert table["rows"]["no-os"]["decrease"] == pytest.approx(-30.0) and table["rows"]["full"]["decrease"] == 0.0
    assert ablation_table([], {"crafting": 20.0}) is None
