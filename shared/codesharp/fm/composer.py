"""New skills composed from Craftax's own vocabulary and the current archive: what the
offline proposer's generative mode proposes beside the library's recipes.

Each archived skill's success condition is read for the *facts* it establishes once it
succeeds: near a block or a mob, holding at least n of an item, standing on a level, an
intrinsic at a threshold, a ladder in view, monsters killed on a level. A template states
what a new skill needs before its own behaviour can reach its goal (a tool, materials, a
station, a place, a level); each need becomes a condition whose prerequisite is the
archived skill that establishes it best (the highest success rate, then the fewest
conditions). A template whose needs the archive cannot meet yet is not proposed: the
frontier moves with the archive.

The templates: collect N of a material, craft an item (counts, diamond tools, armour),
place something near a block, find a block, mob or ladder on a level, kill a mob or N
monsters on a level, enter a level with a preparation, climb back up, survive to a
timestep, eat a ripe plant. The state's achievement flags are never read: as in the paper,
the FMs are not shown achievements (:mod:`codesharp.fm.envdesc` removes them), and the
offline stand-in plays by the same rules.
"""

import re
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from functools import cache

from codesharp.fm.retry import failure_key, normalised
from codesharp.sharp.library import (
    CRAFT,
    DOWN_LADDER_CLOSE,
    FIGHT,
    GATHER,
    LIBRARY,
    NAV,
    NEAR_FURNACE,
    NEAR_TABLE,
    SURV,
)
from codesharp.sharp.skill import ConditionSpec, SkillSpec

_LEVEL = re.compile(r"cur\.player_level\s*==\s*(\d)")
LEVEL_NAMES = {0: "Overworld", 1: "Dungeon", 2: "GnomishMines", 3: "Sewers", 4: "Vaults"}
TIERED = frozenset({"pickaxe", "sword"})  # a tier is reached once; a material accumulates


@dataclass(frozen=True)
class Fact:
    """What holds once a skill succeeds: ``kind`` (near, mob, has, level, intrinsic, ladder,
    kills), its ``subject`` (a block, ``class:TYPE`` of a mob, an item, an intrinsic, up or
    down), an ``amount`` (count, threshold) and the ``level`` it holds on (None: any)."""

    kind: str
    subject: str = ""
    amount: int = 0
    level: int | None = None

    def meets(self, need: "Fact") -> bool:
        if (self.kind, self.subject) != (need.kind, need.subject):
            return False
        if self.kind == "level":
            return self.level == need.level
        if need.level is not None and self.level not in (None, need.level):
            return False
        if self.kind == "has" and self.subject not in TIERED:
            return True  # repeating a skill that gains the material reaches any count
        return self.amount >= need.amount


def facts_of(success: str) -> frozenset[Fact]:
    """The facts a success condition establishes; none for a disjunction or a negation,
    where which part holds is unknown."""
    if re.search(r"[|~]|\bor\b|\bnot\b", success):
        return frozenset()
    levels = {int(m) for m in _LEVEL.findall(success)}
    if len(levels) > 1:
        return frozenset()
    level = next(iter(levels), None)
    found = {Fact("level", level=level)} if level is not None else set()
    found |= {Fact("near", b, level=level) for b in re.findall(r"is_near_block\(cur, BlockType\.(\w+)\.value", success)}
    found |= {
        Fact("mob", f"{c}:{t}", level=level)
        for c, t in re.findall(r"is_near_(passive|melee|ranged)_mob\(cur, \w+MobType\.(\w+)\.value", success)
    }
    found |= {Fact("has", item, int(n)) for item, n in re.findall(r"cur\.inventory\.(\w+)\s*>=\s*(\d+)", success)}
    found |= {
        Fact("has", item, 1) for item in re.findall(r"cur\.inventory\.(\w+)\s*>\s*prev\.inventory\.\1\b", success)
    }
    found |= {
        Fact("intrinsic", f, int(n), level)
        for f, n in re.findall(r"cur\.player_(food|drink|energy|health)\s*>=\s*(\d+)", success)
    }
    found |= {
        Fact("kills", "", int(n), int(at))
        for at, n in re.findall(r"cur\.monsters_killed\[(\d)\]\s*>=\s*(\d+)", success)
    }
    for direction in ("down", "up"):
        if f"ItemType.LADDER_{direction.upper()}.value" in success:
            found.add(Fact("ladder", direction, level=level))
    return frozenset(found)


