"""The generative offline proposer: skills composed from Craftax's vocabulary and the
archive, grown from the three seeds into one archive program."""

import asyncio

import jax
import jax.numpy as jnp
import pytest
from sharp_states import reset_state
from test_fm_roles import grow

from codesharp.fm.composer import Fact, composed_frontier, compositions, facts_of
from codesharp.fm.context import context_from_specs
from codesharp.fm.offline import OfflineBackend
from codesharp.fm.retry import failure_key, normalised
from codesharp.fm.roles import Roles
from codesharp.sharp.library import LIBRARY, SEEDS, library_by_name


def test_success_conditions_are_read_for_what_they_establish():
    assert facts_of("is_near_block(cur, BlockType.TREE.value)") == {Fact("near", "TREE")}
    assert facts_of("(cur.player_level == 2) & is_near_block(cur, BlockType.WATER.value)") == {
        Fact("level", level=2),
        Fact("near", "WATER", level=2),
    }
    assert facts_of("cur.inventory.wood > prev.inventory.wood") == {Fact("has", "wood", 1)}
    assert Fact("has", "pickaxe", 3) in facts_of("cur.inventory.pickaxe >= 3")
    assert facts_of("(cur.player_level == 1) & (cur.monsters_killed[1] >= 8)") >= {Fact("kills", "", 8, 1)}
    assert facts_of("is_near_block(cur, BlockType.TREE.value) | (cur.inventory.wood >= 1)") == frozenset()
    # A tool tier must be reached; any skill that gains a material reaches any count of it.
    assert not Fact("has", "pickaxe", 1).meets(Fact("has", "pickaxe", 2))
    assert Fact("has", "wood", 1).meets(Fact("has", "wood", 5))
    assert not Fact("near", "WATER", level=2).meets(Fact("near", "WATER", level=3))


def test_compositions_are_new_and_their_prerequisites_come_from_the_archive():
    library = library_by_name()
    assert len(compositions()) >= 80
    assert not {c.name for c in compositions()} & set(library)
    assert not {normalised(c.success_condition) for c in compositions()} & {
        normalised(s.success_condition) for s in LIBRARY
    }
    seeds = context_from_specs(SEEDS).summary()
    assert "Collect3Wood" not in {s.name for s in composed_frontier(seeds)}  # after mining one wood
    seeds = context_from_specs((*SEEDS, library["MineWood"])).summary()
    first = {s.name: s for s in composed_frontier(seeds)}
    assert "Collect3Wood" in first and [c.prerequisite for c in first["Collect3Wood"].conditions] == ["FindTree"]
    assert "CraftDiamondPickaxe" not in first  # nothing archived yet gives diamonds or a table
    whole = {s.name: s for s in composed_frontier(context_from_specs(LIBRARY).summary())}
    assert [c.prerequisite for c in whole["CraftDiamondPickaxe"].conditions] == [
        "MineWood",
        "MineDiamond",
        "PlaceCraftingTable",
    ]
    # A failure not to be repeated yet is left out by its success condition, whatever its name.
    avoided = composed_frontier(seeds, {failure_key("AnyName", "cur.inventory.wood >= 2")})
    assert "Collect2Wood" not in {s.name for s in avoided} and "Collect3Wood" in {s.name for s in avoided}


def test_the_library_mode_proposes_only_library_skills():
    # Once wood is archived, the composer has collections to offer beside the library's skills.
    context = context_from_specs((*SEEDS, library_by_name()["MineWood"]))
    for mode, allowed in (("library", set(library_by_name())), ("generative", None)):
        outcomes = asyncio.run(
            Roles(OfflineBackend(proposer=mode), "").propose(
                context, ["Resource Gathering", "Navigation", "Crafting", "Survival", "Fighting"] * 2, 1
            )
        )
        names = {o.proposal.name for o in outcomes if o.proposal}
        if allowed is not None:
            assert names <= allowed
        else:
            assert names - set(library_by_name()), names  # something the library does not have
    with pytest.raises(ValueError, match="unknown offline proposer"):
        OfflineBackend(proposer="oracle")


@pytest.mark.slow
def test_discovery_from_the_seeds_invents_skills_that_compile_into_one_program():
    from codesharp.sharp.compiler import compile_trusted

    context, _, _ = grow(seed=0, iterations=150, target=130, proposer="generative")
    library = library_by_name()
    names = [s.name for s in context.skills]
    new = [s for s in context.skills if s.name not in library]
    print(f"{len(names)} skills, {len(new)} not in the library:", [(s.name, s.success_condition) for s in new[::8]])
    assert len(set(names)) == len(names) >= 120 and len(new) >= 40
    assert len({normalised(s.success_condition) for s in context.skills}) == len(names)  # no duplicate goals
    program = compile_trusted([(s.index, s.name, s.code) for s in context.skills])
    state = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], reset_state(0))
    evaluated = jax.tree.map(lambda leaf: leaf[0], jax.jit(program.evaluate)(state, state))
    assert evaluated.success.shape == (len(names),) and not bool(evaluated.invalid.any())
    assert program.tables().depth >= 8
