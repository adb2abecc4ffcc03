"""The benchmarks' milestones on real Craftax states edited to satisfy them and not, the
in-order tracking kernel against a plain Python reference, and the scores."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sharp_states import clear_around, put_block, put_mob, reset_state, step

from codesharp.evaluation import benchmarks as b
from codesharp.evaluation.score import benchmark_score, geometric_mean_score
from codesharp.evaluation.scoring import Progress, advance, score_episodes, start_progress
from codesharp.sharp.helpers import BlockType, PassiveMobType

PAPER_MILESTONES = {
    "navigation": [
        "descend_to_dungeon",
        "kill_8_dungeon_monsters",
        "descend_to_gnomish_mines",
        "kill_8_gnomish_mines_monsters",
        "descend_to_sewers",
        "find_enchantment_table",
    ],
    "crafting": [
        "craft_wood_pickaxe",
        "craft_stone_pickaxe",
        "craft_iron_pickaxe",
        "craft_iron_sword",
        "craft_iron_armour",
    ],
    "dungeon": [
        "craft_wood_pickaxe",
        "craft_stone_pickaxe",
        "craft_stone_sword",
        "craft_torches",
        "craft_arrows",
        "collect_sapling",
        "descend_to_dungeon",
        "find_potion",
        "kill_dungeon_mob",
        "ascend_to_overworld",
        "replenish_hunger",
    ],
    "mines": [
        "craft_wood_pickaxe",
        "craft_stone_pickaxe",
        "craft_torches",
        "descend_to_dungeon",
        "kill_8_dungeon_monsters",
        "descend_to_gnomish_mines",
        "place_torch",
        "kill_bat",
        "drink_water",
        "find_diamond",
    ],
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
    cur = prev.replace(
        passive_mobs=mobs.replace(mask=mobs.mask.at[2, 0].set(False), health=mobs.health.at[2, 0].set(-1.0))
    )
    return prev, cur


def _near(state, level, block, d_row=3, d_col=-2):
    state = _level(state, level)
    r, c = (int(x) for x in state.player_position)
    return state.replace(map=state.map.at[level, r + d_row, c + d_col].set(block))


def _in(state, level, **values):
    return _inv(_level(state, level), **values) if values else _level(state, level)


# name -> (prev, cur) satisfying it, and (prev, cur) pairs that must not
CASES = {
    "craft_wood_pickaxe": (lambda s: (s, _inv(s, pickaxe=1)), lambda s: [(s, s)]),
    "craft_stone_pickaxe": (lambda s: (s, _inv(s, pickaxe=2)), lambda s: [(s, _inv(s, pickaxe=1))]),
    "craft_iron_pickaxe": (lambda s: (s, _inv(s, pickaxe=3)), lambda s: [(s, _inv(s, pickaxe=2))]),
    "craft_iron_sword": (lambda s: (s, _inv(s, sword=4)), lambda s: [(s, _inv(s, sword=2, pickaxe=3))]),
    "craft_iron_armour": (lambda s: (s, _inv(s, armour=s.inventory.armour.at[2].set(1))), lambda s: [(s, s)]),
    "craft_stone_sword": (lambda s: (s, _inv(s, sword=2)), lambda s: [(s, _inv(s, sword=1))]),
    # in the inventory, made or (below the Overworld) looted; an accomplishment latches, so a
    # torch placed later leaves the milestone counted
    "craft_torches": (
        lambda s: (_inv(_table(s), coal=1, wood=1), _inv(_table(s), torches=4, coal=0, wood=0)),
        lambda s: [(_inv(s, coal=1), _inv(s, coal=0)), (_inv(s, torches=1), s)],
    ),
    "craft_arrows": (
        lambda s: (_inv(_table(s), stone=1, wood=1), _inv(_table(s), arrows=2, stone=0, wood=0)),
        lambda s: [(_inv(s, stone=1), _inv(s, stone=0)), (_inv(s, arrows=1), s)],
    ),
    "collect_sapling": (lambda s: (s, _inv(s, sapling=1)), lambda s: [(_inv(s, sapling=1), s)]),
    "descend_to_dungeon": (lambda s: (s, _level(s, 1)), lambda s: [(_level(s, 1), s)]),
    "kill_8_dungeon_monsters": (lambda s: (s, _killed(s, 1, 8)), lambda s: [(s, _killed(_killed(s, 1, 7), 2, 9))]),
    "descend_to_gnomish_mines": (lambda s: (_level(s, 1), _level(s, 2)), lambda s: [(s, _level(s, 1))]),
    "kill_8_gnomish_mines_monsters": (lambda s: (s, _killed(s, 2, 8)), lambda s: [(s, _killed(s, 1, 8))]),
    "descend_to_sewers": (lambda s: (s, _level(s, 3)), lambda s: [(s, _level(s, 2))]),
    "find_enchantment_table": (  # the paper's solver: within 2 blocks, in the Sewers
        lambda s: (s, _near(s, 3, BlockType.ENCHANTMENT_TABLE_ICE.value, 2, -2)),
        lambda s: [
            (s, _near(s, 3, BlockType.ENCHANTMENT_TABLE_ICE.value, 3, 0)),  # too far
            (s, _near(s, 2, BlockType.ENCHANTMENT_TABLE_ICE.value, 1, 1)),
        ],
    ),  # not in the Sewers
    "find_potion": (
        lambda s: (s, _inv(s, potions=s.inventory.potions.at[3].set(1))),
        lambda s: [(_inv(s, potions=s.inventory.potions.at[0].set(2)), s)],
    ),
    "kill_dungeon_mob": (  # Appendix B: at least two orcish mobs
        lambda s: (_killed(_level(s, 1), 1, 1), _killed(_level(s, 1), 1, 2)),
        lambda s: [(_level(s, 1), _killed(_level(s, 1), 1, 1)), (_level(s, 2), _killed(_level(s, 2), 2, 3))],
    ),
    "ascend_to_overworld": (lambda s: (_level(s, 1), s), lambda s: [(s, _level(s, 1)), (_level(s, 2), _level(s, 1))]),
    "replenish_hunger": (
        lambda s: (s.replace(player_food=3), s.replace(player_food=4)),
        lambda s: [(s.replace(player_food=4), s.replace(player_food=3))],
    ),
    "place_torch": (
        lambda s: (_in(s, 2, torches=3), _in(s, 2, torches=2)),
        lambda s: [(_in(s, 2, torches=2), _in(s, 2, torches=3)), (_inv(s, torches=3), _inv(s, torches=2))],
    ),
    "kill_bat": (_bat_killed, lambda s: [(_bat_killed(s)[0],) * 2]),
    "drink_water": (
        lambda s: (_level(s, 2).replace(player_drink=2), _level(s, 2).replace(player_drink=3)),
        lambda s: [(_level(s, 2),) * 2, (s.replace(player_drink=2), s.replace(player_drink=3))],
    ),
    "find_diamond": (
        lambda s: (s, _near(s, 2, BlockType.DIAMOND.value, -2, 2)),
        lambda s: [
            (s, _near(s, 2, BlockType.DIAMOND.value, 0, 3)),  # too far
            (s, _near(s, 0, BlockType.DIAMOND.value, -1, 1)),
        ],
    ),  # not in the Mines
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


def test_a_benchmarks_digest_changes_with_what_is_scored():
    import dataclasses

    crafting = b.BENCHMARKS["crafting"]
    first = crafting.milestones[0]
    as_move = dataclasses.replace(
        crafting, milestones=(dataclasses.replace(first, kind=b.MOVE),) + crafting.milestones[1:]
    )
    reworded = dataclasses.replace(
        crafting,
        description="other words",
        milestones=(dataclasses.replace(first, description="other words"),) + crafting.milestones[1:],
    )
    assert len(crafting.digest) == 12 and crafting.digest != as_move.digest
    assert reworded.digest == crafting.digest  # what the planner reads is not what is scored


def test_milestone_flags_are_one_vector_per_transition(base):
    flags = jax.jit(b.milestone_flags(b.BENCHMARKS["crafting"]))(base, _inv(base, pickaxe=2))
    assert flags.dtype == jnp.bool_ and flags.tolist() == [True, True, False, False, False]


def _advance_reference(flag_steps: np.ndarray, latches=None) -> np.ndarray:
    """Plain Python: milestone i at the first step >= milestone i-1's where it counts (an
    accomplishment from its first occurrence on, a move only on the step it holds)."""
    episodes, steps, count = flag_steps.shape
    latches = [True] * count if latches is None else latches
    reached = np.full((episodes, count), -1)
    for e in range(episodes):
        progress, happened = 0, [False] * count
        for t in range(steps):
            happened = [
                h or (latch and bool(f)) for h, latch, f in zip(happened, latches, flag_steps[e, t], strict=True)
            ]
            while progress < count and (happened[progress] if latches[progress] else flag_steps[e, t, progress]):
                reached[e, progress] = t + 1
                progress += 1
    return reached


def _track(flag_steps: np.ndarray, latches) -> Progress:
    step = jax.jit(advance, static_argnums=2)
    progress = start_progress(*flag_steps.shape[::2])
    for t in range(flag_steps.shape[1]):
        progress = step(progress, jnp.asarray(flag_steps[:, t]), tuple(latches), jnp.int32(t + 1))
    return progress


def test_advance_matches_a_plain_python_reference():
    rng = np.random.default_rng(0)
    flag_steps = rng.random((32, 40, 5)) < 0.15
    for latches in ([False] * 5, [True] * 5, [True, False, True, True, False]):
        progress = _track(flag_steps, latches)
        expected = _advance_reference(flag_steps, latches)
        assert (np.asarray(progress.reached_at) == expected).all(), latches
        assert (np.asarray(progress.reached) == (expected >= 0).sum(1)).all()


def test_accomplishments_done_early_count_in_their_turn_and_moves_do_not():
    flags = np.zeros((1, 4, 3), bool)
    flags[0, 0, 2] = True  # the last milestone first
    flags[0, 1, 1] = True  # the second before the first
    flags[0, 2, 0] = True  # the first: all three count at once when they latch
    assert _advance_reference(flags).tolist() == [[3, 3, 3]]
    assert _advance_reference(flags, [True, True, False]).tolist() == [[3, 3, -1]]  # a move must happen after
    flags[0, 3, 2] = True
    assert _advance_reference(flags, [True, True, False]).tolist() == [[3, 3, 4]]
    assert _advance_reference(flags, [False] * 3).tolist() == [[3, -1, -1]]


# Table 1 from the per-milestone rates of Tables 2, 3 and 5 (the task experts) and Table 3 (the
# pretrained agent on Crafting: Table 1 gives the mean over seeds of the score, hence ±0.2)
PAPER_RATES = [
    ("navigation, task expert", [10.3, 0, 0, 0, 0, 0], 0.50, 0.005),
    ("crafting, task expert", [99.0, 97.7, 0, 0, 0], 5.29, 0.005),
    ("mines, task expert", [98.8, 98.2, 97.5, 34.9, 0, 0, 0, 0, 0, 0], 4.68, 0.005),
    ("crafting, pretrained", [98.7, 91.5, 45.1, 35.4, 3.1], 35.24, 0.2),
]


@pytest.mark.parametrize("label, percent, printed, tolerance", PAPER_RATES, ids=[r[0] for r in PAPER_RATES])
def test_the_score_reproduces_table_1_from_the_milestone_tables(label, percent, printed, tolerance):
    assert benchmark_score([p / 100 for p in percent]) == pytest.approx(printed, abs=tolerance)


def test_score_episodes_gives_rates_intervals_and_both_scores():
    reached = np.array([[3, 9, -1], [5, -1, -1], [1, 2, -1], [-1, -1, -1]])
    result = score_episodes("crafting", ["a", "b", "c"], reached, 10)
    assert [m.successes for m in result.milestones] == [3, 2, 0]
    assert result.milestones[0].rate == 0.75 and result.milestones[0].mean_step == 3.0
    assert result.milestones[2].mean_step is None and result.milestones[2].low == 0.0
    assert result.score_unfloored == 0.0
    assert result.score == pytest.approx((76 * 51 * 1) ** (1 / 3) - 1)  # no floor: a zero rate is a factor of 1
    assert result.furthest == (2, 1, 2, 0)
    assert (
        score_episodes("x", ["a"], np.array([[1], [-1]] * 16), 10).score
        == score_episodes("x", ["a"], np.array([[1], [-1]]), 10).score
        == pytest.approx(50.0)
    )  # the same for any number of episodes
    assert geometric_mean_score([0.5, 0.5]) == pytest.approx(50.0) and benchmark_score([]) == 0.0
    assert benchmark_score([0.0, 0.0]) == 0.0 and benchmark_score([1.0, 1.0]) == pytest.approx(100.0)
    assert set(result.as_dict()) >= {"score", "score_unfloored", "episodes", "milestones"}


# --- in order, on real Craftax states (stepped where the action itself is the milestone) ------


def _prepared(base):
    """A fresh world with a crafting table next to the player and what crafting needs."""
    return _inv(_table(base), wood=9, stone=9, coal=9)


def _reached(benchmark, states) -> list[int]:
    """Track ``benchmark`` over consecutive real states (steps 1..T) with the scorer's kernel."""
    flags = jax.jit(b.milestone_flags(benchmark))
    steps = np.stack([np.asarray(flags(prev, cur)) for prev, cur in itertools.pairwise(states)])[None]
    return np.asarray(_track(steps, benchmark.latches).reached_at)[0].tolist()


