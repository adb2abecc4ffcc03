"""Skill programs, the declarative form, pseudo-code and the archive compiler."""

import jax
import jax.numpy as jnp
import pytest
from sharp_states import reset_state

from codesharp.sharp.artifact import ArtifactError, export_trusted, load_artifact, state_template
from codesharp.sharp.compiler import ArchiveCompileError, LoadedSkill, compile_archive, compile_trusted
from codesharp.sharp.library import LIBRARY, library_sources, ordered_for_archive
from codesharp.sharp.skill import SkillLoadError, load_trusted_skill, render_template
from codesharp.sharp.synthetic import synthetic_archive

TEMPLATE_SKILL = """class Skill:
    def __init__(self):
        self.parent_skill_index = {index}
        self.assigned_reward = 1.0
        self.cond_fns = ({conds})
        self.prereq_fns = ({prereqs})

    def _finalize(self, prev, cur):
        success = {success}
        reward = jnp.where(success, self.assigned_reward, 0.0)
        return self.parent_skill_index, reward, success
"""


def skill(index, name, prereqs=(), success="cur.inventory.wood >= 1", cond="cur.inventory.stone >= 1"):
    conds = "".join(f"lambda states: (lambda prev, cur: {cond})(*states)," for _ in prereqs)
    pre = "".join(f"lambda states: ({p}, 0.0, False)," for p in prereqs)
    code = TEMPLATE_SKILL.format(index=index, conds=conds, prereqs=pre, success=success)
    return LoadedSkill(index, name, load_artifact(export_trusted(code, state_template()), state_template()))


def test_every_library_skill_exports_compiles_and_evaluates():
    sources = library_sources()
    assert len(sources) == len(LIBRARY) >= 55
    program = compile_trusted([(i, spec.name, code) for i, spec, code in sources])
    state = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], reset_state(0))
    ev = jax.tree.map(lambda leaf: leaf[0], jax.jit(program.evaluate)(state, state))
    assert ev.conds.shape == (program.num_skills, program.max_conditions) and ev.success.dtype == jnp.bool_
    find_tree = program.names.index("FindTree")
    assert bool(ev.success[program.names.index("DrinkWater")])  # thirst starts full
    assert float(ev.reward[find_tree]) == (1.0 if bool(ev.success[find_tree]) else 0.0)
    assert not bool(ev.invalid.any())
    assert program.tables().depth >= 8


def test_paper_skill_template_and_pseudocode_render():
    by_name = {s.name: s for s in LIBRARY}
    pickaxe = by_name["CraftStonePickaxe"]
    code = render_template(pickaxe, 11, [4, 10, 6])
    assert "self.parent_skill_index = 11" in code and "return 10, 0.0, False  # MineStone" in code
    assert "success = cur.inventory.pickaxe >= 2" in code
    pseudo = pickaxe.pseudocode()
    assert pseudo.splitlines()[0] == "CraftStonePickaxe"
    assert "C2: not (cur.inventory.stone >= 1)? -> MineStone" in pseudo
    program = load_trusted_skill(code)
    assert len(program.cond_fns) == len(program.prereq_fns) == 3 and program.parent_skill_index == 11


def test_loader_rejects_code_without_one_usable_class():
    with pytest.raises(SkillLoadError, match="exactly one class"):
        load_trusted_skill("x = 1\n")
    with pytest.raises(SkillLoadError, match="syntax error"):
        load_trusted_skill("class Skill(:\n")
    with pytest.raises(SkillLoadError, match="_finalize"):
        load_trusted_skill(
            "class Skill:\n    def __init__(self):\n        self.parent_skill_index = 1\n        "
            "self.assigned_reward = 1.0\n        self.cond_fns = ()\n        self.prereq_fns = ()\n"
        )


