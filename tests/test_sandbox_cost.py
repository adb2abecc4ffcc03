"""The sandbox judges a skill's cost at the learner's batch (XLA's own analyses), and
programs refuse an artifact certified for a smaller batch."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import pytest
from sandbox_cases import DISTANCE_FIELD, SCALE_HOSTILE, elementwise_passes

from codesharp.config import DEFAULT_ROWS, load_config
from codesharp.sharp.acceptance import NotAccepted, certificate_rows, certify, is_certified
from codesharp.sharp.artifact import artifact_hash
from codesharp.sharp.cost import CostBudget, EvaluationCost
from codesharp.sharp.static_check import normalise_source, source_hash

KEY = "cost-test-key-0123456789"
REFERENCE = EvaluationCost(flops=1e6, bytes_accessed=2e8, memory_bytes=1e5)


def test_a_cost_over_the_budget_names_each_bound_and_how_far():
    budget = CostBudget(1024, 1000.0, REFERENCE)
    assert budget.excess(EvaluationCost(9e8, 2e11, 1e8)) is None  # at or under every bound
    message = budget.excess(EvaluationCost(2e11, 1e9, 3.2e9))
    assert "batch of 1,024 transitions" in message and "1000 times the paper library's heaviest skill" in message
    assert "FLOPs 2e+11, 200 times the bound of 1e+09" in message
    assert "memory 3.2e+09 B, 32 times the bound of 1e+08 B" in message and "bytes accessed" not in message
    with pytest.raises(ValueError, match="factor >= 1"):
        CostBudget(1024, 0.5, REFERENCE)
    assert CostBudget.from_dict(budget.as_dict()) == budget


def test_transcendentals_program_size_and_time_have_bounds_of_their_own():
    reference = EvaluationCost(1e6, 2e8, 1e5, transcendentals=0.0, instructions=200.0, seconds=0.002)
    budget = CostBudget(1024, 1000.0, reference)
    # the library needs no transcendentals: the allowance is per transition, times the factor
    assert budget.limit("transcendentals") == 1000 * 8 * 1024
    assert budget.limit("instructions") == 50 * 200 and budget.limit("seconds") == pytest.approx(2.0)
    assert CostBudget(1024, 1000.0, replace(reference, seconds=1e-5)).limit("seconds") == 1.0  # the floor
    assert budget.excess(EvaluationCost(1e6, 2e8, 1e5, 8e6, 9_000, 0.09)) is None
    cheap_by_flops = budget.excess(EvaluationCost(1e6, 2e8, 1e5, transcendentals=7e8))
    assert "transcendental operations 7e+08, 85.4 times the bound of 8.19e+06" in cheap_by_flops
    assert "FLOPs" not in cheap_by_flops and "sqrt, exp or powers" in cheap_by_flops
    large = budget.excess(replace(reference, instructions=2e4))
    assert "compiled program size 2e+04 HLO instructions, 2 times" in large
    assert "time 5 s, 2.5 times the bound of 2 s" in budget.excess(replace(reference, seconds=5.0))
    untimed = CostBudget(1024, 1000.0, EvaluationCost(1e6, 2e8, 1e5))  # an old reference: no size, no time
    assert untimed.excess(EvaluationCost(1e6, 2e8, 1e5, instructions=1e9, seconds=1e3)) is None


def test_a_certificate_names_its_rows_and_old_or_edited_ones_fail():
    code = "class Skill:\n    pass\n"
    content, artifact = source_hash(normalise_source(code)), '{"format": "x"}'
    certificate = certify(content, artifact_hash(artifact), KEY, "strict", 1040)
    assert certificate_rows(certificate) == 1040 and is_certified(code, artifact, certificate, KEY)
    keyid, isolation, _, mac = certificate.split(":")
    assert not is_certified(code, artifact, f"{keyid}:{isolation}:4096:{mac}", KEY)  # rows raised by hand
    assert not is_certified(code, artifact, f"{keyid}:{isolation}:{mac}", KEY)  # the format without rows
    assert certificate_rows(f"{keyid}:{isolation}:{mac}") is None


def test_the_run_certifies_for_its_largest_program():
    paper, demo = load_config("paper"), load_config("demo")
    assert paper.env.step_rows == 512 + 16 and paper.largest_rows() == 528
    assert paper.certified_rows() == demo.certified_rows() == DEFAULT_ROWS  # at least the default
    big = replace(paper, env=replace(paper.env, num_envs=4096))
    assert big.certified_rows() == 4096 + 16 and paper.certified_rows(episodes=2048) == 2048


def test_programs_refuse_a_skill_certified_for_fewer_rows():
    from learner_setup import KEY as LEARNER_KEY
    from learner_setup import certified

    from codesharp.sharp.certified import compile_certified, vet_archive

    tree, wood = certified("FindTree", "MineWood")
    small = replace(
        tree, certificate=certify(source_hash(tree.code), artifact_hash(tree.artifact), LEARNER_KEY, "strict", 64)
    )
    kept, quarantined = vet_archive([small, wood], LEARNER_KEY, 64)
    assert kept == (small, wood) and quarantined == []
    kept, quarantined = vet_archive([small, wood], LEARNER_KEY, 72)
    assert kept == () and [q.skill.name for q in quarantined] == ["FindTree", "MineWood"]
    assert "checked for batches of 64 transitions" in quarantined[0].reason and "--rows 72" in quarantined[0].reason
    with pytest.raises(NotAccepted, match="evaluates skills on 72 at once"):
        compile_certified([small], LEARNER_KEY, 72)


CHECK_MANY = """
import json, sys
from codesharp_sandbox import budget, states
from codesharp_sandbox.checks import run_checks
codes, rows, factor = json.loads(sys.stdin.read())
batch, rule = states.load(states.ensure()), budget.budget(rows, factor)
results = [run_checks(code, None, batch, rule) for code in codes]
print(json.dumps({"reference": rule.reference.as_dict(), "results": results}))
"""


def check_many(codes: list[str], rows: int = DEFAULT_ROWS, factor: float = 1000.0) -> tuple[dict, list[dict]]:
    """(the budget's reference, the results of run_checks, the check processes' own function,
    on ``codes`` with the real state batch and budget): in a process of their own, as the
    sandbox runs them, so that no compiled skill program stays in this test process."""
    done = subprocess.run(
        [sys.executable, "-c", CHECK_MANY],
        input=json.dumps([codes, rows, factor]),
        text=True,
        capture_output=True,
        timeout=900,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert done.returncode == 0, done.stderr[-3000:]
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    return answer["reference"], answer["results"]


#: What stops each scale-hostile shape where it is not the FLOPs, bytes or memory.
HOSTILE_REASONS = {
    "sqrt-chain-over-the-map": "transcendental operations",
    "power-chain-over-the-map": "transcendental operations",
    "unrolled-python-loop": "the skill traces to more than 2,000 operations",
}


@pytest.mark.slow
def test_every_library_skill_and_a_heavier_honest_one_pass_and_scale_hostile_shapes_do_not():
    from codesharp.sharp.library import library_sources

    library = [(spec.name, code) for _, spec, code in library_sources()]
    reference, results = check_many([code for _, code in library] + [DISTANCE_FIELD] + [c for _, c, _ in SCALE_HOSTILE])
    for (name, _), result in zip(library, results, strict=False):
        assert result["ok"], (name, result["error"])
    heavier, hostile = results[len(library)], results[len(library) + 1 :]
    assert heavier["ok"], heavier["error"]
    assert heavier["cost"]["memory_bytes"] > 100 * reference["memory_bytes"]  # far above the library, within k
    for (name, _, _), result in zip(SCALE_HOSTILE, hostile, strict=True):
        assert not result["ok"] and result["stage"] == "resources", (name, result)
        assert HOSTILE_REASONS.get(name, "times the bound of") in result["error"], (name, result["error"])
        assert "cost" not in result and "artifact" not in result
    timings = sorted(r["timings"]["cost_s"] for r in results[: len(library)])
    print(
        f"cost check: {len(timings)} library skills, median {timings[len(timings) // 2]:.3f} s, "
        f"max {timings[-1]:.3f} s; distance field {heavier['cost']}"
    )


SLOW_BUT_LIGHT = elementwise_passes(60)  # within XLA's bounds at factor 1e6, seconds per evaluation


@pytest.mark.slow
def test_time_stops_what_the_cost_model_lets_through():
    """With XLA's bounds far looser (factor 1e6), a skill seconds slow per evaluation still
    fails: the time backstop does not trust the cost model."""
    reference, (result,) = check_many([SLOW_BUT_LIGHT], factor=1e6)
    assert not result["ok"] and result["stage"] == "resources", result
    assert "time " in result["error"] and "HLO" not in result["error"] and "FLOPs" not in result["error"]
    assert reference["seconds"] > 0 and reference["transcendentals"] == 0 and reference["instructions"] > 0
