"""Synthetic archives for benchmarks: the skill library first, then variants of its skills
with other thresholds, blocks, mobs and prerequisites (realistic code, any size)."""

import random

from codesharp.sharp.library import CATEGORIES, LIBRARY, library_sources, ordered_for_archive
from codesharp.sharp.skill import ConditionSpec, SkillSpec

_VARIANT_CONDITIONS = (
    "cur.inventory.wood >= {n}",
    "cur.inventory.stone >= {n}",
    "cur.inventory.coal >= {n}",
    "cur.inventory.iron >= {n}",
    "cur.inventory.torches >= {n}",
    "cur.inventory.arrows >= {n}",
    "is_near_block(cur, BlockType.{block}.value, radius={r})",
    "exists_local_object(cur, ItemType.{item}.value, radius={r}, check_items=True)",
    "is_near_passive_mob(cur, PassiveMobType.{passive}.value, {r})",
    "is_near_melee_mob(cur, MeleeMobType.{melee}.value, {r})",
    "(cur.player_level == {level}) & (cur.player_food >= {n})",
    "has_recovered_intrinsic(prev, cur, IntrinsicType.{intrinsic})",
    "exists_stationary_object(cur, ItemType.{item}.value)",
)
_VARIANT_SUCCESS = (
    "cur.inventory.{res} > prev.inventory.{res}",
    "(cur.player_level == {level}) & is_near_block(cur, BlockType.{block}.value, radius={r})",
    "was_mob_killed(prev, cur, MobType.MELEE.value, MeleeMobType.{melee}.value)",
    "cur.inventory.{res} >= {n}",
)


def synthetic_archive(size: int, max_depth: int = 8, seed: int = 0) -> list[tuple[int, SkillSpec, str]]:
    """A ``size``-skill archive of realistic skills for benchmarks: the library first,
    then variants with other thresholds, blocks, mobs and prerequisites, each with one to
    five helper-based conditions and prerequisite chains at most ``max_depth`` deep."""
    rng = random.Random(seed)
    specs = list(ordered_for_archive(LIBRARY))[:size]
    depth = {}
    for spec in specs:
        depth[spec.name] = 1 + max((depth[p] for p in spec.prerequisites), default=0)
    words = {
        "block": ["TREE", "STONE", "COAL", "IRON", "WATER", "DIAMOND", "SAND", "CHEST", "FOUNTAIN", "GRASS"],
        "item": ["TORCH", "LADDER_DOWN", "LADDER_UP"],
        "passive": ["COW", "BAT", "SNAIL"],
        "melee": ["ZOMBIE", "GNOME_WARRIOR", "ORC_SOLDIER", "LIZARD"],
        "intrinsic": ["FOOD", "WATER", "ENERGY", "HEALTH"],
        "res": ["wood", "stone", "coal", "iron", "sapling", "torches", "arrows", "diamond"],
    }

    def fill(template: str) -> str:
        return template.format(
            n=rng.randint(1, 9),
            r=rng.randint(1, 4),
            level=rng.randint(0, 3),
            **{key: rng.choice(values) for key, values in words.items()},
        )

    while len(specs) < size:
        eligible = [s.name for s in specs if depth[s.name] < max_depth]
        conditions = tuple(
            ConditionSpec(fill(rng.choice(_VARIANT_CONDITIONS)), rng.choice(eligible)) for _ in range(rng.randint(1, 5))
        )
        name = f"Variant{len(specs)}"
        specs.append(
            SkillSpec(
                name,
                rng.choice(CATEGORIES),
                f"Benchmark variant {len(specs)}.",
                fill(rng.choice(_VARIANT_SUCCESS)),
                conditions,
            )
        )
        depth[name] = 1 + max(depth[c.prerequisite] for c in conditions)
    return library_sources(specs)
