"""``codesharp report`` on an archive with skills, success-rate history and evaluations."""

import json
import subprocess
import sys

import pytest

from archive_data import add_seed, skill
from codesharp.schemas import archive as s
from test_archive_evaluations import evaluation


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
    from codesharp_orchestrator.report import write_report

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
    assert saved["growth"] == [{"iteration": 0, "skills": 3}, {"iteration": 1, "skills": 4}, {"iteration": 2, "skills": 5}]
    assert [p["value"] for p in saved["success_rates"]["MineWood"]] == [0.2, 0.5, 0.7]
    markdown = (tmp_path / "report.md").read_text()
    assert "| crafting | 20.00 |" in markdown and "| craft_wood_pickaxe | 20.0% | 0.0-40.0 |" in markdown
    assert "![The skill DAG](dag.png)" in markdown


def test_report_cli_on_an_export_and_on_bad_input(filled, tmp_path):
    export = tmp_path / "archive.json"
    export.write_text(json.dumps(filled.export(), default=str))
    out = subprocess.run([sys.executable, "-m", "codesharp.cli", "report", "--archive-file", str(export),
                          "-o", str(tmp_path / "report"), "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["skills"] == 5 and summary["evaluations"] == 3 and (tmp_path / "report" / "report.md").exists()
    missing = subprocess.run([sys.executable, "-m", "codesharp.cli", "report", "--run-dir", str(tmp_path), "-o",
                              str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "not a run directory" in missing.stderr
