"""A pytest-xdist hook that puts a crashed worker's native backtrace in its failure report.

`make test` allows core dumps (``ulimit -c unlimited``); where the kernel writes them into the
crashing process's directory (``core_pattern`` = ``core``), gdb reads the crashed thread's
stack from the dump, which is then removed.
"""

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

_SESSION_START = time.time()
_WORKERS_CWD = Path.cwd()  # xdist starts its workers where pytest was started


def _core_dumps_since(start: float, root: Path) -> list[Path]:
    """Core files in ``root`` (the kernel's default names: ``core``, ``core.<pid>``) written
    after ``start``, newest first."""
    found = [p for p in root.glob("core*") if re.fullmatch(r"core(\.\d+)?", p.name) and p.is_file()]
    return sorted((p for p in found if p.stat().st_mtime >= start), key=lambda p: p.stat().st_mtime, reverse=True)


def native_backtrace(core: Path, executable: str = sys.executable, timeout_s: float = 300) -> str:
    """The crashed thread's native backtrace in ``core`` as gdb reads it (or why it could not)."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return f"no gdb to read {core} with"
    command = [gdb, "-batch", "-nx", "-ex", "bt 60", executable, str(core)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"gdb did not read {core} within {timeout_s:.0f} s"
    signal = [line for line in done.stdout.splitlines() if line.startswith("Program terminated")]
    frames = [line for line in done.stdout.splitlines() if line.startswith("#")]
    # Python's faulthandler re-raises the signal: the crash is where its handler was called
    handler = [i for i, frame in enumerate(frames) if "<signal handler called>" in frame]
    frames = frames[handler[-1] + 1 :] if handler else frames
    return "\n".join(signal + frames) if frames else done.stdout[-4000:] + done.stderr[-2000:]


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    """A test worker that died (a signal in native code) gets its native backtrace in the
    failure's report, read from its core dump (`make test` allows them), which is then
    removed (a JAX process's core takes gigabytes)."""
    cores = _core_dumps_since(_SESSION_START, _WORKERS_CWD)
    if not cores:
        text = "no core dump of the worker was found (`ulimit -c` or the kernel's core_pattern)"
    else:
        text = native_backtrace(cores[0])
        for core in cores:
            core.unlink(missing_ok=True)
    report.longrepr = f"{report.longrepr}\nnative backtrace of the worker:\n{text}"
