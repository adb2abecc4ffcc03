"""The benchmarks' milestones on real Craftax states edited to satisfy them and not, the
in-order tracking kernel against a plain Python reference, and the scores."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from codesharp.evaluation import benchmarks as b
from codesharp.evaluation.scoring import advance, geometric_mean_percent, score_episodes
from codesharp.sharp.helpers import BlockType, PassiveMobType
from sharp_states import clear_around, put_block, put_mob, reset_state

PAPER_MILESTONES = {
    "navigation": ["descend_to_dungeon", "kill_8_dungeon_monsters", "descend_to_gnomish_mines",
                   "kill_8_gnomish_mines_monsters", "descend_to_sewers", "find_enchantment_table"],
    "crafting": ["craft_wood_pickaxe", "craft_stone_pickaxe", "craft_iron_pickaxe", "craft_iron_sword",
                 "craft_iron_armour"],
    "dungeon": ["craft_wood_pickaxe", "craft_stone_pickaxe", "craft_stone_sword", "craft_torches", "craft_arrows",
                "collect_sapling", "descend_to_dungeon", "find_potion", "kill_dungeon_mob", "ascend_to_overworld",
                "replenish_hunger"],
    "mines": ["craft_wood_pickaxe", "craft_stone_pickaxe", "craft_torches", "descend_to_dungeon",
              "kill_8_dungeon_monsters", "descend_to_gnomish_mines", "place_torch", "kill_bat", "drink_water",
              "find_diamond"],
}


def test_the_benchmarks_are_the_papers_tables_2_to_5_in_order():
    assert {name: list(bench.milestone_names) for name, bench in b.BENCHMARKS.items()} == PAPER_MILESTONES
    assert [x.name for x in b.select("mines, crafting,mines")] == ["mines", "crafting"]
    assert [x.name for x in b.select(None)] == list(PAPER_MILESTONES)
    with pytest.raises(b.UnknownBenchmark, match="choose from"):
        b.select("crafting,cooking")


@pytest.fixture(scope="module")
def base():
    return clear_around(reset_state(0))


def _inv(state, **values):
    return state.replace(inventory=state.inventory.replace(**values))


def _table(state):
    return put_block(state, 0, 1, BlockType.CRAFTING_TABLE.value)


def _level(state, level):
    return state.replace(player_level=jnp.int32(level))


def _killed(state, level, count):
    return state.replace(monsters_killed=state.monsters_killed.at[level].set(count))


def _bat_killed(base):
    prev = put_mob(_level(base, 2), "passive_mobs", 0, 0, 1, PassiveMobType.BAT.value, health=1.0)
    mobs = prev.passive_mobs
    cur = prev.replace(passive_mobs=mobs.replace(mask=mobs.mask.at[2, 0].set(False), health=mobs.health.at[2, 0].set(-1.0)))
    return prev, cur


def _near(state, level, block, d_row=3, d_col=-2):
    state = _level(state, level)
    r, c = (int(x) for x in state.player_position)
    return state.replace(map=state.map.at[level, r + d_row, c + d_col].set(block))


# name -> (prev, cur) satisfying it, and (prev, cur) pairs that must not
CASES = {
    "craft_wood_pickaxe": (lambda s: (s, _inv(s, pickaxe=1)), lambda s: [(s, s)]),
    "craft_stone_pickaxe": (lambda s: (s, _inv(s, pickaxe=2)), lambda s: [(s, _inv(s, pickaxe=1))]),
    "craft_iron_pickaxe": (lambda s: (s, _inv(s, pickaxe=3)), lambda s: [(s, _inv(s, pickaxe=2))]),
    "craft_iron_sword": (lambda s: (s, _inv(s, sword=4)), lambda s: [(s, _inv(s, sword=2, pickaxe=3))]),
    "craft_iron_armour": (lambda s: (s, _inv(s, armour=s.inventory.armour.at[2].set(1))), lambda s: [(s, s)]),
    "craft_stone_sword": (lambda s: (s, _inv(s, sword=2)), lambda s: [(s, _inv(s, sword=1))]),
    "craft_torches": (
        lambda s: (_inv(_table(s), coal=1, wood=1), _inv(_table(s), torches=4, coal=0, wood=0)),
        lambda s: [(_inv(s, coal=1), _inv(s, torches=4, coal=0)),  # no table nearby
                   (_table(s), _inv(_table(s), torches=2))]),  # chest loot: no coal used
    "craft_arrows": (
        lambda s: (_inv(_table(s), stone=1, wood=1), _inv(_table(s), arrows=2, stone=0, wood=0)),
        lambda s: [(_table(s), _inv(_table(s), arrows=3))]),
    "collect_sapling": (lambda s: (s, _inv(s, sapling=1)), lambda s: [(_inv(s, sapling=1), _inv(s, sapling=1))]),
    "descend_to_dungeon": (lambda s: (s, _level(s, 1)), lambda s: [(s, s)]),
    "kill_8_dungeon_monsters": (lambda s: (s, _killed(s, 1, 8)), lambda s: [(s, _killed(_killed(s, 1, 7), 2, 9))]),
    "descend_to_gnomish_mines": (lambda s: (_level(s, 1), _level(s, 2)), lambda s: [(s, _level(s, 1))]),
    "kill_8_gnomish_mines_monsters": (lambda s: (s, _killed(s, 2, 8)), lambda s: [(s, _killed(s, 1, 8))]),
    "descend_to_sewers": (lambda s: (s, _level(s, 3)), lambda s: [(s, _level(s, 2))]),
    "find_enchantment_table": (
        lambda s: (s, _near(s, 3, BlockType.ENCHANTMENT_TABLE_ICE.value)),
        lambda s: [(s, _near(s, 3, BlockType.ENCHANTMENT_TABLE_ICE.value, 5, 0)),  # too far
                   (s, _near(s, 2, BlockType.ENCHANTMENT_TABLE_FIRE.value))]),  # not in the Sewers
    "find_potion": (lambda s: (s, _inv(s, potions=s.inventory.potions.at[3].set(1))),
                    lambda s: [(_inv(s, potions=s.inventory.potions.at[0].set(2)),) * 2]),
    "kill_dungeon_mob": (lambda s: (_level(s, 1), _killed(_level(s, 1), 1, 1)),
                         lambda s: [(_killed(_level(s, 1), 1, 1),) * 2, (_level(s, 2), _killed(_level(s, 2), 2, 1))]),
    "ascend_to_overworld": (lambda s: (_level(s, 1), s), lambda s: [(s, _level(s, 1))]),
    "replenish_hunger": (lambda s: (s.replace(player_food=3), s.replace(player_food=4)),
                         lambda s: [(s.replace(player_food=4), s.replace(player_food=3))]),
    "place_torch": (lambda s: (_inv(s, torches=3), _inv(s, torches=2)), lambda s: [(_inv(s, torches=2), _inv(s, torches=3))]),
    "kill_bat": (_bat_killed, lambda s: [(_bat_killed(s)[0],) * 2]),
    "drink_water": (lambda s: (s.replace(player_drink=2), s.replace(player_drink=3)), lambda s: [(s, s)]),
    "find_diamond": (lambda s: (s, _near(s, 0, BlockType.DIAMOND.value, -4, 4)),
                     lambda s: [(s, _near(s, 0, BlockType.DIAMOND.value, 0, 5))]),
}


def _all_milestones():
    return {m.name: m for bench in b.BENCHMARKS.values() for m in bench.milestones}


def test_every_milestone_has_a_case():
    assert set(CASES) == set(_all_milestones())


@pytest.mark.parametrize("name", sorted(CASES))
def test_milestone_predicate_on_edited_states(base, name):
    milestone = _all_milestones()[name]
    make_yes, make_no = CASES[name]
    fn = jax.jit(b.predicate(milestone.predicate))
    prev, cur = make_yes(base)
    assert bool(fn(prev, cur)), f"{name} should hold"
    for prev, cur in make_no(base):
        assert not bool(fn(prev, cur)), f"{name} should not hold"
    assert not bool(fn(base, base)), f"{name} holds on a fresh world"
    if name != "ascend_to_overworld":  # the one state a fresh world starts in (the Overworld)
        assert not bool(b.predicate(milestone.state)(base, base)), f"{name}'s state condition holds on a fresh world"


def test_milestone_flags_are_one_vector_per_transition(base):
    flags = jax.jit(b.milestone_flags(b.BENCHMARKS["crafting"]))(base, _inv(base, pickaxe=2))
    assert flags.dtype == jnp.bool_ and flags.tolist() == [True, True, False, False, False]


def _advance_reference(flag_steps: np.ndarray) -> np.ndarray:
    """Plain Python: milestone i at the first step >= milestone i-1's where it holds."""
    episodes, steps, count = flag_steps.shape
    reached = np.full((episodes, count), -1)
    for e in range(episodes):
        progress = 0
        for t in range(steps):
            while progress < count and flag_steps[e, t, progress]:
                reached[e, progress] = t + 1
                progress += 1
    return reached