@dataclass(frozen=True)
class Need:
    """A condition of a composed skill: ``condition`` must hold before the skill acts, and
    the prerequisite is an archived skill whose success meets every one of ``facts``.
    An ``optional`` need with no such skill is left out instead of holding the skill back."""

    condition: str
    facts: tuple[Fact, ...]
    optional: bool = False


def _on(level: int) -> str:
    return f"(cur.player_level == {level})"


def _scoped(level: int | None, condition: str) -> str:
    return condition if not level else f"{_on(level)} & {condition}"


def near(block: str, level: int | None = None) -> Need:
    """The need to stand near a ``block`` (on ``level``, if given)."""
    return Need(_scoped(level, f"is_near_block(cur, BlockType.{block}.value)"), (Fact("near", block, level=level),))


def has(item: str, amount: int) -> Need:
    """The need to hold at least ``amount`` of inventory ``item``."""
    return Need(f"cur.inventory.{item} >= {amount}", (Fact("has", item, amount),))


def on_level(level: int) -> Need:
    """The need to be on floor ``level``."""
    return Need(f"cur.player_level == {level}", (Fact("level", level=level),))


def near_mob(kind: str, mob: str, level: int) -> Need:
    """The (optional) need to be within 2 cells of a ``kind`` (melee, ranged, passive) mob
    of type ``mob`` on floor ``level``."""
    condition = f"is_near_{kind}_mob(cur, {kind.title()}MobType.{mob}.value, 2)"
    return Need(_scoped(level, condition), (Fact("mob", f"{kind}:{mob}", level=level),), optional=True)


def intrinsic(field: str, threshold: int) -> Need:
    """The need for the player's ``field`` (health, food, drink, energy) to be at least
    ``threshold``."""
    return Need(f"cur.player_{field} >= {threshold}", (Fact("intrinsic", field, threshold),))


AT_TABLE = Need(NEAR_TABLE, (Fact("near", "CRAFTING_TABLE"),))
AT_TABLE_AND_FURNACE = Need(f"{NEAR_TABLE} & {NEAR_FURNACE}", (Fact("near", "CRAFTING_TABLE"), Fact("near", "FURNACE")))


@dataclass(frozen=True)
class Composition:
    """A template instance: what the skill is, its success condition and its needs, in
    order; ``after``: facts some archived skill must establish first (collecting three wood
    comes after mining one), which gate the proposal without becoming conditions."""

    name: str
    category: str
    description: str
    success_condition: str
    needs: tuple[Need, ...] = ()
    after: tuple[Fact, ...] = ()


def _title(word: str) -> str:
    return "".join(part.title() for part in word.split("_"))


