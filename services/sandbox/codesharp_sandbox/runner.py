"""The parent side of a sandbox check: static checks here, dynamic checks in a fresh child.

A :class:`SandboxRunner` keeps one child warm (spawned, isolated, JAX loaded, waiting for
code), so a check pays only for tracing and running the skill; every child checks exactly
one skill and exits, so no check can leave anything behind for the next. The parent kills
the child's whole process group on the wall-clock timeout.
"""

import collections
import contextlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from pydantic import ValidationError

from codesharp.config import DEFAULT_COST_FACTOR, DEFAULT_ROWS
from codesharp.sharp.acceptance import certify
from codesharp.sharp.artifact import artifact_hash
from codesharp.sharp.check_result import CheckResult
from codesharp.sharp.cost import CostBudget
from codesharp.sharp.static_check import StaticRejection, normalise_source, source_hash, validate_source
from codesharp_sandbox import budget as cost_budget
from codesharp_sandbox import states

CHECKER = "codesharp-sandbox/1"
STAGES = ("parse", "static", "import", "instantiate", "trace", "types", "export", "archive", "timeout", "resources")
#: The longest line the parent reads from a check process: room for a result with the
#: largest artifact (codesharp.schemas.archive.MAX_ARTIFACT_CHARS) and source, JSON-escaped.
MAX_MESSAGE_BYTES = 8 << 20
OVERSIZED = object()  # queued in place of a longer line


@dataclass(frozen=True)
class SandboxLimits:
    """Bounds on one check. ``timeout_s`` runs from the moment the code is sent. ``rows``:
    the batch of transitions the skill's cost is bounded at (the learner's; certified),
    within ``cost_factor`` times the paper library's heaviest skill
    (:mod:`codesharp.sharp.cost`)."""

    timeout_s: float = 60.0
    startup_timeout_s: float = 180.0
    cpu_s: int = 60
    memory_mb: int = 4096
    file_size_mb: int = 16
    open_files: int = 512
    processes: int = 512
    rows: int = DEFAULT_ROWS
    cost_factor: float = DEFAULT_COST_FACTOR

    def __post_init__(self):
        for name, value in asdict(self).items():
            if value <= 0:
                raise ValueError(f"sandbox limit {name} must be positive, got {value}")
        if self.cost_factor < 1:
            raise ValueError(
                f"sandbox limit cost_factor must be at least 1 (a multiple of the library's heaviest "
                f"skill), got {self.cost_factor}"
            )


def _clean_environment(workdir: str) -> dict[str, str]:
    """No secrets, tokens or proxies: only what Python and JAX need on the CPU."""
    return {
        "PATH": "/usr/bin:/bin",
        "HOME": workdir,
        "TMPDIR": workdir,
        "LANG": "C.UTF-8",
        "JAX_PLATFORMS": "cpu",
        "JAX_ENABLE_COMPILATION_CACHE": "false",
        "PYTHONDONTWRITEBYTECODE": "1",
        "OMP_NUM_THREADS": "1",
    }


def secret_directories(extra: Sequence[str] = ()) -> list[str]:
    """The existing directories a check process must not see: ``extra`` (a run directory),
    this project's caches (compile cache, sandbox states), Ray's token directory and its
    temporary directory (sessions, sockets, logs)."""
    home = os.path.expanduser("~")
    candidates = [
        *extra,
        os.path.join(home, ".cache", "codesharp"),
        os.path.join(home, ".ray"),
        os.environ.get("RAY_TMPDIR") or os.path.join(tempfile.gettempdir(), "ray"),
    ]
    found = []
    for path in candidates:
        path = os.path.realpath(path)
        if os.path.isdir(path) and path not in found:
            found.append(path)
    return found