def test_torches_made_before_the_stone_sword_count_once_the_sword_is_made(base):
    from craftax.craftax.constants import Action

    dungeon = b.BENCHMARKS["dungeon"]
    start = _inv(_prepared(base), pickaxe=2)
    torches = step(start, Action.MAKE_TORCH.value)  # step 1: torches first (preparing)
    assert int(torches.inventory.torches) >= 1 and int(torches.inventory.coal) == 8
    idle = step(torches, Action.NOOP.value)  # step 2
    placed = _inv(idle, torches=0)  # step 3: all placed again
    sword = step(placed, Action.MAKE_STONE_SWORD.value)  # step 4: now the sword
    assert int(sword.inventory.sword) == 2
    reached = _reached(dungeon, [start, start, torches, idle, placed, sword])
    assert reached[:5] == [1, 1, 5, 5, -1]  # pickaxes at once, sword and torches at step 5, no arrows yet


def test_an_ascent_before_the_potion_is_not_the_ascent_to_the_overworld(base):
    dungeon = b.BENCHMARKS["dungeon"]
    ready = _inv(_prepared(base), pickaxe=2, sword=2, torches=4, arrows=3, sapling=1)
    down = _level(ready, 1)
    up = ready  # climbs back before the potion
    down_again = _killed(down, 1, 2)  # two kills in the Dungeon, still no potion
    potion = _inv(down_again, potions=down_again.inventory.potions.at[1].set(1))
    states = [ready, down, up, down_again, potion, potion, up]
    reached = _reached(dungeon, states)
    assert reached[6:10] == [1, 4, 4, 6]  # the descent counts; the ascent only after the potion and the kills
    assert _reached(dungeon, states[:-1])[9] == -1


