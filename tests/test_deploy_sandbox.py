"""The seccomp profile of the sandbox containers (``deploy/seccomp/sandbox.json``), loaded
into real processes with libseccomp as runc loads it: it refuses what a capability-less
container never needs, and still lets a sandbox child isolate itself the way it must in a
container (as a user without capabilities: a user, network and mount namespace of its own,
its tmpfs covers), and a whole sandbox check with JAX and Craftax run under it."""

import json
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from sandbox_cases import PAPER_SKILLS

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "deploy" / "seccomp" / "sandbox.json"
LOADER = Path(__file__).with_name("seccomp_profile.py")

PROBE = """
import ctypes, json, os
libc = ctypes.CDLL(None, use_errno=True)
def call(number, *args):
    return 0 if libc.syscall(number, *[ctypes.c_long(a) for a in args]) >= 0 else ctypes.get_errno()
def in_child(number, *args):
    pid = os.fork()
    if pid == 0:
        os._exit(call(number, *args))
    return os.waitpid(pid, 0)[1] >> 8
print(json.dumps({"unshare_newpid": in_child(272, 0x20000000), "keyctl": call(250, 0, 0, 0, 0),
                  "bpf": call(321, 0, 0, 0), "ptrace": in_child(101, 0, 0, 0, 0), "clone3": call(435, 0, 0),
                  "fork": in_child(57)}))
"""

# As in the runtime image: the unprivileged user 10001, without capabilities (a root test
# process becomes it; a non-root one already is such a user), then the child's isolation step.
ISOLATE = """
import ctypes, json, os, sys
from codesharp_sandbox.child import effective_capabilities, isolate
if os.geteuid() == 0:
    os.setgroups([])
    os.setresgid(10001, 10001, 10001)
    os.setresuid(10001, 10001, 10001)
    ctypes.CDLL(None).prctl(4, 1, 0, 0, 0)  # PR_SET_DUMPABLE, as a process started as that user is
print(json.dumps({**isolate([sys.argv[1]]), "uid": os.geteuid(), "capabilities": effective_capabilities()}))
"""

pytestmark = pytest.mark.skipif(
    sys.platform != "linux" or platform.machine() != "x86_64",
    reason="the probes' system-call numbers are x86_64 Linux ones",
)


def _under(profile: Path | None, *command: str, timeout: float = 60) -> subprocess.CompletedProcess:
    prefix = [sys.executable, str(LOADER), str(profile)] if profile else []
    return subprocess.run([*prefix, *command], capture_output=True, text=True, timeout=timeout)


def test_the_profile_is_the_generators_output(tmp_path):
    sys.path.insert(0, str(PROFILE.parent))
    try:
        import generate
    finally:
        sys.path.pop(0)
    assert json.loads(PROFILE.read_text()) == generate.profile(generate.syscall_names(generate.HEADER))


def test_the_profile_refuses_what_a_container_never_needs():
    free = json.loads(_under(None, sys.executable, "-c", PROBE).stdout)
    confined = _under(PROFILE, sys.executable, "-c", PROBE)
    assert confined.returncode == 0, confined.stderr
    confined = json.loads(confined.stdout)
    # Without the filter these calls reach the kernel (done, or refused for their arguments).
    assert free["unshare_newpid"] == 0 and free["ptrace"] == 0 and free["keyctl"] != 1
    assert confined == {"unshare_newpid": 1, "keyctl": 1, "bpf": 1, "ptrace": 1, "clone3": 38, "fork": 0}


def test_a_capability_less_sandbox_child_still_isolates_itself_under_it():
    secret = Path(tempfile.mkdtemp(prefix="cs-hidden-"))  # a run directory, reachable from /tmp
    try:
        (secret / "run.json").write_text("{}")
        done = _under(PROFILE, sys.executable, "-c", ISOLATE, str(secret))
    finally:
        shutil.rmtree(secret)
    assert done.returncode == 0, done.stderr
    isolation = json.loads(done.stdout)
    assert isolation.pop("uid") != 0
    assert isolation == {"network": "userns+netns", "hidden": [str(secret)], "capabilities": "0000000000000000"}


@pytest.mark.slow
def test_a_whole_sandbox_check_runs_under_it(tmp_path):
    skill = tmp_path / "mine_wood.py"
    skill.write_text(PAPER_SKILLS["MineWood"])
    done = _under(PROFILE, sys.executable, "-m", "codesharp.cli", "sandbox", "check", str(skill), "--json", timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["ok"] and result["stage"] == "accepted", result
    assert result["isolation"]["network"] in ("netns", "userns+netns") and "weak" not in result["isolation"]
