"""The FM roles over the offline backend and over a fake OpenAI server (real HTTP)."""

import asyncio
import json
import random
import re

import pytest
from fm_answers import IMPLEMENTATION_RAW, JUDGE_REFUSAL, MUTATION, PROPOSAL_CLEAN
from sandbox_cases import PAPER_SKILLS

from codesharp.fm.client import ChatClient, RoleSettings
from codesharp.fm.context import ArchiveContext, ArchiveSkill, context_from_specs
from codesharp.fm.envdesc import environment_description
from codesharp.fm.fake_server import Step
from codesharp.fm.offline import OfflineBackend, level_of, proposal_text
from codesharp.fm.parsers import ParseError, check_success_kept, parse_implementation, parse_proposals
from codesharp.fm.roles import Implementation, OpenAIBackend, Roles, render, sample_categories
from codesharp.schemas.fm import HEURISTICS
from codesharp.sharp.check_result import CheckResult
from codesharp.sharp.library import SEEDS, library_by_name
from codesharp.sharp.skill import load_trusted_skill
from codesharp.sharp.static_check import StaticRejection, validate_source


async def static_check(code: str) -> CheckResult:
    """The sandbox's verdict without the process: static checks, then load in the facade
    and trace on nothing (the dynamic checks run in the sandbox tests)."""
    try:
        validated = validate_source(code)
    except StaticRejection as error:
        return CheckResult(ok=False, stage=error.stage, error=str(error))
    success = [line for line in validated.source.splitlines() if line.strip().startswith("success =")]
    if any(re.search(r"\band\b|\bor\b|\bnot\b", line) for line in success):
        return CheckResult(ok=False, stage="trace", error="TracerBoolConversionError: use & | ~ on traced values")
    program = load_trusted_skill(validated.source)
    return CheckResult(ok=True, stage="accepted", skill_index=program.parent_skill_index, source=validated.source)


def grow(seed: int, iterations: int = 100, target: int = 72, proposer: str = "library"):
    """Algorithm 1's discovery phase with the offline backend; learnability assumed."""
    roles = Roles(OfflineBackend(seed=seed, proposer=proposer), "(environment)")
    context = context_from_specs(SEEDS, {s.name: 0.9 for s in SEEDS})
    rng, repaired, outcomes = random.Random(seed), 0, {"accepted": 0, "judged_out": 0, "failed": 0}

    async def iteration(context: ArchiveContext, it: int) -> ArchiveContext:
        nonlocal repaired
        proposals = [o.proposal for o in await roles.propose(context, sample_categories(10, rng), it) if o.proposal]
        unique = list({p.name: p for p in proposals}.values())
        base = context.next_index()
        implemented = await asyncio.gather(
            *(roles.implement(p, base + k, context, it, f"it{it}/impl{k}") for k, p in enumerate(unique))
        )
        candidates = [(p, i) for p, i in zip(unique, implemented, strict=True) if i.code]
        verdict = await roles.judge(candidates, context, it)
        outcomes["judged_out"] += len(candidates) - len(verdict.selected)
        added = []
        for pick in verdict.selected:
            proposal, impl = candidates[pick]
            impl = await roles.repair(impl, static_check)
            repaired += impl.attempts - 1
            outcomes["accepted" if impl.accepted else "failed"] += 1
            if impl.accepted:
                added.append(
                    ArchiveSkill(
                        impl.index,
                        proposal.name,
                        proposal.category,
                        proposal.description,
                        proposal.success_condition,
                        tuple(proposal.conditions),
                        impl.code,
                        0.5,
                    )
                )
        return ArchiveContext(skills=context.skills + tuple(added))

    for it in range(1, iterations + 1):
        context = asyncio.run(iteration(context, it))
        if len(context.skills) >= target:
            break
    return context, repaired, outcomes