def test_the_mines_torch_is_the_one_placed_in_the_mines(base):
    mines = b.BENCHMARKS["mines"]
    ready = _inv(_prepared(base), pickaxe=2, torches=5)
    overworld_torch = _inv(ready, torches=4)  # placed on the Overworld: not the Mines' torch
    deep = _killed(_level(overworld_torch, 1), 1, 8)
    mines_level = _level(deep, 2)
    mines_torch = _inv(mines_level, torches=3)
    reached = _reached(mines, [ready, overworld_torch, deep, mines_level, mines_torch])
    assert reached[:7] == [1, 1, 1, 2, 2, 3, 4]


KINDS = {
    "accomplishment": {
        "craft_wood_pickaxe",
        "craft_stone_pickaxe",
        "craft_iron_pickaxe",
        "craft_iron_sword",
        "craft_iron_armour",
        "craft_stone_sword",
        "craft_torches",
        "craft_arrows",
        "collect_sapling",
        "find_potion",
    },
    "event": {
        "kill_8_dungeon_monsters",
        "kill_8_gnomish_mines_monsters",
        "find_enchantment_table",
        "kill_dungeon_mob",
        "replenish_hunger",
        "place_torch",
        "kill_bat",
        "drink_water",
        "find_diamond",
    },
    "move": {"descend_to_dungeon", "descend_to_gnomish_mines", "descend_to_sewers", "ascend_to_overworld"},
}