def test_stable_indices_map_to_dense_positions():
    skills = [skill(40, "A"), skill(7, "B", (40,)), skill(1000, "C", (7, 40))]
    program = compile_archive(skills)
    assert program.indices == (40, 7, 1000) and program.position(1000) == 2
    tables = program.tables()
    assert program.max_conditions == 4  # condition columns: a power of two, at least 4; padding names the slot itself
    assert tables.prereq.tolist() == [[0, 0, 0, 0], [0, 1, 1, 1], [1, 0, 2, 2]]
    assert tables.has_cond.tolist() == [[False] * 4, [True, False, False, False], [True, True, False, False]]
    assert tables.depth == 2 and tables.enabled.tolist() == [True] * 3


def test_a_selection_of_slots_decides_which_version_prerequisites_reach():
    from codesharp.sharp.compiler import slot_capacity

    # B has two versions (slots 1 and 3); C names B; slot 2 is a candidate; 16 slots wide.
    skills = [skill(40, "A"), skill(7, "B", (40,)), skill(1000, "C", (7, 40)), skill(7, "B")]
    program = compile_archive(skills, capacity=slot_capacity(len(skills)))
    assert program.num_skills == 16 and program.default_selection() == (0, 1, 2)
    elite, variant = program.tables((0, 1, 2)), program.tables((0, 3, 2))
    assert elite.prereq[2, :2].tolist() == [1, 0] and variant.prereq[2, :2].tolist() == [3, 0]
    assert variant.enabled.tolist() == [True, False, True, True] + [False] * 12
    assert elite.depth == 2 and variant.depth == 1
    state = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], reset_state(0))
    ev = jax.jit(program.evaluate)(state, state)
    assert ev.success.shape == (1, 16) and not bool(ev.success[0, 4:].any()) and bool(ev.conds[0, 4:].all())
    with pytest.raises(ArchiveCompileError, match="'C'.*needs prerequisite index 7"):
        program.tables((0, 2))
    with pytest.raises(ArchiveCompileError, match="distinct skills"):
        program.tables((1, 3))


@pytest.mark.parametrize(
    "bad, message",
    [
        (lambda: [skill(0, "A"), skill(1, "B", (5,))], "'B'.*prerequisite index 5"),
        (lambda: [skill(0, "A", (1,)), skill(1, "B", (0,))], "cycle: A -> B -> A|cycle: B -> A -> B"),
        (lambda: [skill(0, "Selfish", (0,))], "cycle: Selfish -> Selfish"),
        (lambda: [skill(0, "A"), skill(0, "B")], "share an index"),
        (
            lambda: [skill(0, "A"), LoadedSkill(1, "Borrowed", skill(0, "A").artifact)],
            "'Borrowed'.*exported for index 0",
        ),
    ],
)
def test_bad_archives_fail_before_jit_with_the_skill_named(bad, message):
    with pytest.raises(ArchiveCompileError, match=message):
        compile_archive(bad())


def test_export_rejects_uneven_tuples_and_state_dependent_prerequisites():
    code = TEMPLATE_SKILL.format(index=1, conds="lambda s: s[1].inventory.wood >= 1,", prereqs="", success="True")
    with pytest.raises(ArtifactError, match="1 conditions but 0 prerequisite"):
        export_trusted(code, state_template())
    # Evaluated eagerly on a real state this index would look constant (0); traced, it is not.
    dynamic = TEMPLATE_SKILL.format(
        index=1,
        conds="lambda s: s[1].inventory.wood >= 1,",
        prereqs="lambda s: (jnp.where(s[1].inventory.wood > 0, 0, 0), 0.0, False),",
        success="cur.inventory.wood >= 1",
    )
    with pytest.raises(ArtifactError, match="must return a constant"):
        export_trusted(dynamic, state_template())


def test_empty_archive_is_an_error():
    with pytest.raises(ArchiveCompileError, match="empty"):
        compile_archive([])


