"""The run directory's settings file keeps its secrets to the run's user."""

import json
import stat

from codesharp.run_settings import RunSettings
from codesharp_orchestrator.commands.rundir import RUN_FILE, write_settings


def test_run_json_and_run_dir_are_private_also_when_resumed(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir(mode=0o755)
    (run_dir / RUN_FILE).write_text("{}")
    (run_dir / RUN_FILE).chmod(0o644)  # as an older version, or a copy, left it
    write_settings(RunSettings(run_dir=str(run_dir), key="k" * 64, token="t" * 48))
    assert stat.S_IMODE(run_dir.stat().st_mode) == 0o700
    assert stat.S_IMODE((run_dir / RUN_FILE).stat().st_mode) == 0o600
    assert json.loads((run_dir / RUN_FILE).read_text())["token"] == "t" * 48


def _run(*args: str, env: dict | None = None):
    import os
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "run", "--json", *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**{k: v for k, v in os.environ.items() if k != "CODESHARP_ARCHIVE_TOKEN"}, **(env or {})},
    )


def test_a_run_on_an_archive_or_cluster_it_cannot_use_says_which_within_seconds(tmp_path, sqlite_template):
    import shutil

    from conftest import TOKEN, free_port, live_archive

    shutil.copy(sqlite_template, tmp_path / "archive.db")
    nowhere, no_cluster = f"http://127.0.0.1:{free_port()}", f"127.0.0.1:{free_port()}"
    token = {"CODESHARP_ARCHIVE_TOKEN": TOKEN}
    with live_archive(f"sqlite:///{tmp_path / 'archive.db'}") as archive:  # each refusal within _run's timeout
        missing = _run("--run-dir", str(tmp_path / "a"), "--archive-url", archive.url)
        unreachable = _run("--run-dir", str(tmp_path / "b"), "--archive-url", nowhere, env=token)
        wrong = _run(
            "--run-dir", str(tmp_path / "c"), "--archive-url", archive.url, env={"CODESHARP_ARCHIVE_TOKEN": "x" * 24}
        )
        no_ray = _run(
            "--run-dir", str(tmp_path / "d"), "--archive-url", archive.url, "--ray-address", no_cluster, env=token
        )
        both = _run("--run-dir", str(tmp_path / "e"), "--archive-url", archive.url, "--db", "sqlite:///x.db", env=token)
    assert missing.returncode == 2 and "CODESHARP_ARCHIVE_TOKEN" in missing.stderr
    assert unreachable.returncode == 2 and f"cannot use the archive at {nowhere}" in unreachable.stderr
    assert wrong.returncode == 2 and f"cannot use the archive at {archive.url}" in wrong.stderr
    assert no_ray.returncode == 2 and f"cannot reach the Ray cluster at {no_cluster}" in no_ray.stderr
    assert both.returncode == 2 and "leave out --db" in both.stderr
    assert not any((tmp_path / d / RUN_FILE).exists() for d in "abcde")  # nothing written


def test_a_run_on_a_running_archive_never_stores_its_token(tmp_path, monkeypatch):
    from codesharp_orchestrator.commands.rundir import load_settings

    run_dir = tmp_path / "run"
    write_settings(RunSettings(run_dir=str(run_dir), key="k" * 64, token="t" * 48, archive_url="http://archive:8600"))
    assert "token" not in json.loads((run_dir / RUN_FILE).read_text())
    monkeypatch.setenv("CODESHARP_ARCHIVE_TOKEN", "s" * 32)
    assert load_settings(run_dir).token == "s" * 32  # --resume takes it from the environment again


def test_gpu_shares_follow_the_cluster_unless_configured():
    from codesharp_orchestrator.topology import gpu_shares

    assert gpu_shares(0, 2) == (0.0, 0.0)  # a CPU cluster: nothing asks for a GPU
    assert gpu_shares(1, 2) == (0.5, 0.25)  # one GPU: half for the learner, the rest shared
    assert gpu_shares(4, 2) == (1.0, 0.5)  # the learner a whole GPU, evaluators at most half each
    assert gpu_shares(2, 4) == (1.0, 0.25)
    assert gpu_shares(8, 1, learner=0.0, evaluator=0.0) == (0.0, 0.0)  # configured: as given


def test_the_evaluators_cpu_shares_fit_beside_the_learner_and_the_sandbox_workers():
    from codesharp_orchestrator.topology import LEARNER_CPUS, SANDBOX_CPUS, evaluator_cpus

    assert evaluator_cpus(2, 1, 2) == 0.5  # at most half a core each
    assert evaluator_cpus(2, 2, 2) == 0.25  # two cores: 1 + 2 x 0.25 + 2 x 0.25
    assert LEARNER_CPUS + 2 * evaluator_cpus(2, 2, 2) + 2 * SANDBOX_CPUS <= 2
    assert evaluator_cpus(16, 4, 4) == 0.5
    assert evaluator_cpus(1, 1, 2) == 0.05  # nothing left: the smallest share (Ray then waits for room)


def test_learnability_candidates_are_dealt_to_the_evaluators_and_gathered_back_in_order():
    from codesharp_orchestrator.phases.state import dealt, gathered

    candidates = list("abcde")
    assert dealt(candidates, 2) == [["a", "c", "e"], ["b", "d"]]
    assert dealt(candidates, 1) == [candidates]
    assert dealt(["a"], 3) == [["a"], [], []]
    for hands in (1, 2, 3, 7):
        answers = [[{"of": c} for c in hand] for hand in dealt(candidates, hands)]  # one answer per candidate
        assert gathered(answers) == [{"of": c} for c in candidates]


def _run_args(*args: str):
    import argparse

    from codesharp_orchestrator.commands.run import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    return parser.parse_args(["run", *args])


def test_resume_if_exists_starts_a_run_once_and_then_continues_it(tmp_path):
    import pytest

    from codesharp.config import ConfigError
    from codesharp_orchestrator.commands.run import _settings

    run_dir = tmp_path / "run"
    first = _settings(_run_args("--resume-if-exists", "--run-dir", str(run_dir), "--seed", "7"))
    assert first.run_dir == str(run_dir) and first.seed == 7  # nothing there yet: a new run
    write_settings(first)
    again = _settings(_run_args("--resume-if-exists", "--run-dir", str(run_dir), "--seed", "8", "--iterations", "3"))
    assert again.key == first.key and again.seed == 7 and again.iterations == 3  # the same run, continued
    with pytest.raises(ConfigError, match="needs --run-dir"):
        _settings(_run_args("--resume-if-exists"))
    with pytest.raises(ConfigError, match="holds a run already"):
        _settings(_run_args("--run-dir", str(run_dir)))


def test_a_run_json_from_an_earlier_version_reads_with_the_defaults_it_implies(tmp_path):
    """No proposer (the offline FM then proposed the library's skills), no Ray token, nulls
    where a field did not apply, a key this version no longer knows: all read."""
    from codesharp_orchestrator.commands.rundir import load_settings

    old = {
        "run_dir": str(tmp_path),
        "preset": "demo",
        "config_file": None,
        "iterations": None,
        "seed": 3,
        "db": "sqlite:///x.db",
        "fm": {"backend": "offline", "seed": 3},
        "key": "k" * 64,
        "token": "t" * 48,
        "retired_setting": 1,
    }
    (tmp_path / RUN_FILE).write_text(json.dumps(old))
    settings = load_settings(tmp_path)
    assert settings.fm.proposer == "library" and settings.ray_token is None and settings.seed == 3
    assert settings.agent is None and settings.path == tmp_path
