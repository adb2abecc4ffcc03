"""``codesharp run`` stopped with SIGTERM (what a container runtime or a job scheduler
sends) ends as Ctrl-C does: exit 130, the way to resume said, its processes gone."""

import pytest
from run_setup import COMPILE_WAIT_S, TINY_RUN, Run, all_gone, descendants

pytestmark = [pytest.mark.slow, pytest.mark.timeout(COMPILE_WAIT_S)]


def test_a_run_stopped_with_sigterm_says_how_to_resume_and_leaves_no_process(tmp_path):
    config, run_dir, log = tmp_path / "tiny.toml", tmp_path / "run", tmp_path / "stderr.log"
    config.write_text(TINY_RUN)
    with Run("--config", str(config), "--run-dir", str(run_dir), log_path=log) as run:
        run.wait_for(event="phase", iteration=1, phase="discovery", timeout_s=COMPILE_WAIT_S)  # Ray and the actors up
        left = descendants(run.process.pid)
        run.process.terminate()
        code = run.finish(timeout_s=180)
    stderr = log.read_text()
    assert code == 130, stderr[-3000:]  # Ray's own handler would abort the driver (signal 6) instead
    assert f"stopped; continue with --resume --run-dir {run_dir}" in stderr
    assert left and all_gone(left)
