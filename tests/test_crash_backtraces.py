"""A test worker that dies in native code leaves its native backtrace in the report."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
# pytest as `make test` runs it: core dumps allowed up to the hard limit
ALLOW_CORE_DUMPS = 'ulimit -c "$(ulimit -H -c)" && exec "$0" "$@"'
PYTEST_ALLOWING_CORE_DUMPS = ["bash", "-c", ALLOW_CORE_DUMPS, sys.executable, "-m", "pytest"]


@pytest.mark.skipif(
    Path("/proc/sys/kernel/core_pattern").read_text().strip() != "core",
    reason="the kernel's core_pattern does not write core files where the process runs",
)
def test_a_worker_that_aborts_reports_its_native_backtrace_and_leaves_no_core(tmp_path):
    (tmp_path / "conftest.py").write_text("from crash_backtraces import pytest_handlecrashitem  # noqa: F401\n")
    (tmp_path / "test_dies.py").write_text("import os\n\n\ndef test_dies():\n    os.abort()\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [*PYTEST_ALLOWING_CORE_DUMPS, "-q", "-n", "1", "-p", "no:cacheprovider", "test_dies.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1, done.stdout + done.stderr
    report = done.stdout[done.stdout.index("native backtrace of the worker:") :]
    frames = [line for line in report.splitlines() if line.startswith("#")]
    assert "Program terminated with signal SIGABRT" in report, report
    assert any("abort" in frame for frame in frames), report  # where it died, not the faulthandler's re-raise
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("core") and p.is_file()]
