"""``codesharp sandbox check`` and ``codesharp bench sandbox`` as real processes."""

import json

import pytest
from archive_data import add_seed
from conftest import TOKEN
from sandbox_cases import PAPER_SKILLS, skill
from test_archive_cli import Served, codesharp

from codesharp.clients.archive import ArchiveClient

pytestmark = pytest.mark.slow


def last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def test_check_exit_codes_and_json(tmp_path):
    good, bad = tmp_path / "good.py", tmp_path / "bad.py"
    good.write_text(PAPER_SKILLS["MineWood"])
    bad.write_text("import os\n" + skill())
    accepted = codesharp("sandbox", "check", str(good), "--json", timeout=300)
    assert accepted.returncode == 0, accepted.stderr
    result = last_json(accepted.stdout)
    assert result["ok"] and result["stage"] == "accepted" and result["error"] == ""
    rejected = codesharp("sandbox", "check", str(bad), "--json", timeout=300)
    assert rejected.returncode == 1
    result = last_json(rejected.stdout)
    assert not result["ok"] and result["stage"] == "static" and "import 'os'" in result["error"]
    human = codesharp("sandbox", "check", str(bad), timeout=300)
    assert human.returncode == 1 and "rejected at stage static" in human.stdout


def test_check_against_a_live_archive_and_files(tmp_path):
    served = Served(f"sqlite:///{tmp_path}/a.db").wait_ready()
    try:
        with ArchiveClient(served.url, TOKEN) as client:
            add_seed(client)
            graph = client.graph()
        indices = sorted(node.index for node in graph.nodes)
        good, unknown = tmp_path / "good.py", tmp_path / "unknown.py"
        good.write_text(skill(prereq=f"return {indices[0]}, 0.0, False", index=50))
        unknown.write_text(skill(prereq="return 77, 0.0, False", index=50))
        ok = codesharp("sandbox", "check", str(good), "--archive", served.url, "--json", timeout=300)
        assert ok.returncode == 0 and last_json(ok.stdout)["prerequisites"] == [indices[0]]
        missing = codesharp("sandbox", "check", str(unknown), "--archive", served.url, "--json", timeout=300)
        assert missing.returncode == 1 and last_json(missing.stdout)["stage"] == "archive"
        graph_file = tmp_path / "graph.json"
        graph_file.write_text(graph.model_dump_json())
        from_file = codesharp("sandbox", "check", str(unknown), "--archive", str(graph_file), "--json", timeout=300)
        assert last_json(from_file.stdout)["stage"] == "archive"
    finally:
        served.kill()


def test_unusable_inputs_say_why(tmp_path):
    missing = codesharp("sandbox", "check", str(tmp_path / "nope.py"), "--json")
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    code = tmp_path / "s.py"
    code.write_text(skill())
    bad_archive = codesharp("sandbox", "check", str(code), "--archive", str(tmp_path / "none.json"), "--json")
    assert bad_archive.returncode == 2 and "cannot use --archive" in bad_archive.stderr


def test_bench_sandbox_prints_figures():
    run = codesharp("bench", "sandbox", "--workers", "1", "--checks", "2", "--json", timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    figures = last_json(run.stdout)
    assert figures["accepted"] == 2 and figures["checks_per_min"] > 0 and figures["memory_per_worker_mb"] > 0