@pytest.mark.slow
def test_offline_backend_grows_an_archive_past_60_skills_into_the_sewers():
    from codesharp.sharp.compiler import compile_trusted

    context, repaired, outcomes = grow(seed=1)
    assert len(context.skills) > 60
    assert max(level_of(s.name) for s in context.skills) == 3
    assert repaired > 0 and outcomes["judged_out"] > 0
    program = compile_trusted([(s.index, s.name, s.code) for s in context.skills])
    assert program.num_skills == len(context.skills)


def test_offline_backend_is_deterministic():
    first, _, _ = grow(seed=3, iterations=6)
    second, _, _ = grow(seed=3, iterations=6)
    assert [s.name for s in first.skills] == [s.name for s in second.skills] and len(first.skills) > 3


def test_offline_proposals_follow_the_frontier_and_the_category():
    context = context_from_specs(SEEDS)
    outcomes = asyncio.run(
        Roles(OfflineBackend(), "").propose(context, ["Resource Gathering", "Navigation", "Crafting"], 1)
    )
    by_category = {o.category: o.proposal for o in outcomes}
    assert by_category["Resource Gathering"].name in ("MineWood", "MineSapling")
    assert by_category["Navigation"].category == "Navigation"
    assert all(c.prerequisite in context.names for p in by_category.values() for c in p.conditions)


@pytest.mark.parametrize("heuristic", HEURISTICS)
def test_offline_mutations_keep_the_success_condition(heuristic):
    names = [
        "FindTree",
        "FindLake",
        "FindCow",
        "MineWood",
        "PlaceCraftingTable",
        "EatFood",
        "DrinkWater",
        "CraftWoodPickaxe",
        "CraftWoodSword",
        "FindStone",
        "MineStone",
        "FindCoal",
        "MineCoal",
        "CraftTorch",
        "KillZombie",
    ]
    context = context_from_specs([library_by_name()[n] for n in names])
    parent = context.by_name()["CraftTorch" if heuristic != "Crossover" else "KillZombie"]
    roles = Roles(OfflineBackend(), "")
    (outcome,) = asyncio.run(roles.mutate(parent, [heuristic], context, [], 20))
    assert outcome.error is None, outcome.error
    mutation = outcome.mutation
    assert mutation.success_condition == parent.success_condition and mutation.index == parent.index
    assert [c.model_dump() for c in mutation.conditions] != [c.model_dump() for c in parent.conditions]
    impl = asyncio.run(roles.implement_mutation(mutation, parent, context, 20, "m", check=static_check))
    assert impl.accepted and impl.index == parent.index
    check_success_kept(impl.code, parent.success_condition)


def test_offline_judge_rejects_a_goal_that_holds_at_reset_and_says_why():
    context = context_from_specs([library_by_name()[n] for n in ("FindTree", "FindLake", "FindCow", "MineWood")])
    roles, spec = Roles(OfflineBackend(), ""), library_by_name()
    candidates = []
    for k, (name, at_reset) in enumerate((("DrinkWater", 1.0), ("PlaceCraftingTable", 0.0), ("KillCow", None))):
        proposal = parse_proposals(proposal_text(spec[name], ""), context.names).proposals[0]
        impl = Implementation(
            name,
            4 + k,
            code=spec[name].to_code(4 + k, {**context.indices(), name: 4 + k}),
            check=CheckResult(ok=True, stage="accepted", success_at_reset=at_reset),
        )
        candidates.append((proposal, impl))
    verdict = asyncio.run(roles.judge(candidates, context, 1))
    assert 0 not in verdict.selected and sorted(verdict.selected) == [1, 2]
    assert "holds in 100% of the sandbox's reset states" in verdict.rejected[0]
    prompt = render("judge.txt", environment="", template="", repertoire="", success_rates="", failed="", candidates="")
    assert "reset state" in prompt and "</rejections_start>" in prompt