def test_synthetic_archives_are_realistic_and_acyclic():
    sources = synthetic_archive(120)
    assert len(sources) == 120
    specs = [spec for _, spec, _ in sources]
    assert ordered_for_archive(specs) == specs
    assert sum(len(spec.conditions) for spec in specs) / len(specs) >= 1.5
    program = compile_trusted([(i, spec.name, code) for i, spec, code in sources])
    assert program.tables().depth <= 12


PROMISE = """class Skill:
    def __init__(self):
        self.parent_skill_index = {index}
        self.assigned_reward = 1.0
        self.cond_fns = ()
        self.prereq_fns = ()

    def _finalize(self, prev, cur):
        success = cur.inventory.wood > prev.inventory.wood
        reward = {reward}
        return self.parent_skill_index, reward, success
"""


def test_rewards_that_break_their_promise_count_as_zero_and_are_flagged():
    """On every transition a skill's reward is within [0, assigned_reward] and 0 unless it
    succeeds; a reward that breaks that promise counts as 0 (its success as False) and is
    flagged like a non-finite one, for the learner to quarantine."""
    import numpy as np
    from learner_setup import KEY

    from codesharp.sharp.certified import certify_trusted, compile_certified

    rewards = {
        "Honest": "jnp.where(success, self.assigned_reward, 0.0)",
        "Greedy": "jnp.where(success, 10.0, 0.0)",
        "Always": "self.assigned_reward + 0.0 * cur.player_health",
        "Penalty": "jnp.where(success, 1.0, -1.0)",
    }
    program = compile_certified(
        [
            certify_trusted(i, name, PROMISE.format(index=i, reward=reward), KEY)
            for i, (name, reward) in enumerate(rewards.items())
        ],
        KEY,
        2,
    )
    base = reset_state(0)
    more = base.replace(inventory=base.inventory.replace(wood=base.inventory.wood + 1))
    prev, cur = (jax.tree.map(lambda *x: jnp.stack(x), *pair) for pair in ((base, base), (base, more)))
    ev = program.evaluate(prev, cur)  # transition 0: nothing happens; transition 1: wood rises (success)
    reward, invalid, success = (np.asarray(x)[:, :4].tolist() for x in (ev.reward, ev.invalid, ev.success))
    assert invalid == [[False, False, True, True], [False, True, False, False]]
    assert reward == [[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 1.0, 1.0]]
    assert success == [[False, False, False, False], [True, False, True, True]]


@pytest.mark.parametrize("tool", ["CraftWoodPickaxe", "CraftWoodSword"])
def test_a_wooden_tool_gathers_the_wood_for_table_and_tool_before_placing_the_table(tool):
    """On real states beside a tree: the table is placed only with 3 wood in hand (2 for it,
    1 for the tool), and at the table the tool is crafted with the wood left over."""
    from craftax.craftax.constants import BlockType
    from sharp_states import clear_around, put_block

    from codesharp.sharp.library import library_by_name

    chain = [library_by_name()[n] for n in ("FindTree", "MineWood", "PlaceCraftingTable", tool)]
    sources = library_sources(chain)
    program = compile_trusted([(i, spec.name, code) for i, spec, code in sources])
    slot = {spec.name: i for i, spec, _ in sources}
    by_tree = put_block(clear_around(reset_state(2)), 1, 0, BlockType.TREE.value)
    at_table = put_block(by_tree, 0, 1, BlockType.CRAFTING_TABLE.value)

    def active(state, wood: int) -> str:
        state = state.replace(inventory=state.inventory.replace(wood=jnp.int32(wood)))
        batched = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], state)
        conds = jax.jit(program.evaluate)(batched, batched).conds[0]
        found, _ = program.active(conds, jnp.int32(slot[tool]), program.tables())
        return program.names[int(found)]

    assert [active(by_tree, wood) for wood in (0, 1, 2, 3)] == ["MineWood"] * 3 + ["PlaceCraftingTable"]
    assert [active(at_table, wood) for wood in (0, 1)] == ["MineWood", tool]