class _Child:
    """One spawned check process and the threads that drain its pipes."""

    def __init__(self, states_path: str, limits: SandboxLimits, hidden: Sequence[str], budget: CostBudget):
        self.workdir = tempfile.mkdtemp(prefix="codesharp-sandbox-")
        if os.geteuid() == 0:
            try:
                os.chown(self.workdir, 65534, 65534)
            except OSError:
                pass  # nobody is not mapped here (a user namespace): the child cannot drop to it either
        self.hidden = list(hidden)
        self.started = time.perf_counter()
        states_fd = os.open(states_path, os.O_RDONLY)  # its own offset; the child cannot see the path
        try:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-I",
                    "-m",
                    "codesharp_sandbox.child",
                    str(states_fd),
                    json.dumps(asdict(limits)),
                    json.dumps(self.hidden),
                    json.dumps(budget.as_dict()),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                pass_fds=(states_fd,),
                cwd=self.workdir,
                env=_clean_environment(self.workdir),
                start_new_session=True,
                close_fds=True,
            )
        finally:
            os.close(states_fd)
        self.lines: queue.Queue[bytes | None] = queue.Queue()
        self.stderr: collections.deque[str] = collections.deque(maxlen=40)
        threading.Thread(target=self._drain_stdout, daemon=True).start()
        threading.Thread(target=self._drain_stderr, daemon=True).start()
        self.isolation: dict[str, Any] | None = None

    def _drain_stdout(self) -> None:
        cut = False  # inside a line over MAX_MESSAGE_BYTES: its rest is dropped
        for line in iter(lambda: self.process.stdout.readline(MAX_MESSAGE_BYTES), b""):
            if not cut:
                self.lines.put(line if line.endswith(b"\n") or len(line) < MAX_MESSAGE_BYTES else OVERSIZED)
            cut = not line.endswith(b"\n") and len(line) == MAX_MESSAGE_BYTES
        self.lines.put(None)

    def _drain_stderr(self) -> None:
        for line in iter(lambda: self.process.stderr.readline(4096), b""):
            self.stderr.append(line.decode("utf-8", "replace").rstrip())

    def next_message(self, deadline: float) -> dict | None:
        """The next JSON line before ``deadline`` (perf_counter), or None when the child
        exited or the deadline passed."""
        while (left := deadline - time.perf_counter()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                return None
            if line is None:
                return None
            if line is OVERSIZED:
                return {"oversized": True}
            try:
                message = json.loads(line)
            except ValueError:
                continue
            if isinstance(message, dict):
                return message
        return None

    def wait_exit(self, deadline: float) -> None:
        """Wait until the process has exited or ``deadline`` (perf_counter) passed."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(max(deadline - time.perf_counter(), 0))

    def wait_ready(self, timeout_s: float) -> bool:
        """Whether the child said it is ready and is still alive (a warm child killed while
        it waited is replaced, not blamed on the next code)."""
        if self.isolation is None:
            message = self.next_message(time.perf_counter() + timeout_s)
            if not message or not message.get("ready"):
                return False
            self.isolation = message["isolation"]
        return self.process.poll() is None

    def send(self, request: dict) -> None:
        """Write the request; to a child that died meanwhile nothing is written, and its
        death is then the verdict (:meth:`next_message` finds its output closed)."""
        try:
            self.process.stdin.write(json.dumps(request).encode() + b"\n")
            self.process.stdin.flush()
        except BrokenPipeError:
            pass

    def kill(self) -> None:
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.process.wait()
        for pipe in (self.process.stdin, self.process.stdout, self.process.stderr):
            with contextlib.suppress(BrokenPipeError):  # a request the dead child never read
                pipe.close()
        shutil.rmtree(self.workdir, ignore_errors=True)


class SandboxUnavailable(RuntimeError):
    """The sandbox itself could not run (not a verdict on the code)."""


WEAK_ISOLATION_ENV = "CODESHARP_SANDBOX_ALLOW_WEAK_ISOLATION"


def isolation_shortfall(isolation: dict[str, Any], parent_euid: int, hidden: Sequence[str]) -> str | None:
    """What a ready child's isolation lacks (None: nothing): its own network namespace,
    every directory of ``hidden`` covered, no capabilities, and, when the parent runs as
    root, the drop to ``nobody``."""
    if isolation.get("network") not in ("netns", "userns+netns"):
        return "it could not enter a network namespace of its own"
    uncovered = [path for path in hidden if path not in isolation.get("hidden", [])]
    if uncovered:
        return f"it could not hide {uncovered[0]} from the checked code"
    if parent_euid == 0 and isolation.get("uid") != 65534:
        return f"it still runs as uid {isolation.get('uid')}, not nobody"
    if isolation.get("capabilities") != "0000000000000000":
        return f"it kept capabilities {isolation.get('capabilities')}"
    return None


def _death_reason(returncode: int | None) -> str:
    if returncode is None:
        return "it did not answer"
    names = {
        -signal.SIGXCPU: "it ran out of CPU time",
        -signal.SIGKILL: "it was killed (CPU time or memory exhausted)",
        -signal.SIGXFSZ: "it tried to write a file larger than the limit",
        -signal.SIGSEGV: "it crashed (segmentation fault), typically from exhausted memory or stack",
        -signal.SIGABRT: "it aborted, typically from exhausted memory",
    }
    return names.get(returncode, f"it exited with status {returncode}")


def rejection(stage: str, error: str, source: str, **extra: Any) -> dict[str, Any]:
    """A check's result that refuses ``source`` at ``stage`` with ``error`` (and any
    ``extra`` fields), as the isolated child reports it."""
    result: dict[str, Any] = {
        "ok": False,
        "stage": stage,
        "error": error,
        "warnings": [],
        "traceback": "",
        "source": source,
        "content_hash": source_hash(source),
        "checker": CHECKER,
    }
    result.update(extra)
    return result


class SandboxRunner:
    """Checks skill code in isolated child processes, one warm child at a time.

    ``key``: when given, accepted results carry ``certificate`` (see
    :mod:`codesharp.sharp.acceptance`); the child never sees it. ``hidden``: directories
    the child must not see besides :func:`secret_directories`. Isolation fails closed: a
    child that could not isolate itself checks nothing (:class:`SandboxUnavailable`)
    unless ``allow_weak_isolation`` (default: ``$CODESHARP_SANDBOX_ALLOW_WEAK_ISOLATION=1``)
    says otherwise; then each result's ``isolation`` records the shortfall as ``weak`` and
    its certificate says ``weak`` too. ``budget``: the cost budget (default: measured for
    ``limits.rows`` and ``limits.cost_factor``, :mod:`codesharp_sandbox.budget`); the
    certificate names its rows.
    """

    def __init__(
        self,
        limits: SandboxLimits | None = None,
        states_path: str | None = None,
        key: str | None = None,
        warm: bool = True,
        allow_weak_isolation: bool | None = None,
        hidden: Sequence[str] = (),
        budget: CostBudget | None = None,
    ):
        self.limits = limits or SandboxLimits()
        self.states_path = states.ensure(states_path)
        self.budget = budget or cost_budget.budget(self.limits.rows, self.limits.cost_factor)
        self.key = key
        self.hidden = secret_directories(hidden)
        self.warm = warm
        if allow_weak_isolation is None:
            allow_weak_isolation = os.environ.get(WEAK_ISOLATION_ENV, "") == "1"
        self.allow_weak_isolation = allow_weak_isolation
        self._lock = threading.Lock()
        self._standby: _Child | None = _Child(self.states_path, self.limits, self.hidden, self.budget) if warm else None

    def check(self, code: str, archive: dict[int, list[int]] | None = None) -> CheckResult:
        """Check ``code`` (against ``archive``, index -> prerequisite indices, if given).

        Raises :class:`SandboxUnavailable` when no check process can start at all."""
        started = time.perf_counter()
        try:
            validated = validate_source(code)
        except StaticRejection as error:
            source = normalise_source(code) if isinstance(code, str) else ""
            return CheckResult.model_validate(
                rejection(error.stage, str(error), source, timings={"total_s": time.perf_counter() - started})
            )
        static_s = time.perf_counter() - started
        with self._lock:
            child = self._ready_child(self._standby)
            self._standby = None
            waited = time.perf_counter() - started - static_s
            result = self._run(child, validated.source, archive)
            if self.warm:
                self._standby = _Child(self.states_path, self.limits, self.hidden, self.budget)
        result.update(source=validated.source, content_hash=validated.content_hash, checker=CHECKER)
        result.setdefault("class_name", validated.class_name)
        result["timings"].update(
            static_s=round(static_s, 4), wait_ready_s=round(waited, 4), total_s=round(time.perf_counter() - started, 4)
        )
        try:
            checked = CheckResult.model_validate(result)
        except ValidationError as error:  # the child's answer is not a verdict: nothing it says is kept
            first = error.errors()[0]
            return CheckResult.model_validate(
                rejection(
                    "resources",
                    f"the check process answered something that is not a verdict "
                    f"({'.'.join(map(str, first['loc']))}: {first['msg']})",
                    validated.source,
                    timings=result["timings"],
                    isolation=result["isolation"],
                )
            )
        if checked.ok and self.key:
            level = "weak" if checked.isolation.get("weak") else "strict"
            certificate = certify(
                validated.content_hash, artifact_hash(checked.artifact), self.key, level, self.budget.rows
            )
            checked = checked.model_copy(update={"certificate": certificate})
        return checked

    def _ready_child(self, standby: _Child | None) -> _Child:
        """A ready child: the warm one, or a fresh one if it is missing or died waiting."""
        for child in ([standby] if standby else []) + [None]:
            child = child or _Child(self.states_path, self.limits, self.hidden, self.budget)
            if child.wait_ready(self.limits.startup_timeout_s):
                return self._isolated_enough(child)
            child.kill()
            detail = " | ".join(list(child.stderr)[-3:])
            reason = _death_reason(child.process.returncode)
        raise SandboxUnavailable(f"the sandbox process did not start ({reason}): {detail}")

    def _isolated_enough(self, child: _Child) -> _Child:
        shortfall = isolation_shortfall(child.isolation, os.geteuid(), child.hidden)
        if shortfall is None:
            return child
        if not self.allow_weak_isolation:
            child.kill()
            raise SandboxUnavailable(
                f"refusing to check code: the sandbox process is not isolated ({shortfall}); fix the host (user "
                f"namespaces, root) or set {WEAK_ISOLATION_ENV}=1 to accept weaker isolation, recorded on every result"
            )
        child.isolation = {**child.isolation, "weak": shortfall}
        return child

    def _run(self, child: _Child, source: str, archive) -> dict[str, Any]:
        try:
            child.send({"code": source, "archive": archive})
            sent = time.perf_counter()
            deadline = sent + self.limits.timeout_s
            result = child.next_message(deadline)
            if result is None:
                child.wait_exit(deadline)  # its output closes a moment before it can be reaped
            elapsed = time.perf_counter() - sent
            timed_out = result is None and child.process.poll() is None
        finally:
            child.kill()
        if result is not None and result.get("oversized"):
            result = rejection(
                "resources",
                (
                    f"the check's answer was over {MAX_MESSAGE_BYTES:,} bytes (a skill's result, artifact included, "
                    "is far smaller); keep constants and values small"
                ),
                source,
            )
        elif result is None and timed_out:
            result = rejection(
                "timeout",
                (
                    f"the check did not finish within {self.limits.timeout_s:.0f} s and was killed; look for endless "
                    "or very long loops, huge constants, or programs that take too long to compile"
                ),
                source,
            )
        elif result is None:
            result = rejection(
                "resources",
                (
                    f"the check process stopped before answering: {_death_reason(child.process.returncode)}; "
                    f"stay within {self.limits.memory_mb} MiB of memory and {self.limits.cpu_s} s of CPU"
                ),
                source,
            )
        result["isolation"] = child.isolation  # as the parent saw it (with "weak" where allowed)
        result["timings"] = {**result.get("timings", {}), "check_s": round(elapsed, 4)}
        return result

    def wait_standby(self) -> bool:
        """Block until the warm child is ready (True when there is none to wait for)."""
        with self._lock:
            child = self._standby
            return child is None or child.wait_ready(self.limits.startup_timeout_s)

    @property
    def standby_pid(self) -> int | None:
        child = self._standby
        return child.process.pid if child else None

    def close(self) -> None:
        with self._lock:
            if self._standby is not None:
                self._standby.kill()
                self._standby = None

    def __enter__(self) -> "SandboxRunner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
