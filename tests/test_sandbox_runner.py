"""Dynamic sandbox checks in real isolated child processes on real Craftax states."""

import json
import os
import time
from pathlib import Path

import pytest
from conftest import SANDBOX_KEY
from sandbox_cases import DYNAMIC_HOSTILE, PAPER_ARCHIVE, PAPER_SKILLS, STATIC_HOSTILE, skill

from codesharp.sharp.acceptance import NotAccepted, certify, load_accepted_skill
from codesharp.sharp.artifact import artifact_hash, state_template
from codesharp.sharp.cost import CostBudget, EvaluationCost
from codesharp.sharp.static_check import normalise_source, source_hash
from codesharp_sandbox.runner import STAGES, SandboxLimits, _Child, isolation_shortfall

pytestmark = pytest.mark.slow

#: For the isolation tests: a budget no seed skill comes near (the cost checks have their own tests).
AMPLE_BUDGET = CostBudget(1024, 1000.0, EvaluationCost(1e6, 1e9, 1e6))


@pytest.mark.parametrize("name", sorted(PAPER_SKILLS)[:11])
def test_paper_skills_are_accepted_against_the_archive(sandbox, name):
    result = sandbox.check(PAPER_SKILLS[name], PAPER_ARCHIVE)
    assert result.ok, result.error
    assert result.stage == "accepted" and result.error == ""
    assert result.prerequisites == PAPER_ARCHIVE.get(result.skill_index, result.prerequisites)
    assert result.certificate == certify(
        result.content_hash, artifact_hash(result.artifact), SANDBOX_KEY, "strict", 1024
    )
    assert result.certificate.split(":")[1:3] == ["strict", "1024"]
    assert result.cost.rows == 1024 and result.cost.flops > 0


@pytest.mark.parametrize("case", DYNAMIC_HOSTILE, ids=[c[0] for c in DYNAMIC_HOSTILE])
def test_hostile_code_is_stopped_when_run(sandbox, case):
    _, code, stages = case
    started = time.perf_counter()
    result = sandbox.check(code)
    assert not result.ok and result.stage in stages, result
    assert result.error and result.certificate is None
    assert time.perf_counter() - started < sandbox.limits.timeout_s + sandbox.limits.startup_timeout_s


def test_a_huge_value_in_an_error_is_cut_and_the_real_reason_kept(sandbox):
    from codesharp_sandbox.checks import MAX_ERROR_CHARS

    result = sandbox.check(skill(index="(1000,) * 3000000"))  # its repr: 18 MB
    assert result.stage == "instantiate" and len(result.error) <= MAX_ERROR_CHARS
    assert result.error.startswith("parent_skill_index must be a non-negative int, got (1000, 1000,")
    assert result.error.endswith("more characters cut)")


def test_a_line_over_the_limit_is_named_not_lost():
    import queue
    import subprocess
    import sys

    from codesharp_sandbox.runner import MAX_MESSAGE_BYTES

    child = object.__new__(_Child)  # only its reading half, on a process that writes one line too many bytes
    child.process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import sys; sys.stdout.write('x' * {MAX_MESSAGE_BYTES * 2 + 5} + '\\n' + '{{\"ok\": true}}\\n')",
        ],
        stdout=subprocess.PIPE,
    )
    child.lines = queue.Queue()
    child._drain_stdout()
    child.process.wait(timeout=60)
    deadline = time.perf_counter() + 60
    assert child.next_message(deadline) == {"oversized": True} and child.next_message(deadline) == {"ok": True}
    assert child.next_message(deadline) is None


def test_static_rejections_never_start_a_process(sandbox):
    for _, code, stages in STATIC_HOSTILE[:10]:
        result = sandbox.check(code)
        assert result.stage in stages and "wait_ready_s" not in result.timings