# Materials: (block it is mined from, pickaxe tier it needs, counts to collect).
MATERIALS = {
    "wood": ("TREE", 0, (2, 3, 5)),
    "sapling": ("GRASS", 0, (2, 3)),
    "stone": ("STONE", 1, (2, 3, 5)),
    "coal": ("COAL", 1, (2, 3, 5)),
    "iron": ("IRON", 2, (2, 3)),
    "diamond": ("DIAMOND", 3, (2, 3)),
    "sapphire": ("SAPPHIRE", 3, (2,)),
    "ruby": ("RUBY", 3, (2,)),
}
# Crafts the library does not hold: (name, what it makes, success condition, materials per
# craft, station, what the archive must make first).
RECIPES = (
    (
        "CraftDiamondPickaxe",
        "a diamond pickaxe",
        "cur.inventory.pickaxe >= 4",
        {"wood": 1, "diamond": 3},
        AT_TABLE,
        Fact("has", "pickaxe", 3),
    ),
    (
        "CraftDiamondSword",
        "a diamond sword",
        "cur.inventory.sword >= 4",
        {"wood": 1, "diamond": 2},
        AT_TABLE,
        Fact("has", "sword", 3),
    ),
    (
        "CraftDiamondArmour",
        "a piece of diamond armour",
        "jnp.any(cur.inventory.armour >= 2)",
        {"diamond": 3},
        AT_TABLE_AND_FURNACE,
        Fact("has", "armour", 1),
    ),
    (
        "Craft4Arrows",
        "4 arrows",
        "cur.inventory.arrows >= 4",
        {"wood": 1, "stone": 1},
        AT_TABLE,
        Fact("has", "arrows", 1),
    ),
    (
        "Craft8Arrows",
        "8 arrows",
        "cur.inventory.arrows >= 8",
        {"wood": 1, "stone": 1},
        AT_TABLE,
        Fact("has", "arrows", 1),
    ),
    (
        "Craft8Torches",
        "8 torches",
        "cur.inventory.torches >= 8",
        {"wood": 1, "coal": 1},
        AT_TABLE,
        Fact("has", "torches", 1),
    ),
    (
        "Craft12Torches",
        "12 torches",
        "cur.inventory.torches >= 12",
        {"wood": 1, "coal": 1},
        AT_TABLE,
        Fact("has", "torches", 1),
    ),
)
# What can be placed: (what placing it uses, the condition that it is beside the player, other needs).
PLACEABLE = {
    "CraftingTable": (("wood", 2), "is_near_block(cur, BlockType.CRAFTING_TABLE.value, 1)", ()),
    "Furnace": (("stone", 1), NEAR_FURNACE, (AT_TABLE,)),
    "Torch": (("torches", 1), "exists_local_object(cur, ItemType.TORCH.value, radius=1, check_items=True)", ()),
    "Plant": (("sapling", 1), "is_near_block(cur, BlockType.PLANT.value, 1)", ()),
}
PLACES = ("WATER", "TREE", "STONE", "COAL", "IRON")
# Mobs: (class, type, level, sword tier worth having).
MOBS = (
    ("melee", "ZOMBIE", 0, 1),
    ("ranged", "SKELETON", 0, 1),
    ("passive", "COW", 0, 0),
    ("melee", "ORC_SOLDIER", 1, 1),
    ("ranged", "ORC_MAGE", 1, 1),
    ("passive", "SNAIL", 1, 0),
    ("melee", "GNOME_WARRIOR", 2, 2),
    ("ranged", "GNOME_ARCHER", 2, 2),
    ("passive", "BAT", 2, 0),
    ("melee", "LIZARD", 3, 2),
    ("ranged", "KOBOLD", 3, 2),
    ("passive", "SNAIL", 3, 0),
    ("melee", "KNIGHT", 4, 3),
    ("ranged", "ARCHER", 4, 3),
)
SWORD_FOR_LEVEL = {0: 1, 1: 1, 2: 2, 3: 2, 4: 3}
BLOCKS_BY_LEVEL = {
    0: ("SAND", "LAVA", "COAL", "IRON", "DIAMOND"),
    1: ("CHEST", "FOUNTAIN"),
    2: ("COAL", "IRON", "DIAMOND", "LAVA", "SAPPHIRE", "RUBY", "WATER"),
    3: ("WATER", "LAVA"),
}
PREPARATIONS = (
    ("Sword", has("sword", 1)),
    ("StoneSword", has("sword", 2)),
    ("Torches", has("torches", 4)),
    ("StonePickaxe", has("pickaxe", 2)),
)


def _level_suffix(level: int) -> str:
    return f"Level{level}" if level else ""


def collections() -> Iterator[Composition]:
    """Skills that collect n of a material (for each count the material lists), with the
    tool and the block it is mined from as needs."""
    for item, (block, tier, counts) in MATERIALS.items():
        tool = (has("pickaxe", tier),) if tier else ()
        source = (near(block),) if block != "GRASS" else ()  # grass is all around the overworld
        for n in counts:
            yield Composition(
                f"Collect{n}{_title(item)}",
                GATHER,
                f"Collect {n} {item}, mined from {block.lower()}.",
                f"cur.inventory.{item} >= {n}",
                (*tool, *source),
                after=(Fact("has", item, 1),),
            )


def crafts() -> Iterator[Composition]:
    """Skills that craft each recipe's item, with its materials and station as needs."""
    for name, made, success, materials, station, first in RECIPES:
        needs = tuple(has(item, amount) for item, amount in materials.items())
        used = ", ".join(f"{amount} {item}" for item, amount in materials.items())
        yield Composition(name, CRAFT, f"Craft {made} ({used} a craft).", success, (*needs, station), after=(first,))


def placements() -> Iterator[Composition]:
    """Skills that place a table, furnace, plant or torch within reach of a block, with what
    placing it takes as needs."""
    for what, ((item, amount), beside, others) in PLACEABLE.items():
        for place in PLACES:
            yield Composition(
                f"Place{what}Near{_title(place)}",
                CRAFT if what in ("CraftingTable", "Furnace") else SURV,
                f"Place a {what.lower()} within reach of {place.lower()}.",
                f"{beside} & is_near_block(cur, BlockType.{place}.value)",
                (has(item, amount), *others, near(place)),
                after=tuple(facts_of(beside)),
            )