def test_every_milestone_names_its_kind_and_only_held_items_latch():
    milestones = _all_milestones()
    assert {kind: {n for n, m in milestones.items() if m.kind == kind} for kind in KINDS} == KINDS
    for m in milestones.values():  # a change between two steps is never something the player holds
        assert not ("prev." in m.predicate and m.latches), m.name
        assert m.kind in b.KINDS


def _eaten(state):
    """(before, after) a meal: food rises by one."""
    return state.replace(player_food=3), state.replace(player_food=4)


def test_food_eaten_before_the_ascent_is_not_the_dungeons_last_milestone(base):
    dungeon = b.BENCHMARKS["dungeon"]
    ready = _inv(_prepared(base), pickaxe=2, sword=2, torches=4, arrows=3, sapling=1)
    down = _killed(_level(ready, 1), 1, 2)
    looted = _inv(down, potions=down.inventory.potions.at[1].set(1))
    hungry_below, fed_below = _eaten(looted)  # eats in the Dungeon, before climbing
    up = _level(fed_below, 0)
    hungry_up, fed_up = _eaten(up)
    early = [ready, down, looted, hungry_below, fed_below, up]
    assert _reached(dungeon, early)[7:] == [2, 2, 5, -1]  # the meal came before the ascent: no
    assert _reached(dungeon, [*early, hungry_up, fed_up])[9:] == [5, 7]  # a meal after it: yes
    assert _reached(dungeon, [ready, down, looted, up, hungry_up, fed_up])[9:] == [3, 5]