def test_advance_matches_a_plain_python_reference():
    rng = np.random.default_rng(0)
    flag_steps = rng.random((32, 40, 5)) < 0.15
    progress, reached = jnp.zeros(32, jnp.int32), jnp.full((32, 5), -1, jnp.int32)
    step = jax.jit(advance)
    for t in range(40):
        progress, reached = step(progress, reached, jnp.asarray(flag_steps[:, t]), jnp.int32(t + 1))
    expected = _advance_reference(flag_steps)
    assert (np.asarray(reached) == expected).all()
    assert (np.asarray(progress) == (expected >= 0).sum(1)).all()


def test_out_of_order_milestones_do_not_count():
    flags = np.zeros((1, 3, 3), bool)
    flags[0, 0, 2] = True  # the last milestone first: ignored
    flags[0, 1, 0] = flags[0, 1, 1] = True  # two in one step: both count
    reached = _advance_reference(flags)
    assert reached.tolist() == [[2, 2, -1]]


def test_score_is_the_geometric_mean_with_a_documented_floor():
    reached = np.array([[3, 9, -1], [5, -1, -1], [1, 2, -1], [-1, -1, -1]])
    result = score_episodes("crafting", ["a", "b", "c"], reached, 10)
    assert [m.successes for m in result.milestones] == [3, 2, 0]
    assert result.milestones[0].rate == 0.75 and result.milestones[0].mean_step == 3.0
    assert result.milestones[2].mean_step is None and result.milestones[2].low == 0.0
    assert result.score_unfloored == 0.0
    floor = 1 / 8
    assert result.score == pytest.approx(100 * (0.75 * 0.5 * floor) ** (1 / 3))
    assert result.furthest == (2, 1, 2, 0)
    assert geometric_mean_percent([0.5, 0.5]) == pytest.approx(50.0)
    assert set(result.as_dict()) >= {"score", "score_unfloored", "episodes", "milestones"}


