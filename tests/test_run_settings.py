"""The run directory's settings file keeps its secrets to the run's user."""

import json
import stat

from codesharp_orchestrator.run import RUN_FILE, _write_settings


def test_run_json_and_run_dir_are_private_also_when_resumed(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir(mode=0o755)
    (run_dir / RUN_FILE).write_text("{}")
    (run_dir / RUN_FILE).chmod(0o644)  # as an older version, or a copy, left it
    _write_settings({"run_dir": str(run_dir), "key": "k" * 64, "token": "t" * 48})
    assert stat.S_IMODE(run_dir.stat().st_mode) == 0o700
    assert stat.S_IMODE((run_dir / RUN_FILE).stat().st_mode) == 0o600
    assert json.loads((run_dir / RUN_FILE).read_text())["token"] == "t" * 48