def test_a_bat_killed_before_the_mines_torch_waits_for_the_next_one_and_a_diamond_for_the_drink(base):
    mines = b.BENCHMARKS["mines"]
    ready = _inv(_prepared(base), pickaxe=2, torches=5)
    deep = _level(_killed(_level(ready, 1), 1, 8), 2)
    bat_alive, bat_dead = _bat_killed(deep)  # the bat first (step 3), then the torch (step 4)
    torch = _inv(bat_dead, torches=4)
    before = [ready, deep, bat_alive, bat_dead, torch]
    assert _reached(mines, before)[5:8] == [1, 4, -1]  # the torch counts; the bat killed before it does not
    again_alive, again_dead = _bat_killed(torch)
    hunted = [*before, again_alive, again_dead]
    assert _reached(mines, hunted)[6:8] == [4, 6]
    seen = _near(again_dead, 2, BlockType.DIAMOND.value, -1, 1)  # a diamond in sight (step 7), not yet drunk
    thirsty, drunk = seen.replace(player_drink=2), seen.replace(player_drink=3)
    assert _reached(mines, [*hunted, seen, thirsty, drunk])[8:] == [9, 9]  # still in sight at the drink
    gone = [s.replace(map=again_dead.map) for s in (thirsty, drunk)]
    assert _reached(mines, [*hunted, seen, *gone])[8:] == [9, -1]  # seen before the drink only: not found


# Tables 2-5 of the paper: per benchmark, each column's milestone rates (percent) in order
PAPER_MILESTONE_TABLES = {
    "navigation": {
        "CODE-SHARP": [86.2, 78.9, 59.8, 12.6, 0.9, 0.1],
        "task expert": [10.3, 0, 0, 0, 0, 0],
        "pretrained": [84.6, 30.6, 21.0, 1.8, 0.7, 0.0],
        "ReAct": [66.7, 0, 0, 0, 0, 0],
    },
    "crafting": {
        "CODE-SHARP": [92.6, 87.5, 75.8, 69.7, 34.9],
        "task expert": [99.0, 97.7, 0, 0, 0],
        "pretrained": [98.7, 91.5, 45.1, 35.4, 3.1],
        "ReAct": [100.0, 100.0, 33.3, 33.3, 0],
    },
    "dungeon": {
        "CODE-SHARP": [98.3, 98.0, 97.8, 97.0, 96.8, 96.8, 88.9, 83.0, 82.2, 68.9, 68.0],
        "task expert": [99.2, 99.0, 99.0, 98.8, 98.8, 98.8, 38.3, 24.3, 23.6, 10.7, 0.4],
        "pretrained": [98.2, 91.8, 85.5, 79.9, 73.8, 41.5, 11.1, 7.7, 7.4, 4.2, 2.5],
        "ReAct": [100.0, 100.0, 100.0, 66.7, 66.7, 66.7, 33.3, 0, 0, 0, 0],
    },
    "mines": {
        "CODE-SHARP": [98.5, 98.3, 97.6, 89.1, 69.6, 47.3, 40.1, 31.7, 5.9, 1.3],
        "task expert": [98.8, 98.2, 97.5, 34.9, 0, 0, 0, 0, 0, 0],
        "pretrained": [98.7, 92.6, 90.0, 68.6, 28.4, 19.5, 19.0, 17.8, 0.3, 0.0],
        "ReAct": [100.0, 100.0, 66.7, 0, 0, 0, 0, 0, 0, 0],
    },
}


@pytest.mark.parametrize("name", sorted(PAPER_MILESTONE_TABLES))
def test_the_papers_milestone_tables_are_possible_under_our_reading(name):
    """Milestones count in order, whatever their kind, so no column can reach a later one in
    more episodes than an earlier one: each of the paper's columns must fall (or stay)."""
    for column, rates in PAPER_MILESTONE_TABLES[name].items():
        assert len(rates) == len(b.BENCHMARKS[name].milestones)
        assert all(later <= earlier for earlier, later in itertools.pairwise(rates)), (name, column)