def test_offline_planner_maps_milestones_to_archive_skills_in_order():
    from codesharp.evaluation.benchmarks import BENCHMARKS

    names = [
        "FindTree",
        "FindLake",
        "FindCow",
        "MineWood",
        "PlaceCraftingTable",
        "CraftWoodPickaxe",
        "FindStone",
        "MineStone",
        "CraftStonePickaxe",
    ]
    context = context_from_specs([library_by_name()[n] for n in names])
    plan = asyncio.run(
        Roles(OfflineBackend(), "").plan(BENCHMARKS["crafting"], context, 500, "plan", check=static_check)
    )
    assert plan.accepted and "class BenchmarkSolver" in plan.code
    program = load_trusted_skill(plan.code)
    # The iron milestones are uncovered: the solver approaches each through the deepest archived
    # skill on the way to it (a partial chain), never leaving the agent on an untrained goal.
    assert program.parent_skill_index == 500 and len(program.cond_fns) == 5
    indices = context.indices()
    assert [fn((None, None))[0] for fn in program.prereq_fns] == [
        indices["CraftWoodPickaxe"],
        *[indices["CraftStonePickaxe"]] * 4,
    ]
    assert "cur.inventory.pickaxe >= 1" in plan.code and "jnp.any(cur.inventory.armour >= 1)" in plan.code
    assert (
        "approached through: [('craft_iron_pickaxe', 'CraftStonePickaxe'), ('craft_iron_sword', 'CraftStonePickaxe'), "
        "('craft_iron_armour', 'CraftStonePickaxe')]" in plan.transcript[-1]["content"]
    )
    prompt = plan.request.messages[-1]["content"]
    assert "Craft the iron tools" in prompt and "5. craft_iron_armour" in prompt and "[8] CraftStonePickaxe" in prompt


def roles_over(fake, **options):
    client = ChatClient({"default": RoleSettings(fake.url, "m")}, backoff_s=0.01, max_backoff_s=0.02, **options)
    return client, Roles(OpenAIBackend(client), environment_description())


def test_roles_over_http_turn_bad_answers_into_recorded_failures(fake):
    fake.push(Step(content=PROPOSAL_CLEAN), Step(content="I have no idea."), Step("error", status=400))
    names = ["FindTree", "MineWood", "PlaceCraftingTable"]
    context = context_from_specs([library_by_name()[n] for n in names])

    async def go():
        client, roles = roles_over(fake, attempts=1)
        async with client:
            return await roles.propose(context, ["Crafting", "Crafting", "Crafting"], 1)

    outcomes = asyncio.run(go())
    assert sum(o.proposal is not None for o in outcomes) == 1
    errors = sorted(o.error for o in outcomes if o.error)
    assert errors[0].startswith("FM call failed") and errors[1].startswith("unusable proposal")
    prompt = fake.requests[0]["body"]["messages"][-1]["content"]
    assert "</proposal_start>" in prompt and "PlaceCraftingTable" in prompt and "CATEGORY\nCrafting" in prompt


def implement_over(fake) -> Implementation:
    """Implement the clean proposal as skill 4 through the fake server, with repairs."""
    context = context_from_specs([library_by_name()["FindTree"]])

    async def go():
        client, roles = roles_over(fake)
        async with client:
            return await roles.implement(first_proposal(), 4, context, 1, "impl", check=static_check)

    return asyncio.run(go())


def test_repair_loop_feeds_the_sandbox_error_back(fake):
    broken = IMPLEMENTATION_RAW.replace(
        "success = cur.inventory.wood >= 1", "success = cur.inventory.wood >= 1 and True"
    )
    fake.push(Step(content=broken), Step(content="still thinking, no code"), Step(content=IMPLEMENTATION_RAW))
    impl = implement_over(fake)
    assert impl.accepted and impl.attempts == 3
    second = fake.requests[1]["body"]["messages"]
    assert second[-2]["role"] == "assistant" and 'rejected at the "trace" stage' in second[-1]["content"]
    third = fake.requests[2]["body"]["messages"]
    assert '"parse" stage' in third[-1]["content"]