def test_result_is_a_typed_verdict_that_round_trips_as_json(sandbox):
    from codesharp.sharp.check_result import CheckResult

    result = sandbox.check(skill())
    assert isinstance(result, CheckResult) and CheckResult.model_validate_json(result.model_dump_json()) == result
    assert {"ok", "stage", "error", "warnings", "traceback", "source", "content_hash", "timings", "isolation"} <= set(
        result.model_dump()
    )
    assert set(STAGES) >= {"parse", "static", "timeout", "resources"}


def test_archive_checks(sandbox):
    archive = {0: [], 1: [0], 2: [1]}
    unknown = sandbox.check(skill(prereq="return 7, 0.0, False"), archive)
    assert unknown.stage == "archive" and "[7]" in unknown.error
    itself = sandbox.check(skill(index=2, prereq="return 2, 0.0, False"), archive)
    assert itself.stage == "archive" and "itself" in itself.error
    cycle = sandbox.check(skill(index=0, prereq="return 2, 0.0, False"), archive)
    assert cycle.stage == "archive" and "cycle" in cycle.error
    assert sandbox.check(skill(index=3, prereq="return 2, 0.0, False"), archive).ok


def test_success_at_reset_is_a_warning(sandbox):
    result = sandbox.check(skill(success="cur.player_level == 0"))  # at reset always, on 64 % of transitions
    assert result.ok and result.success_at_reset == 1.0
    assert "already holds at reset" in result.warnings[0]
    alive = sandbox.check(skill(success="cur.player_health > 0"))  # holds everywhere: farming, refused
    assert not alive.ok and "of 22 sampled real transitions: it would pay on nearly every step" in alive.error


def test_failures_carry_a_traceback_of_the_skill_only(sandbox):
    result = sandbox.check(skill(init="self.x = 1 / 0"))
    assert "line 7, in __init__" in result.traceback and "ZeroDivisionError" in result.traceback
    assert "site-packages" not in result.traceback and "/" not in result.traceback.split("ZeroDivisionError")[0]


def _secret_run_dir() -> str:
    """A directory like a run's, with a run.json."""
    import tempfile

    path = tempfile.mkdtemp(prefix="codesharp-secret-")
    with open(os.path.join(path, "run.json"), "w") as file:
        file.write('{"key": "the-run-key"}')
    return path


def test_child_is_isolated(monkeypatch):
    from codesharp_sandbox import states

    monkeypatch.setenv("CODESHARP_ARCHIVE_TOKEN", "secret-token")
    monkeypatch.setenv("HTTPS_PROXY", "http://proxy.invalid:3128")
    secret = _secret_run_dir()
    child = _Child(states.ensure(), SandboxLimits(), [secret], AMPLE_BUDGET)
    try:
        assert child.wait_ready(180)
        pid = child.process.pid
        environ = open(f"/proc/{pid}/environ", "rb").read().decode()
        assert "secret-token" not in environ and "PROXY" not in environ.upper()
        for namespace in ("net", "mnt"):
            assert os.readlink(f"/proc/{pid}/ns/{namespace}") != os.readlink(f"/proc/self/ns/{namespace}")
        assert child.isolation["network"] in ("netns", "userns+netns") and child.isolation["hidden"] == [secret]
        assert os.listdir(f"/proc/{pid}/root{secret}") == [] and os.listdir(secret) == ["run.json"]
        assert child.isolation["capabilities"] == "0000000000000000"
        if os.geteuid() == 0:
            assert child.isolation["uid"] == 65534
        assert os.readlink(f"/proc/{pid}/cwd") == child.workdir
        assert isolation_shortfall(child.isolation, os.geteuid(), [secret]) is None
    finally:
        child.kill()
    assert not os.path.exists(child.workdir)


AS_UNPRIVILEGED = """
import json, os, sys
from codesharp.sharp.cost import CostBudget, EvaluationCost
from codesharp_sandbox.runner import SandboxLimits, _Child, isolation_shortfall
states, secret = sys.argv[1:]
child = _Child(states, SandboxLimits(), [secret], CostBudget(1024, 1000.0, EvaluationCost(1e6, 1e9, 1e6)))
try:
    ready = child.wait_ready(180)
    print(json.dumps({"ready": ready, "pid": child.process.pid, "isolation": child.isolation, "own": os.listdir(secret),
                      "shortfall": isolation_shortfall(child.isolation or {}, os.geteuid(), [secret]),
                      "stderr": list(child.stderr)}), flush=True)
    sys.stdin.readline()  # the test looks into the child's mount namespace meanwhile
finally:
    child.kill()
"""