def findings() -> Iterator[Composition]:
    """Skills that find each block and each mob on its floor, and each floor's up ladder,
    with being on that floor as the need."""
    for level, blocks in BLOCKS_BY_LEVEL.items():
        for block in blocks:
            yield Composition(
                f"Find{_title(block)}{_level_suffix(level)}",
                NAV,
                f"Explore the {LEVEL_NAMES[level].lower()} until {block.lower()} is within 2 blocks.",
                f"{_on(level)} & is_near_block(cur, BlockType.{block}.value)",
                (on_level(level),) if level else (),
            )
    for kind, mob, level, _ in MOBS:
        yield Composition(
            f"Find{_title(mob)}{_level_suffix(level)}",
            NAV,
            f"Explore the {LEVEL_NAMES[level].lower()} until a {mob.lower()} is within 2 blocks.",
            f"{_on(level)} & is_near_{kind}_mob(cur, {kind.title()}MobType.{mob}.value, 2)",
            (on_level(level),) if level else (),
        )
    for level in (1, 2, 3):
        yield Composition(
            f"FindUpLadderLevel{level}",
            NAV,
            f"Find the up ladder of the {LEVEL_NAMES[level].lower()}.",
            f"{_on(level)} & exists_ladder_object(cur, ItemType.LADDER_UP.value)",
            (on_level(level),),
        )
        yield Composition(
            f"FindLadderDownLevel{level}",
            NAV,
            f"Find the down ladder of the {LEVEL_NAMES[level].lower()}.",
            f"{_on(level)} & {DOWN_LADDER_CLOSE}",
            (on_level(level),),
        )


def fights() -> Iterator[Composition]:
    """Skills that kill each mob type, with the sword tier it takes and its floor as needs."""
    for kind, mob, level, tier in MOBS:
        sword = (has("sword", tier),) if tier else ()
        reach = (on_level(level),) if level else ()
        yield Composition(
            f"Kill{_title(mob)}{_level_suffix(level)}",
            FIGHT,
            f"Defeat a {mob.lower()} in the {LEVEL_NAMES[level].lower()}.",
            f"{_on(level)} & was_mob_killed(prev, cur, MobType.{kind.upper()}.value, "
            f"{kind.title()}MobType.{mob}.value)",
            (*sword, *reach, near_mob(kind, mob, level)),
        )
    for level in (0, 1, 2, 3):
        for n in (2, 4, 8):
            yield Composition(
                f"Kill{n}MobsLevel{level}",
                FIGHT,
                f"Defeat {n} monsters in the {LEVEL_NAMES[level].lower()}.",
                f"{_on(level)} & (cur.monsters_killed[{level}] >= {n})",
                (has("sword", SWORD_FOR_LEVEL[level]), *((on_level(level),) if level else ())),
            )


def journeys() -> Iterator[Composition]:
    """Enter a level with a preparation, go down from a level, climb back up."""
    for level in (1, 2, 3):
        for what, prepared in PREPARATIONS:
            yield Composition(
                f"Enter{LEVEL_NAMES[level]}With{what}",
                NAV,
                f"Reach the {LEVEL_NAMES[level].lower()} holding {prepared.condition.split('.')[-1]}.",
                f"{_on(level)} & ({prepared.condition})",
                (prepared, on_level(level)),
            )
        yield Composition(
            f"ReturnFrom{LEVEL_NAMES[level]}",
            NAV,
            f"Climb the up ladder from the {LEVEL_NAMES[level].lower()} back to level {level - 1}.",
            f"{_on(level - 1)} & (prev.player_level == {level})",
            (
                on_level(level),
                Need(
                    f"{_on(level)} & exists_ladder_object(cur, ItemType.LADDER_UP.value)",
                    (Fact("ladder", "up", level=level),),
                ),
            ),
        )
    for level in (1, 2, 3):
        down = level + 1
        unblocked = Need(
            f"({_on(level)} & (cur.monsters_killed[{level}] >= 8)) | (cur.player_level >= {down})",
            (Fact("kills", "", 8, level),),
        )
        ladder = Need(
            f"({_on(level)} & {DOWN_LADDER_CLOSE}) | (cur.player_level >= {down})",
            (Fact("ladder", "down", level=level),),
        )
        yield Composition(
            f"DescendTo{LEVEL_NAMES[down]}",
            NAV,
            f"Take the down ladder of level {level} to level {down}.",
            f"cur.player_level == {down}",
            (unblocked, ladder),
        )


