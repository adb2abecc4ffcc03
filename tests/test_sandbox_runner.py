"""Dynamic sandbox checks in real isolated child processes on real Craftax states."""

import json
import os
import time

import pytest

from codesharp.sharp.acceptance import NotAccepted, certify, load_accepted_skill
from codesharp.sharp.artifact import artifact_hash, state_template
from codesharp.sharp.static_check import normalise_source, source_hash
from codesharp_sandbox.runner import STAGES, SandboxLimits, _Child, isolation_shortfall
from conftest import SANDBOX_KEY
from sandbox_cases import DYNAMIC_HOSTILE, PAPER_ARCHIVE, PAPER_SKILLS, STATIC_HOSTILE, skill

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", sorted(PAPER_SKILLS)[:11])
def test_paper_skills_are_accepted_against_the_archive(sandbox, name):
    result = sandbox.check(PAPER_SKILLS[name], PAPER_ARCHIVE)
    assert result["ok"], result["error"]
    assert result["stage"] == "accepted" and result["error"] == ""
    assert result["prerequisites"] == PAPER_ARCHIVE.get(result["skill_index"], result["prerequisites"])
    assert result["certificate"] == certify(result["content_hash"], artifact_hash(result["artifact"]), SANDBOX_KEY)


@pytest.mark.parametrize("case", DYNAMIC_HOSTILE, ids=[c[0] for c in DYNAMIC_HOSTILE])
def test_hostile_code_is_stopped_when_run(sandbox, case):
    _, code, stages = case
    started = time.perf_counter()
    result = sandbox.check(code)
    assert not result["ok"] and result["stage"] in stages, result
    assert result["error"] and "certificate" not in result
    assert time.perf_counter() - started < sandbox.limits.timeout_s + sandbox.limits.startup_timeout_s


def test_static_rejections_never_start_a_process(sandbox):
    for _, code, stages in STATIC_HOSTILE[:10]:
        result = sandbox.check(code)
        assert result["stage"] in stages and "wait_ready_s" not in result["timings"]


def test_result_is_plain_json_with_every_field(sandbox):
    import json

    result = sandbox.check(skill())
    assert json.loads(json.dumps(result)) == result
    assert {"ok", "stage", "error", "warnings", "traceback", "source", "content_hash", "timings", "isolation"} <= set(result)
    assert set(STAGES) >= {"parse", "static", "timeout", "resources"}


def test_archive_checks(sandbox):
    archive = {0: [], 1: [0], 2: [1]}
    unknown = sandbox.check(skill(prereq="return 7, 0.0, False"), archive)
    assert unknown["stage"] == "archive" and "[7]" in unknown["error"]
    itself = sandbox.check(skill(index=2, prereq="return 2, 0.0, False"), archive)
    assert itself["stage"] == "archive" and "itself" in itself["error"]
    cycle = sandbox.check(skill(index=0, prereq="return 2, 0.0, False"), archive)
    assert cycle["stage"] == "archive" and "cycle" in cycle["error"]
    assert sandbox.check(skill(index=3, prereq="return 2, 0.0, False"), archive)["ok"]


def test_success_at_reset_is_a_warning(sandbox):
    result = sandbox.check(skill(success="cur.player_health > 0"))
    assert result["ok"] and result["success_at_reset"] == 1.0
    assert "already holds at reset" in result["warnings"][0]


def test_failures_carry_a_traceback_of_the_skill_only(sandbox):
    result = sandbox.check(skill(init="self.x = 1 / 0"))
    assert "line 7, in __init__" in result["traceback"] and "ZeroDivisionError" in result["traceback"]
    assert "site-packages" not in result["traceback"] and "/" not in result["traceback"].split("ZeroDivisionError")[0]


def test_child_is_isolated(monkeypatch):
    from codesharp_sandbox import states

    monkeypatch.setenv("CODESHARP_ARCHIVE_TOKEN", "secret-token")
    monkeypatch.setenv("HTTPS_PROXY", "http://proxy.invalid:3128")
    child = _Child(states.ensure(), SandboxLimits())
    try:
        assert child.wait_ready(180)
        environ = open(f"/proc/{child.process.pid}/environ", "rb").read().decode()
        assert "secret-token" not in environ and "PROXY" not in environ.upper()
        assert os.readlink(f"/proc/{child.process.pid}/ns/net") != os.readlink("/proc/self/ns/net")
        assert child.isolation["network"] in ("netns", "userns+netns")
        if os.geteuid() == 0:
            assert child.isolation["uid"] == 65534
        assert os.readlink(f"/proc/{child.process.pid}/cwd") == child.workdir
        assert isolation_shortfall(child.isolation, os.geteuid()) is None
    finally:
        child.kill()
    assert not os.path.exists(child.workdir)