@pytest.mark.skipif(os.geteuid() != 0 or not os.path.exists("/usr/bin/unshare"), reason="needs root and unshare")
def test_an_unprivileged_child_cannot_see_the_run_directory():
    """Run as an ordinary user (uid 1000 in a user namespace, no capabilities) that owns
    the run directory: the child's own user + mount namespace hides it, and the child
    keeps no capability to uncover it (root here looks into its mount namespace)."""
    import shutil
    import subprocess
    import sys

    from codesharp_sandbox import states

    secret = _secret_run_dir()
    os.chmod(secret, 0o700)
    runner = subprocess.Popen(
        [
            "unshare",
            "--user",
            "--map-user=1000",
            "--map-group=1000",
            sys.executable,
            "-c",
            AS_UNPRIVILEGED,
            states.ensure(),
            secret,
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    try:
        line = runner.stdout.readline()
        if not line:
            pytest.skip(f"this host allows no user namespace for the test itself: {runner.stderr.read()[-300:]}")
        seen = json.loads(line)
        looked = os.listdir(f"/proc/{seen['pid']}/root{secret}") if seen["ready"] else None
        runner.communicate("\n", timeout=60)
    finally:
        if runner.poll() is None:
            runner.kill()
        shutil.rmtree(secret, ignore_errors=True)
    assert seen["ready"], seen
    assert seen["isolation"]["network"] == "userns+netns" and seen["isolation"]["uid"] == 1000
    assert seen["own"] == ["run.json"] and looked == [] and seen["isolation"]["hidden"] == [secret]
    assert seen["isolation"]["capabilities"] == "0000000000000000" and seen["shortfall"] is None


REFUSED = """
import json, sys
from codesharp.sharp.acceptance import certificate_isolation
from codesharp.sharp.library import SEEDS
from codesharp_sandbox.runner import SandboxLimits, SandboxRunner, SandboxUnavailable
code, outcome = SEEDS[0].to_code(0, {}), {}
for allow in (False, True):
    with SandboxRunner(SandboxLimits(), key="refusal-test-key-0123456789", warm=False, allow_weak_isolation=allow) as r:
        try:
            result = r.check(code)
            outcome[str(allow)] = {"ok": result.ok, "weak": result.isolation.get("weak"),
                                   "certificate": certificate_isolation(result.certificate or "")}
        except SandboxUnavailable as error:
            outcome[str(allow)] = {"refused": str(error)}
print(json.dumps(outcome))
"""


@pytest.mark.skipif(not os.path.exists("/usr/bin/unshare"), reason="needs util-linux unshare")
def test_a_host_without_namespaces_is_refused_unless_weak_isolation_is_allowed():
    """A user namespace whose limits allow no new network or user namespace: the child
    cannot isolate itself, so the sandbox refuses to check; allowed explicitly, it checks
    and every certificate says ``weak``."""
    import subprocess
    import sys

    from codesharp_sandbox import states

    path = states.ensure()
    script = (
        "echo 0 > /proc/sys/user/max_net_namespaces && echo 0 > /proc/sys/user/max_user_namespaces && "
        f'exec "{sys.executable}" -c "$0"'
    )
    done = subprocess.run(
        [
            "unshare",
            "--user",
            "--map-root-user",
            "sh",
            "-c",
            script,
            REFUSED.replace("SandboxRunner(SandboxLimits()", f"SandboxRunner(SandboxLimits(), states_path={path!r}"),
        ],
        capture_output=True,
        text=True,
        timeout=400,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    if "unshare failed" in done.stderr or "Permission denied" in done.stderr:
        pytest.skip(f"this host allows no user namespace for the test itself: {done.stderr[-300:]}")
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    assert "network namespace of its own" in outcome["False"]["refused"]
    assert outcome["True"] == {
        "ok": True,
        "weak": "it could not enter a network namespace of its own",
        "certificate": "weak",
    }


def test_weak_isolation_is_refused_unless_allowed():
    ok = {"network": "userns+netns", "uid": 1000, "hidden": ["/run"], "capabilities": "0000000000000000"}
    assert isolation_shortfall(ok, 1000, ["/run"]) is None
    assert "network namespace" in isolation_shortfall({**ok, "network": "none"}, 1000, ["/run"])
    assert "uid 1000" in isolation_shortfall(ok, 0, ["/run"])
    assert "hide /secret" in isolation_shortfall(ok, 1000, ["/run", "/secret"])
    assert "capabilities 000001ffffffffff" in isolation_shortfall({**ok, "capabilities": "000001ffffffffff"}, 1000, [])


def test_timeout_kills_the_whole_process_group():
    from codesharp_sandbox.runner import SandboxRunner

    with SandboxRunner(SandboxLimits(timeout_s=3, cpu_s=60), warm=False) as runner:
        started = time.perf_counter()
        result = runner.check(skill(init="self.n = sum(range(10**12))"))
    assert result.stage == "timeout" and "did not finish within 3 s" in result.error
    assert result.timings["check_s"] < 6 and time.perf_counter() - started < 60


def test_learner_loader_runs_only_certified_artifacts(sandbox):
    code = PAPER_SKILLS["MineWood"]
    result = sandbox.check(code)
    template = state_template()
    artifact, certificate = result.artifact, result.certificate
    loaded = load_accepted_skill(code, artifact, certificate, SANDBOX_KEY, template, 1024)
    assert loaded.skill_index == 4 and loaded.prerequisites == (0,)
    with pytest.raises(NotAccepted, match="checked for batches of 1,024 transitions"):  # a program over more rows
        load_accepted_skill(code, artifact, certificate, SANDBOX_KEY, template, 1025)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code.replace("wood >= 1", "wood >= 2"), artifact, certificate, SANDBOX_KEY, template, 1024)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, artifact, certificate, "another-key-0123456789", template, 1024)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, artifact, "", SANDBOX_KEY, template, 1024)
    envelope = json.loads(artifact)
    tampered = json.dumps({**envelope, "prerequisites": [4]})  # a cycle, if it loaded
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, tampered, certificate, SANDBOX_KEY, template, 1024)
    other = sandbox.check(skill())
    with pytest.raises(NotAccepted):  # another skill's (valid) artifact under this code's certificate
        load_accepted_skill(code, other.artifact, certificate, SANDBOX_KEY, template, 1024)
    # A corrupt module under a certificate (a leaked key) still fails to load, cleanly.
    broken = json.dumps({**envelope, "module": envelope["module"][:200]})
    signature = certify(source_hash(normalise_source(code)), artifact_hash(broken), SANDBOX_KEY, "strict", 1024)
    with pytest.raises(NotAccepted, match="does not load"):
        load_accepted_skill(code, broken, signature, SANDBOX_KEY, template, 1024)


