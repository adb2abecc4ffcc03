"""The four benchmarks of the paper's Appendix B, as ordered milestones.

A milestone is a predicate on one transition ``(prev, cur)`` of unbatched Craftax
``EnvState``s, written as a JAX expression over the SHARP helpers (the same language skill
conditions use, so planners can read it and tests can run it). Milestones count only in
order (:mod:`codesharp.evaluation.scoring`), and each is one of three kinds:

- an *accomplishment* (an item crafted or collected: inventory the player holds) latches
  from the first step its predicate holds, as Craftax's achievement flags do: a torch made
  while preparing counts once the milestones before it are reached;
- an *event* (eat, drink, kill, place, find: something that happens, or a sighting) counts
  only at a step at or after the previous milestone at which its predicate holds: food
  eaten before the ascent is not the Dungeon's ``replenish_hunger``;
- a *move* between levels (descend, ascend) counts as an event does: being on the level
  then, or the climb itself.

``state`` is, for each milestone, the condition a policy-in-code tests for it ("do X
unless this holds"): whenever it holds at or after the previous milestone, the scorer
counts the milestone too (for inventories that start at 0, "at least one" is "obtained").

Where Appendix B and the paper's solvers (Appendix G) leave room, we read them so: torches
and arrows count once in the inventory (crafted, or looted from a chest below the
Overworld), as Craftax itself counts a looted pickaxe as made; "find" is within 2 blocks
(the solvers' radius, ``is_near_block``'s default); drinking, the torch placed and the
diamond belong to the Gnomish Mines (Appendix B: "upon reaching the level ... placing a
torch"); the Dungeon's kill is at least two kills recorded on level 1.
"""

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache

from codesharp.sharp.policy import restricted_namespace

#: The name of the planner's policy-in-code, the same for every benchmark (it is embedded
#: as the goal of the agent while the solver itself is the active skill).
SOLVER_NAME = "BenchmarkSolver"

ACCOMPLISHMENT = "accomplishment"
EVENT = "event"
MOVE = "move"
KINDS = (ACCOMPLISHMENT, EVENT, MOVE)


@dataclass(frozen=True)
class Milestone:
    """One milestone of a benchmark: how it is detected in a transition, what a solver tests
    for it, and how it is counted."""

    name: str
    description: str
    predicate: str
    """JAX expression over ``prev``/``cur`` that marks the milestone as reached."""
    state: str
    """The condition a solver tests for it; the scorer counts the milestone whenever it holds."""
    kind: str = ACCOMPLISHMENT
    """``accomplishment`` (latched from its first occurrence), ``event`` or ``move`` (between
    levels; both count only at or after the previous milestone)."""

    @property
    def latches(self) -> bool:
        """Whether the milestone counts from its first occurrence on (an accomplishment)."""
        return self.kind == ACCOMPLISHMENT


@dataclass(frozen=True)
class Benchmark:
    """A benchmark (paper §3.2): its scenario for the planner and its ordered milestones."""

    name: str
    description: str
    """What the planner reads: the scenario in our words, from the paper's Appendix B."""
    milestones: tuple[Milestone, ...]

    @property
    def milestone_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.milestones)

    @property
    def latches(self) -> tuple[bool, ...]:
        """Per milestone, whether it latches (see :attr:`Milestone.latches`)."""
        return tuple(m.latches for m in self.milestones)

    @property
    def digest(self) -> str:
        """A short hash of what is scored (each milestone's name, predicate and kind): an
        evaluation's record key changes with it, so a benchmark scored anew is recorded anew."""
        scored = [(m.name, m.predicate, m.kind) for m in self.milestones]
        return hashlib.sha256(json.dumps(scored).encode()).hexdigest()[:12]

    def planner_text(self) -> str:
        """The description and the numbered milestones with their exact predicates and kinds."""
        lines = [
            f"{i}. {m.name}: {m.description} (reached when: {m.predicate}; {_COUNTS[m.kind]})"
            for i, m in enumerate(self.milestones, start=1)
        ]
        return (
            f"{self.description}\n\nMilestones, to be reached in this order (an accomplishment done early "
            "counts once the milestones before it are reached; an event or a move must happen after them):\n"
            + "\n".join(lines)
        )


_COUNTS = {
    ACCOMPLISHMENT: "an accomplishment: counts from the first step this holds",
    EVENT: "an event: counts only at or after the previous milestone",
    MOVE: "a move: counts only at or after the previous milestone",
}


def _m(name: str, description: str, predicate: str, state: str | None = None, kind: str = ACCOMPLISHMENT) -> Milestone:
    return Milestone(name, description, predicate, state or predicate, kind)