def survival() -> Iterator[Composition]:
    """Skills that survive until step 100, 300 and 1,000."""
    for step in (100, 300, 1000):
        yield Composition(
            f"SurviveUntilStep{step}",
            SURV,
            f"Stay alive and fed until timestep {step}.",
            f"(cur.timestep >= {step}) & (cur.player_health >= 3)",
            (intrinsic("food", 4), intrinsic("drink", 4), intrinsic("energy", 3)),
        )
    yield Composition(
        "EatRipePlant",
        SURV,
        "Eat a ripe plant grown from a sapling.",
        "is_near_block(prev, BlockType.RIPE_PLANT.value, 1) & (cur.player_food > prev.player_food)",
        (Need("is_near_block(cur, BlockType.PLANT.value, 1)", (Fact("near", "PLANT"),)),),
    )


@cache
def compositions() -> tuple[Composition, ...]:
    """Every template instance whose name and success condition the library does not hold."""
    names = {spec.name for spec in LIBRARY}
    successes = {normalised(spec.success_condition) for spec in LIBRARY}
    every = [*collections(), *crafts(), *placements(), *findings(), *fights(), *journeys(), *survival()]
    return tuple(c for c in every if c.name not in names and normalised(c.success_condition) not in successes)


@dataclass(frozen=True)
class Provider:
    """An archive skill as what its success establishes (its facts), with what ranks it
    among skills that provide the same: its level, success rate, conditions and index."""

    name: str
    facts: frozenset[Fact]
    level: int
    rate: float
    conditions: int
    index: int


def providers(archive: Sequence[dict]) -> list[Provider]:
    """The archive's skills (summaries) as what their success establishes, best first:
    the shallowest level, then the highest success rate, then the fewest conditions."""
    found = [
        Provider(
            s["name"],
            facts_of(s["success_condition"]),
            named_level(s),
            0.25 if s.get("success_rate") is None else float(s["success_rate"]),
            len(s["conditions"]),
            s["index"],
        )
        for s in archive
    ]
    return sorted(found, key=lambda p: (p.level, -p.rate, p.conditions, p.index))


def resolve(composition: Composition, archived: Sequence[Provider]) -> SkillSpec | None:
    """The skill with each need's prerequisite the first of ``archived`` that meets it; None
    when a need that is not optional has no skill that meets it."""
    if not all(any(f.meets(gate) for p in archived for f in p.facts) for gate in composition.after):
        return None
    conditions = []
    for need in composition.needs:
        match = next((p for p in archived if all(any(f.meets(n) for f in p.facts) for n in need.facts)), None)
        if match is None:
            if need.optional:
                continue
            return None
        conditions.append(ConditionSpec(need.condition, match.name))
    return SkillSpec(
        composition.name,
        composition.category,
        composition.description,
        composition.success_condition,
        tuple(conditions),
    )


def composed_frontier(archive: Sequence[dict], blocked: Collection[str] = ()) -> list[SkillSpec]:
    """The compositions the archive can support now, apart from what it holds (by name or
    success condition) and the failed proposals not to be repeated yet (``blocked``: their
    :func:`~codesharp.fm.retry.failure_key`)."""
    archived = providers(archive)
    taken = {s["name"] for s in archive}
    successes = {normalised(s["success_condition"]) for s in archive}
    found = []
    for composition in compositions():
        if composition.name in taken or normalised(composition.success_condition) in successes:
            continue
        if failure_key(composition.name, composition.success_condition) in blocked:
            continue
        spec = resolve(composition, archived)
        if spec is not None:
            found.append(spec)
    return found


def named_level(spec_or_summary) -> int:
    """The deepest level a skill's success condition or conditions name (0 if none)."""
    if isinstance(spec_or_summary, dict):
        texts = [spec_or_summary["success_condition"], *(c["condition"] for c in spec_or_summary["conditions"])]
    else:
        texts = [spec_or_summary.success_condition, *(c.condition for c in spec_or_summary.conditions)]
    return max((int(m) for text in texts for m in re.findall(r"player_level\s*[=>]=\s*(\d)", text)), default=0)