def test_coverage_maps_milestones_to_the_skills_that_achieve_them():
    from codesharp.evaluation.matching import cover
    from codesharp.sharp.library import LIBRARY

    skills = [{"name": k.name, "success_condition": k.success_condition, "success_rate": None} for k in LIBRARY]
    crafting = [c.skill for c in cover(b.BENCHMARKS["crafting"].milestones, skills)]
    assert crafting == ["CraftWoodPickaxe", "CraftStonePickaxe", "CraftIronPickaxe", "CraftIronSword", "CraftIronArmour"]
    navigation = {c.milestone: c.skill for c in cover(b.BENCHMARKS["navigation"].milestones, skills)}
    assert navigation["descend_to_dungeon"] == "DescendLadder"  # level 1, not the mines' ladder (level 2)
    assert navigation["descend_to_sewers"] == "DescendLadderLevel2"
    mines = {c.milestone: c.skill for c in cover(b.BENCHMARKS["mines"].milestones, skills)}
    assert mines["place_torch"] == "PlaceTorchAtEdgeLevel2"  # torches fall; CraftTorch makes them rise
    assert mines["kill_bat"] == "KillBatLevel2" and mines["find_diamond"] == "FindDiamond"
    dungeon = {c.milestone: c.skill for c in cover(b.BENCHMARKS["dungeon"].milestones, skills)}
    assert dungeon["find_potion"] is None and dungeon["ascend_to_overworld"] is None  # no such skill in the library
    assert dungeon["replenish_hunger"] == "EatFood"


def test_a_small_archive_leaves_milestones_uncovered():
    from codesharp.evaluation.matching import cover

    skills = [{"name": "MineWood", "success_condition": "cur.inventory.wood > prev.inventory.wood"},
              {"name": "CraftStonePickaxe", "success_condition": "cur.inventory.pickaxe >= 2"}]
    found = [(c.skill, c.score > 0) for c in cover(b.BENCHMARKS["crafting"].milestones, skills)]
    assert found == [(None, False), ("CraftStonePickaxe", True), (None, False), (None, False), (None, False)]