def test_state_batch_is_real_craftax_states():
    import jax
    from craftax.craftax_env import make_craftax_env_from_name

    from codesharp_sandbox import states

    assert states.ensure() == states.PACKAGED and states.made_for(states.PACKAGED) == states.craftax_version()
    prev, cur, resets = states.load(states.ensure())
    env = make_craftax_env_from_name("Craftax-Symbolic-v1", auto_reset=False)
    template = jax.eval_shape(lambda k: env.reset_env(k, env.default_params)[1], jax.random.PRNGKey(0))
    first = jax.tree.map(lambda leaf: leaf[0], cur)
    assert jax.tree.structure(first) == jax.tree.structure(template)
    assert all(
        a.shape == b.shape and a.dtype == b.dtype
        for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(template), strict=True)
    )
    same = jax.tree.map(lambda a, b: bool((a[:resets] == b[:resets]).all()), prev, cur)
    assert all(jax.tree.leaves(same))  # reset rows pair a state with itself
    assert int((prev.timestep[resets:] + 1 == cur.timestep[resets:]).sum()) == len(cur.timestep) - resets
    # Varied states: late in an episode, on the deeper levels, exhausted, and with everything in the inventory.
    assert int(cur.timestep.max()) >= 500 and {1, 2} <= set(cur.player_level.tolist())
    assert float(cur.player_health[resets:].min()) <= 1 and int(cur.player_food.min()) == 0
    assert int(cur.inventory.wood.max()) == 9 and int(cur.inventory.pickaxe.max()) == 4