def test_weak_isolation_is_refused_unless_allowed():
    assert "network namespace" in isolation_shortfall({"network": "none", "uid": 65534}, 0)
    assert "uid 0" in isolation_shortfall({"network": "netns", "uid": 0}, 0)
    assert isolation_shortfall({"network": "userns+netns", "uid": 1000}, 1000) is None


def test_timeout_kills_the_whole_process_group():
    from codesharp_sandbox.runner import SandboxRunner

    with SandboxRunner(SandboxLimits(timeout_s=3, cpu_s=60), warm=False) as runner:
        started = time.perf_counter()
        result = runner.check(skill(init="self.n = sum(range(10**12))"))
    assert result["stage"] == "timeout" and "did not finish within 3 s" in result["error"]
    assert result["timings"]["check_s"] < 6 and time.perf_counter() - started < 60


def test_learner_loader_runs_only_certified_artifacts(sandbox):
    code = PAPER_SKILLS["MineWood"]
    result = sandbox.check(code)
    template = state_template()
    artifact, certificate = result["artifact"], result["certificate"]
    loaded = load_accepted_skill(code, artifact, certificate, SANDBOX_KEY, template)
    assert loaded.skill_index == 4 and loaded.prerequisites == (0,)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code.replace("wood >= 1", "wood >= 2"), artifact, certificate, SANDBOX_KEY, template)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, artifact, certificate, "another-key-0123456789", template)
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, artifact, "", SANDBOX_KEY, template)
    envelope = json.loads(artifact)
    tampered = json.dumps({**envelope, "prerequisites": [4]})  # a cycle, if it loaded
    with pytest.raises(NotAccepted):
        load_accepted_skill(code, tampered, certificate, SANDBOX_KEY, template)
    other = sandbox.check(skill())
    with pytest.raises(NotAccepted):  # another skill's (valid) artifact under this code's certificate
        load_accepted_skill(code, other["artifact"], certificate, SANDBOX_KEY, template)
    # A corrupt module under a certificate (a leaked key) still fails to load, cleanly.
    broken = json.dumps({**envelope, "module": envelope["module"][:200]})
    signature = certify(source_hash(normalise_source(code)), artifact_hash(broken), SANDBOX_KEY)
    with pytest.raises(NotAccepted, match="does not load"):
        load_accepted_skill(code, broken, signature, SANDBOX_KEY, template)


def test_state_batch_is_real_craftax_states():
    import jax
    from craftax.craftax_env import make_craftax_env_from_name

    from codesharp_sandbox import states

    prev, cur, resets = states.load(states.ensure())
    env = make_craftax_env_from_name("Craftax-Symbolic-v1", auto_reset=False)
    template = jax.eval_shape(lambda k: env.reset_env(k, env.default_params)[1], jax.random.PRNGKey(0))
    first = jax.tree.map(lambda leaf: leaf[0], cur)
    assert jax.tree.structure(first) == jax.tree.structure(template)
    assert all(a.shape == b.shape and a.dtype == b.dtype for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(template)))
    same = jax.tree.map(lambda a, b: bool((a[:resets] == b[:resets]).all()), prev, cur)
    assert all(jax.tree.leaves(same))  # reset rows pair a state with itself
    assert int((prev.timestep[resets:] + 1 == cur.timestep[resets:]).sum()) == len(cur.timestep) - resets
    # Varied states: late in an episode, on the deeper levels, exhausted, and with everything in the inventory.
    assert int(cur.timestep.max()) >= 500 and {1, 2} <= set(cur.player_level.tolist())
    assert float(cur.player_health[resets:].min()) <= 1 and int(cur.player_food.min()) == 0
    assert int(cur.inventory.wood.max()) == 9 and int(cur.inventory.pickaxe.max()) == 4