def _state_tracked(benchmark, states) -> list[int]:
    """What a solver that tests each milestone's ``state``, in order, believes it reached."""
    states_of = [jax.jit(b.predicate(m.state)) for m in benchmark.milestones]
    steps = np.array([[[bool(fn(prev, cur)) for fn in states_of] for prev, cur in itertools.pairwise(states)]])
    return np.asarray(_track(steps, (False,) * len(benchmark.milestones)).reached_at)[0].tolist()


def _random_walk(state, steps: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    walk = [state]
    for t in range(steps):
        walk.append(step(walk[-1], int(rng.integers(0, 43)), seed=seed * 1000 + t))
    return walk


@pytest.mark.parametrize("name", sorted(b.BENCHMARKS))
def test_what_a_solvers_state_conditions_reach_the_scorer_counts(base, name):
    """The planner is told a milestone is reached once its state holds: wherever that is so
    (in order), the scorer has counted it too, no later."""
    benchmark = b.BENCHMARKS[name]
    ready = _inv(_prepared(base), pickaxe=2, torches=4, arrows=2, sapling=1)
    walks = [
        _random_walk(_prepared(base), 60, seed=1),
        _random_walk(_level(ready, 1), 40, seed=2),
        [ready, _level(ready, 1), _killed(_level(ready, 1), 1, 8), _level(ready, 2), _inv(_level(ready, 2), torches=3)],
    ]
    for walk in walks:
        believed, counted = _state_tracked(benchmark, walk), _reached(benchmark, walk)
        for j, (belief, count) in enumerate(zip(believed, counted, strict=True)):
            assert belief == -1 or 0 < count <= belief, (benchmark.milestones[j].name, believed, counted)


def test_coverage_maps_milestones_to_the_skills_that_achieve_them():
    from codesharp.evaluation.matching import cover
    from codesharp.sharp.library import LIBRARY

    skills = [{"name": k.name, "success_condition": k.success_condition, "success_rate": None} for k in LIBRARY]
    crafting = [c.skill for c in cover(b.BENCHMARKS["crafting"].milestones, skills)]
    assert crafting == [
        "CraftWoodPickaxe",
        "CraftStonePickaxe",
        "CraftIronPickaxe",
        "CraftIronSword",
        "CraftIronArmour",
    ]
    navigation = {c.milestone: c.skill for c in cover(b.BENCHMARKS["navigation"].milestones, skills)}
    assert navigation["descend_to_dungeon"] == "DescendLadder"  # level 1, not the mines' ladder (level 2)
    assert navigation["descend_to_sewers"] == "DescendLadderLevel2"
    mines = {c.milestone: c.skill for c in cover(b.BENCHMARKS["mines"].milestones, skills)}
    assert mines["place_torch"] == "PlaceTorchAtEdgeLevel2"  # torches fall; CraftTorch makes them rise
    assert mines["kill_bat"] == "KillBatLevel2" and mines["drink_water"] == "DrinkWaterLevel2"
    assert mines["find_diamond"] is None  # the library's FindDiamond is on the Overworld, the milestone in the Mines
    dungeon = {c.milestone: c.skill for c in cover(b.BENCHMARKS["dungeon"].milestones, skills)}
    assert dungeon["find_potion"] is None and dungeon["ascend_to_overworld"] is None  # no such skill in the library
    assert dungeon["replenish_hunger"] == "EatFood"
    assert dungeon["kill_dungeon_mob"] == "KillEightMobsLevel1"  # eight kills imply the two wanted


def test_a_small_archive_leaves_milestones_uncovered():
    from codesharp.evaluation.matching import cover

    skills = [
        {"name": "MineWood", "success_condition": "cur.inventory.wood > prev.inventory.wood"},
        {"name": "CraftStonePickaxe", "success_condition": "cur.inventory.pickaxe >= 2"},
    ]
    found = [(c.skill, c.score > 0) for c in cover(b.BENCHMARKS["crafting"].milestones, skills)]
    # a stone pickaxe implies a wooden one (pickaxe >= 2 is a higher floor than >= 1), not an iron one
    assert found == [
        ("CraftStonePickaxe", True),
        ("CraftStonePickaxe", True),
        (None, False),
        (None, False),
        (None, False),
    ]