def test_the_repair_prompt_quotes_why_an_answer_was_unusable(fake):
    from pathlib import Path

    unusable = (Path(__file__).parent / "fm_corpus" / "implementor" / "bad-code-without-class.txt").read_text()
    with pytest.raises(ParseError) as refused:
        parse_implementation(unusable)
    fake.push(Step(content=unusable), Step(content=IMPLEMENTATION_RAW))
    impl = implement_over(fake)
    assert impl.accepted and impl.attempts == 2
    assert str(refused.value) in fake.requests[1]["body"]["messages"][-1]["content"]


def test_a_failed_plan_gets_the_repair_loop(fake):
    from codesharp.evaluation.benchmarks import BENCHMARKS

    context = context_from_specs(
        [library_by_name()[n] for n in ("FindTree", "MineWood", "PlaceCraftingTable", "CraftWoodPickaxe")]
    )
    good = asyncio.run(Roles(OfflineBackend(), "").plan(BENCHMARKS["crafting"], context, 500, "p")).transcript[-1][
        "content"
    ]
    hostile = good.replace("class BenchmarkSolver:", "import os\\nclass BenchmarkSolver:")
    fake.push(Step(content=hostile), Step(content="I cannot plan this."), Step(content=good))

    async def go():
        client, roles = roles_over(fake)
        async with client:
            return await roles.plan(BENCHMARKS["crafting"], context, 500, "eval/plan", check=static_check)

    plan = asyncio.run(go())
    assert plan.accepted and plan.attempts == 3 and "class BenchmarkSolver" in plan.code
    assert "import" in fake.requests[1]["body"]["messages"][-1]["content"]  # the sandbox's error went back
    assert "BenchmarkSolver" in fake.requests[0]["body"]["messages"][-1]["content"]


def test_repairs_are_bounded(fake):
    fake.default = Step(content="no class here")
    impl = implement_over(fake)
    assert not impl.accepted and impl.attempts == 4 and "unusable implementation" in impl.error


def test_judge_refusal_and_mutation_that_changes_success(fake):
    fake.push(Step(content=JUDGE_REFUSAL))
    context = context_from_specs(
        [
            library_by_name()[n]
            for n in ("FindTree", "FindStone", "MineWood", "PlaceCraftingTable", "CraftWoodPickaxe", "MineStone")
        ]
    )
    parent = context.by_name()["MineStone"]
    fake.push(
        Step(content=MUTATION.replace("cur.inventory.stone  >  prev.inventory.stone", "cur.inventory.stone >= 3"))
    )

    async def go():
        client, roles = roles_over(fake)
        async with client:
            code = parse_implementation(IMPLEMENTATION_RAW).code
            verdict = await roles.judge([(first_proposal(), Implementation("MineWood", 4, code=code))], context, 2)
            mutations = await roles.mutate(parent, ["Simplicity"], context, [], 2)
            return verdict, mutations

    verdict, (mutation,) = asyncio.run(go())
    assert verdict.selected == [] and verdict.error is None
    assert mutation.mutation is None and "changes the success condition" in mutation.error


def first_proposal():
    return parse_proposals(PROPOSAL_CLEAN).proposals[0]


def test_environment_description_hides_rewards_and_achievements(tmp_path):
    text = environment_description()
    assert not re.search(r"achiev|reward", text, re.I)
    assert "def craftax_step" in text or "craftax_step" in text
    assert "Gnomish Mines" in text and "monsters_killed" in text
    tutorial = tmp_path / "tutorial.md"
    tutorial.write_text("MY OWN TUTORIAL")
    assert environment_description(str(tutorial)).endswith("MY OWN TUTORIAL")