def _in(level: int) -> str:
    return f"(cur.player_level == {level})"


WOOD_PICKAXE = _m("craft_wood_pickaxe", "a wooden pickaxe is in the inventory", "cur.inventory.pickaxe >= 1")
STONE_PICKAXE = _m(
    "craft_stone_pickaxe", "a stone (or better) pickaxe is in the inventory", "cur.inventory.pickaxe >= 2"
)
IRON_PICKAXE = _m("craft_iron_pickaxe", "an iron (or better) pickaxe is in the inventory", "cur.inventory.pickaxe >= 3")
IRON_SWORD = _m("craft_iron_sword", "an iron (or better) sword is in the inventory", "cur.inventory.sword >= 3")
IRON_ARMOUR = _m(
    "craft_iron_armour", "a piece of iron (or better) armour is worn", "jnp.any(cur.inventory.armour >= 1)"
)
STONE_SWORD = _m("craft_stone_sword", "a stone (or better) sword is in the inventory", "cur.inventory.sword >= 2")
TORCHES = _m(
    "craft_torches",
    "torches were made (wood and coal at a crafting table) and are in the inventory",
    "cur.inventory.torches >= 1",
)
ARROWS = _m(
    "craft_arrows",
    "arrows were made (wood and stone at a crafting table) and are in the inventory",
    "cur.inventory.arrows >= 1",
)
SAPLING = _m("collect_sapling", "a sapling was collected from grass", "cur.inventory.sapling >= 1")
DUNGEON = _m(
    "descend_to_dungeon", "the player is in the Dungeon (level 1) or deeper", "cur.player_level >= 1", kind=MOVE
)
KILL_8_DUNGEON = _m(
    "kill_8_dungeon_monsters",
    "eight monsters were killed in the Dungeon (its ladder down opens)",
    "cur.monsters_killed[1] >= 8",
    kind=EVENT,
)
MINES = _m(
    "descend_to_gnomish_mines",
    "the player is in the Gnomish Mines (level 2) or deeper",
    "cur.player_level >= 2",
    kind=MOVE,
)
KILL_8_MINES = _m(
    "kill_8_gnomish_mines_monsters",
    "eight monsters were killed in the Gnomish Mines",
    "cur.monsters_killed[2] >= 8",
    kind=EVENT,
)
SEWERS = _m("descend_to_sewers", "the player is in the Sewers (level 3) or deeper", "cur.player_level >= 3", kind=MOVE)
ENCHANTMENT_TABLE = _m(
    "find_enchantment_table",
    "an enchantment table (the Sewers' are ice tables) is within 2 blocks, in the Sewers",
    f"{_in(3)} & is_near_block(cur, BlockType.ENCHANTMENT_TABLE_ICE.value, 2)",
    kind=EVENT,
)
POTION = _m("find_potion", "a potion (looted from a chest) is in the inventory", "jnp.any(cur.inventory.potions >= 1)")
KILL_DUNGEON_MOB = _m(
    "kill_dungeon_mob", "at least two monsters were killed in the Dungeon", "cur.monsters_killed[1] >= 2", kind=EVENT
)
OVERWORLD = _m(
    "ascend_to_overworld",
    "the player climbed from the Dungeon back to the Overworld in this step",
    "(prev.player_level == 1) & (cur.player_level == 0)",
    "cur.player_level == 0",
    kind=MOVE,
)
HUNGER = _m(
    "replenish_hunger",
    "food rose in this step (eating a cow, a plant or a snail)",
    "has_eaten_food(prev, cur)",
    kind=EVENT,
)
PLACE_TORCH = _m(
    "place_torch",
    "a torch was placed in the Gnomish Mines in this step (placing is a torch's only use)",
    f"{_in(2)} & (cur.inventory.torches < prev.inventory.torches)",
    kind=EVENT,
)
KILL_BAT = _m(
    "kill_bat",
    "a bat (found only in the Mines and below) was killed in this step",
    "was_mob_killed(prev, cur, MobType.PASSIVE.value, PassiveMobType.BAT.value)",
    kind=EVENT,
)
DRINK = _m(
    "drink_water",
    "thirst was replenished in the Gnomish Mines in this step",
    f"{_in(2)} & has_recovered_intrinsic(prev, cur, IntrinsicType.WATER)",
    kind=EVENT,
)
DIAMOND = _m(
    "find_diamond",
    "a diamond is within 2 blocks of the player in the Gnomish Mines",
    f"{_in(2)} & is_near_block(cur, BlockType.DIAMOND.value, 2)",
    kind=EVENT,
)

