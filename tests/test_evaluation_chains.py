"""Partial chains: a milestone no archive skill covers is approached through the deepest
archived skill on the library's way to it, never left to a goal the agent did not train on;
the evaluation record says what each milestone's condition targeted."""

import asyncio

import pytest

from codesharp.evaluation.benchmarks import BENCHMARKS, Milestone
from codesharp.evaluation.chains import chain_targets, on_the_way, stand_in
from codesharp.fm.context import context_from_specs
from codesharp.fm.offline import OfflineBackend
from codesharp.fm.roles import Roles
from codesharp.sharp.library import NEAR_TABLE, SEEDS, library_by_name
from codesharp.sharp.skill import ConditionSpec, SkillSpec
from codesharp_orchestrator.benchmark_evaluation import evaluation_record, plan_solver, solver_targets

LIBRARY = library_by_name()
WOOD_PICKAXE, STONE_PICKAXE = BENCHMARKS["crafting"].milestones[:2]


def archive(*names: str) -> list[dict]:
    return context_from_specs([*SEEDS, *(LIBRARY[n] for n in names)]).summary()


def test_the_way_to_a_milestone_is_the_library_skills_it_needs_deepest_first():
    way = [s.name for s in on_the_way(WOOD_PICKAXE)]
    assert way[0] == "PlaceCraftingTable" and set(way) == {"PlaceCraftingTable", "MineWood", "FindTree"}
    assert way.index("MineWood") < way.index("FindTree")


@pytest.mark.parametrize(
    ("archived", "expected"),
    [(("MineWood", "PlaceCraftingTable"), "PlaceCraftingTable"), (("MineWood",), "MineWood"), ((), "FindTree")],
)
def test_an_uncovered_milestone_stands_in_the_deepest_archived_skill_on_its_way(archived, expected):
    skills = archive(*archived)
    assert stand_in(WOOD_PICKAXE, skills) == expected
    (covered, target), *_ = chain_targets(BENCHMARKS["crafting"].milestones, skills)
    assert covered.skill is None and target == expected


def test_every_milestone_of_every_benchmark_targets_an_archived_skill():
    for archived in ((), ("MineWood",), ("MineWood", "PlaceCraftingTable", "CraftWoodPickaxe")):
        skills = archive(*archived)
        names = {s["name"] for s in skills}
        for benchmark in BENCHMARKS.values():
            targets = chain_targets(benchmark.milestones, skills)
            assert all(target in names for _, target in targets), (benchmark.name, archived)
            assert all(c.skill in (None, target) for c, target in targets)  # a covered milestone keeps its skill


@pytest.mark.slow
def test_the_planner_writes_the_partial_chain_and_the_record_names_each_target(sandbox):
    """On an archive that lacks the pickaxe skills: the offline planner's solver passes the
    real sandbox, hands every crafting milestone to the table it can place, and the
    evaluation record names that target beside the (empty) coverage."""
    import numpy as np

    from codesharp.evaluation.scoring import score_episodes
    from codesharp_orchestrator.actors import prerequisite_graph

    context = context_from_specs([*SEEDS, LIBRARY["MineWood"], LIBRARY["PlaceCraftingTable"]])
    crafting, graph = BENCHMARKS["crafting"], prerequisite_graph(context)

    async def check(code: str):
        return await asyncio.to_thread(sandbox.check, code, graph)

    planned = asyncio.run(plan_solver(Roles(OfflineBackend(), ""), crafting, context, 500, check, "plan"))
    assert planned.ok, planned.error
    assert planned.targets == ["PlaceCraftingTable"] * 5
    assert planned.planner["prerequisites"] == [context.indices()["PlaceCraftingTable"]] * 5
    empty = score_episodes(crafting.name, crafting.milestone_names, np.full((2, 5), -1), 10)
    record = evaluation_record(
        planned, empty, checkpoint_step=1, env_step=1, seed=0, health_floor=1.0, skills=len(context.skills)
    )
    assert [(c.milestone, c.skill, c.target) for c in record.coverage] == [
        (m.name, None, "PlaceCraftingTable") for m in crafting.milestones
    ]


def test_solver_targets_read_the_condition_that_tests_each_milestone():
    solver = SkillSpec(
        "WoodThenTable",
        "Crafting",
        "A wood first, then a table.",
        "cur.inventory.pickaxe >= 1",
        (ConditionSpec("cur.inventory.wood >= 1", "MineWood"), ConditionSpec(NEAR_TABLE, "PlaceCraftingTable")),
    )
    code = solver.to_code(9, {"MineWood": 3, "PlaceCraftingTable": 4})
    milestones = [
        Milestone("wood", "", "x", "cur.inventory.wood >= 1"),
        WOOD_PICKAXE,
    ]
    assert solver_targets(code, [3, 4], {3: "MineWood", 4: "PlaceCraftingTable"}, milestones) == ["MineWood", None]