def test_every_prompt_renders_with_its_markers():
    context = context_from_specs(SEEDS)
    template = render("skill_template.txt", index=7)
    assert validate_source(template).class_name == "Skill"
    assert load_trusted_skill(template).parent_skill_index == 7
    cases = {
        "proposer.txt": (
            {
                "environment": "E",
                "category": "Crafting",
                "repertoire": context.repertoire(),
                "success_rates": "{}",
                "failed": "-",
                "unimplementable": "-",
            },
            "</proposal_start>",
        ),
        "implementor.txt": (
            {"environment": "E", "template": template, "repertoire": "", "proposal": "{}", "index": 7, "name": "X"},
            "</start_proposal>",
        ),
        "judge.txt": (
            {
                "environment": "E",
                "template": template,
                "repertoire": "",
                "success_rates": "",
                "failed": "",
                "candidates": "",
            },
            "</decision_start>",
        ),
        "mutator.txt": (
            {
                "environment": "E",
                "repertoire": "",
                "parent": "",
                "parent_code": "",
                "failed": "",
                "heuristic_name": "Simplicity",
                "heuristic": "h",
                "mutation_index": 2,
                "parent_name": "P",
                "parent_index": 3,
            },
            "</mutation_start>",
        ),
        "planner.txt": (
            {
                "environment": "E",
                "template": template,
                "benchmark": "1. x",
                "index": 500,
                "repertoire": "",
                "success_rates": "",
            },
            "BenchmarkSolver",
        ),
    }
    for name, (values, marker) in cases.items():
        assert marker in render(name, **values)
    assert "FindTree" in context.repertoire() and "C1" not in context.repertoire().split("FindLake")[0]
    assert json.loads(context.success_rates()) == {"FindTree": None, "FindLake": None, "FindCow": None}


def test_paper_skill_passes_the_static_check_used_here():
    assert asyncio.run(static_check(PAPER_SKILLS["MineWood"])).ok
    with pytest.raises(ParseError):
        check_success_kept(PAPER_SKILLS["MineWood"], "cur.inventory.wood >= 2")


def test_offline_judge_prefers_a_skill_that_opens_the_way_to_others():
    """MineWood leads to most of the tech tree, FindSand to little: at a tie on everything
    else (same prerequisite rates, iteration 1) the judge keeps the one that opens the way."""
    from codesharp.fm.composer import composed_frontier
    from codesharp.fm.offline import opens

    context = context_from_specs(SEEDS, {s.name: 0.25 for s in SEEDS})
    spec = {**library_by_name(), **{s.name: s for s in composed_frontier(context.summary())}}
    assert opens(spec["MineWood"].success_condition) > opens(spec["FindSand"].success_condition)
    candidates = []
    for k, name in enumerate(("FindSand", "FindLava", "MineWood")):
        proposal = parse_proposals(proposal_text(spec[name], ""), context.names).proposals[0]
        index = context.next_index() + k
        impl = Implementation(
            name,
            index,
            code=spec[name].to_code(index, {**context.indices(), name: index}),
            check=CheckResult(ok=True, stage="accepted", success_at_reset=0.0),
        )
        candidates.append((proposal, impl))
    verdict = asyncio.run(Roles(OfflineBackend(), "").judge(candidates, context, 1))
    assert 2 in verdict.selected, verdict.reasoning


def test_offline_proposer_offers_the_key_skills_of_a_level_first():
    """At the seeds, a Resource Gathering proposal is most often MineWood (most of the tech
    tree builds on it), in both modes, whatever the backend's seed."""
    from collections import Counter

    context = context_from_specs(SEEDS)
    for mode in ("generative", "library"):
        names = Counter()
        for seed in range(12):
            roles = Roles(OfflineBackend(seed=seed, proposer=mode), "")
            (outcome,) = asyncio.run(roles.propose(context, ["Resource Gathering"], 1))
            names[outcome.proposal.name] += 1
        assert names.most_common(1)[0][0] == "MineWood", (mode, names)