BENCHMARKS: dict[str, Benchmark] = {
    "navigation": Benchmark(
        "navigation",
        "Navigate down through the first levels of Craftax to the Sewers. Find the Overworld's ladder down and "
        "descend to the Dungeon; there, kill eight hostile monsters, which unlocks its ladder down, find that "
        "ladder and descend to the Gnomish Mines. The Mines are dark except where torches are placed (their "
        "ingredients, wood and coal, are found on the levels above, so plan ahead); kill eight monsters there to "
        "unlock the ladder to the Sewers and descend. In the Sewers water often blocks the way (placing a block "
        "displaces it). The task ends when an enchantment table is found in the Sewers.",
        (DUNGEON, KILL_8_DUNGEON, MINES, KILL_8_MINES, SEWERS, ENCHANTMENT_TABLE),
    ),
    "crafting": Benchmark(
        "crafting",
        "Craft the iron tools and armour, all possible on the Overworld. First a wooden pickaxe (three wood in "
        "all: a crafting table and the pickaxe), then a stone pickaxe (stone mined with the wooden pickaxe, plus "
        "wood), then an iron pickaxe (a furnace next to a crafting table, coal, and iron mined with the stone "
        "pickaxe), then an iron sword (the same ingredients again), and finally iron armour (a furnace next to a "
        "table, three coal and three iron). Resources must be found by exploring, and each tool takes several "
        "crafting steps.",
        (WOOD_PICKAXE, STONE_PICKAXE, IRON_PICKAXE, IRON_SWORD, IRON_ARMOUR),
    ),
    "dungeon": Benchmark(
        "dungeon",
        "Prepare on the Overworld, then complete tasks in the Dungeon. Craft a wooden pickaxe, a stone pickaxe "
        "and a stone sword; craft torches and arrows; collect a sapling from grass. Then descend to the Dungeon, "
        "open its chests until one gives a potion, and kill at least two monsters there. Then find the ladder up "
        "and ascend back to the Overworld, and finally replenish food (eat a cow or a ripe plant).",
        (
            WOOD_PICKAXE,
            STONE_PICKAXE,
            STONE_SWORD,
            TORCHES,
            ARROWS,
            SAPLING,
            DUNGEON,
            POTION,
            KILL_DUNGEON_MOB,
            OVERWORLD,
            HUNGER,
        ),
    ),
    "mines": Benchmark(
        "mines",
        "Reach the Gnomish Mines, survive there and find a diamond. On the Overworld craft a wooden pickaxe, a "
        "stone pickaxe and torches, then find the ladder down and descend to the Dungeon. Kill eight monsters "
        "there to unlock the passage and descend to the Gnomish Mines. There, place a torch (the level is dark), "
        "kill a bat for food, find water and drink, and finally find a diamond (rare: about 0.5 % of the Mines' "
        "blocks), lighting the way with torches.",
        (WOOD_PICKAXE, STONE_PICKAXE, TORCHES, DUNGEON, KILL_8_DUNGEON, MINES, PLACE_TORCH, KILL_BAT, DRINK, DIAMOND),
    ),
}


class UnknownBenchmark(ValueError):
    """A benchmark name that is neither one of :data:`BENCHMARKS` nor one of a file's."""


def select(names: str | None, extra: Sequence[Benchmark] = ()) -> list[Benchmark]:
    """Benchmarks from a comma-separated list of the paper's and ``extra``'s names (None or
    empty: ``extra`` if given, else all four, in order)."""
    pool = {**BENCHMARKS, **{b.name: b for b in extra}}
    if not names:
        return list(extra) or list(BENCHMARKS.values())
    chosen = [n.strip().lower() for n in names.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in pool]
    if unknown:
        raise UnknownBenchmark(f"unknown benchmark(s) {unknown}; choose from {list(pool)}")
    return [pool[n] for n in dict.fromkeys(chosen)]


@cache
def predicate(expression: str) -> Callable:
    """``expression`` as a function of ``(prev, cur)`` (our own, trusted code), in the
    namespace skill code runs in."""

    return eval(compile(f"lambda prev, cur: {expression}", "<milestone>", "eval"), restricted_namespace())  # noqa: S307


def milestone_flags(benchmark: Benchmark) -> Callable:
    """``flags(prev, cur) -> bool[M]``: every milestone's predicate on one transition."""
    import jax.numpy as jnp

    fns = [predicate(m.predicate) for m in benchmark.milestones]

    def flags(prev, cur):
        return jnp.stack([jnp.asarray(fn(prev, cur), bool).reshape(()) for fn in fns])

    return flags