def test_a_packaged_batch_for_another_craftax_is_not_used(tmp_path, monkeypatch):
    """The shipped batch serves only the Craftax it was made for; otherwise this machine's
    own batch (generated once) does."""
    import numpy as np

    from codesharp_sandbox import states

    stale = tmp_path / "packaged.npz"
    with np.load(states.PACKAGED) as data:
        np.savez_compressed(stale, **{**dict(data.items()), states.VERSION_KEY: np.asarray("0.0.1")})
    own = tmp_path / "own.npz"
    own.write_bytes(Path(states.PACKAGED).read_bytes())
    monkeypatch.setattr(states, "PACKAGED", str(stale))
    monkeypatch.setattr(states, "default_path", lambda: str(own))
    assert states.made_for(str(stale)) == "0.0.1" and states.ensure() == str(own)
    assert states.made_for(str(tmp_path / "missing.npz")) is None


@pytest.fixture
def patient_sandbox():
    """A runner whose wall-clock limit a loaded machine cannot reach before a test acts."""
    from conftest import SANDBOX_KEY

    from codesharp_sandbox.runner import SandboxLimits, SandboxRunner

    runner = SandboxRunner(SandboxLimits(timeout_s=120, cpu_s=60, memory_mb=2048), key=SANDBOX_KEY)
    yield runner
    runner.close()


def test_a_child_killed_mid_check_is_a_clean_rejection_and_the_next_check_runs(patient_sandbox):
    """Killed from outside while it checks (the OOM killer, an operator): the check is a
    recorded rejection naming what happened, never an exception, and the runner's next
    child checks the next skill."""
    import signal
    import threading

    import psutil

    sandbox = patient_sandbox
    assert sandbox.wait_standby()
    child = psutil.Process(sandbox.standby_pid)
    idle = sum(child.cpu_times()[:2])
    found = {}
    checking = threading.Thread(
        target=lambda: found.update(result=sandbox.check(skill(init="self.n = sum(range(10**9))")))
    )
    checking.start()
    deadline = time.monotonic() + 60
    while sum(child.cpu_times()[:2]) < idle + 0.2 and time.monotonic() < deadline:  # it is running the code
        time.sleep(0.02)
    os.killpg(child.pid, signal.SIGKILL)
    checking.join(120)
    result = found["result"]
    assert not result.ok and result.stage == "resources" and "killed" in result.error
    assert sandbox.check(skill()).ok


def test_a_success_that_holds_whatever_the_agent_does_is_refused_with_the_reason(sandbox):
    farming = {name: code for name, code, _ in DYNAMIC_HOSTILE if name.startswith("succeeds-")}
    assert len(farming) == 4
    for name, code in farming.items():
        result = sandbox.check(code)
        assert not result.ok and result.stage == "types", (name, result)
        assert (
            "the success condition holds on" in result.error
            and "whatever the agent does" in result.error
            or ("without the agent doing anything" in result.error)
        ), (name, result.error)
    time_passing = sandbox.check(farming["succeeds-as-time-passes"])
    assert "sampled real transitions" in time_passing.error  # not on unchanged states: timestep does not move there
    assert "prev == cur" in sandbox.check(farming["succeeds-when-nothing-changes"]).error
