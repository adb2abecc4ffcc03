"""Skills in declarative form: the seed archive (paper §3) and a library modelled on the
archive the paper discovered (Section K), written for our helper library.

Conditions and success conditions are JAX expressions over ``prev`` and ``cur`` (use
``&``, ``|``, ``~`` or ``jnp.logical_*``; Python's ``and``/``or``/``not`` do not trace).
"""

from collections.abc import Sequence

from codesharp.sharp.skill import ConditionSpec, SkillSpec

NAV, SURV, GATHER, CRAFT, FIGHT = "Navigation", "Survival", "Resource Gathering", "Crafting", "Fighting"
CATEGORIES = (NAV, SURV, GATHER, CRAFT, FIGHT)


def _c(condition: str, prerequisite: str) -> ConditionSpec:
    return ConditionSpec(condition, prerequisite)


def _on(level: int) -> str:
    return f"(cur.player_level == {level})"


FULL_DRINK = "(cur.player_drink >= 7 + 2 * cur.player_dexterity)"
FULL_FOOD = "(cur.player_food >= 7 + 2 * cur.player_dexterity)"
FULL_ENERGY = "(cur.player_energy >= 7 + 2 * cur.player_dexterity)"
ON_DOWN_LADDER = (
    "(cur.item_map[cur.player_level, cur.player_position[0], cur.player_position[1]] == ItemType.LADDER_DOWN.value)"
)
# Craftax crafts only with the table (and furnace) on one of the 8 tiles around the player:
# radius 1, or a crafting skill would be active where crafting cannot succeed.
NEAR_TABLE = "is_near_block(cur, BlockType.CRAFTING_TABLE.value, 1)"
NEAR_FURNACE = "is_near_block(cur, BlockType.FURNACE.value, 1)"
LIT = "(cur.light_map[cur.player_level, cur.player_position[0], cur.player_position[1]] >= 0.5)"
DARK = "(cur.light_map[cur.player_level, cur.player_position[0], cur.player_position[1]] < 0.5)"
DOWN_LADDER_CLOSE = "exists_local_object(cur, ItemType.LADDER_DOWN.value, radius=1, check_items=True)"
# A table costs 2 wood and a wooden tool 1: the wood for both is mined before the table is
# placed, so the tool is crafted where the table stands. (Asking only for 1 wood first, the
# agent places the table with 2 and has none left for the tool. The demo agent trained 150
# updates on FindTree -> MineWood -> PlaceCraftingTable -> CraftWoodPickaxe, seeds 0-2,
# crafted in 1, 0 and 0 of 64 fresh worlds of 300 steps that way, against 13, 1 and 0 with
# the wood gathered first: docs/benchmarks.md.)
WOOD_FOR_TABLE_AND_TOOL = f"({NEAR_TABLE}) | (cur.inventory.wood >= 3)"
WOODEN_TOOL = (
    ConditionSpec(WOOD_FOR_TABLE_AND_TOOL, "MineWood"),
    ConditionSpec(NEAR_TABLE, "PlaceCraftingTable"),
    ConditionSpec("cur.inventory.wood >= 1", "MineWood"),
)

SEEDS: tuple[SkillSpec, ...] = (
    SkillSpec("FindTree", NAV, "Explore until a tree is within 2 blocks.", "is_near_block(cur, BlockType.TREE.value)"),
    SkillSpec(
        "FindLake",
        NAV,
        "Explore until water is within 2 blocks, to manage thirst.",
        "is_near_block(cur, BlockType.WATER.value)",
    ),
    SkillSpec(
        "FindCow",
        NAV,
        "Explore the overworld until a cow is within 2 blocks.",
        "is_near_passive_mob(cur, PassiveMobType.COW.value, 2)",
    ),
)

LIBRARY: tuple[SkillSpec, ...] = SEEDS + (
    SkillSpec(
        "DrinkWater",
        SURV,
        "Drink at a water source until thirst is full.",
        FULL_DRINK,
        (_c("is_near_block(cur, BlockType.WATER.value)", "FindLake"),),
    ),
    SkillSpec(
        "MineWood",
        GATHER,
        "Mine a tree to collect wood.",
        "cur.inventory.wood > prev.inventory.wood",
        (_c("is_near_block(cur, BlockType.TREE.value)", "FindTree"),),
    ),
    SkillSpec(
        "KillCow",
        FIGHT,
        "Defeat a cow for food.",
        "was_mob_killed(prev, cur, MobType.PASSIVE.value, PassiveMobType.COW.value)",
        (_c("is_near_passive_mob(cur, PassiveMobType.COW.value, 2)", "FindCow"),),
    ),
    SkillSpec(
        "PlaceCraftingTable",
        CRAFT,
        "Place a crafting table from wood.",
        NEAR_TABLE,
        (_c("cur.inventory.wood >= 2", "MineWood"),),
    ),
    SkillSpec("FindStone", NAV, "Explore until stone is within 2 blocks.", "is_near_block(cur, BlockType.STONE.value)"),
    SkillSpec(
        "CraftWoodPickaxe",
        CRAFT,
        "Craft a wooden pickaxe at a table.",
        "cur.inventory.pickaxe >= 1",
        WOODEN_TOOL,
    ),
    SkillSpec(
        "CraftWoodSword",
        CRAFT,
        "Craft a wooden sword at a table.",
        "cur.inventory.sword >= 1",
        WOODEN_TOOL,
    ),
    SkillSpec(
        "MineStone",
        GATHER,
        "Mine stone with a pickaxe.",
        "cur.inventory.stone > prev.inventory.stone",
        (
            _c("cur.inventory.pickaxe >= 1", "CraftWoodPickaxe"),
            _c("is_near_block(cur, BlockType.STONE.value)", "FindStone"),
        ),
    ),
    SkillSpec(
        "CraftStonePickaxe",
        CRAFT,
        "Craft a stone pickaxe at a table.",
        "cur.inventory.pickaxe >= 2",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.stone >= 1", "MineStone"),
            _c(NEAR_TABLE, "PlaceCraftingTable"),
        ),
    ),
    SkillSpec(
        "FindCoal",
        NAV,
        "Explore the overworld until coal is within 2 blocks.",
        f"{_on(0)} & is_near_block(cur, BlockType.COAL.value)",
        (_c("is_near_block(cur, BlockType.STONE.value)", "FindStone"),),
    ),
    SkillSpec(
        "MineCoal",
        GATHER,
        "Mine coal with a pickaxe.",
        "cur.inventory.coal > prev.inventory.coal",
        (
            _c("cur.inventory.pickaxe >= 1", "CraftWoodPickaxe"),
            _c("is_near_block(cur, BlockType.COAL.value)", "FindCoal"),
        ),
    ),
    SkillSpec(
        "CraftStoneSword",
        CRAFT,
        "Craft a stone sword at a table.",
        "cur.inventory.sword >= 2",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.stone >= 1", "MineStone"),
            _c(NEAR_TABLE, "PlaceCraftingTable"),
        ),
    ),
    SkillSpec(
        "PlaceFurnace",
        CRAFT,
        "Place a furnace from stone.",
        NEAR_FURNACE,
        (_c("cur.inventory.stone >= 1", "MineStone"), _c(NEAR_TABLE, "PlaceCraftingTable")),
    ),
    SkillSpec(
        "CraftTorch",
        CRAFT,
        "Craft torches from wood and coal at a table.",
        "cur.inventory.torches > prev.inventory.torches",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.coal >= 1", "MineCoal"),
            _c(NEAR_TABLE, "PlaceCraftingTable"),
        ),
    ),
    SkillSpec(
        "MineSapling",
        GATHER,
        "Collect a sapling from grass.",
        "cur.inventory.sapling > prev.inventory.sapling",
        (_c(f"{_on(0)} & is_near_block(cur, BlockType.GRASS.value)", "FindTree"),),
    ),
    SkillSpec(
        "EatFood",
        SURV,
        "Eat cows until food is full.",
        f"{_on(0)} & {FULL_FOOD}",
        (_c("is_near_passive_mob(cur, PassiveMobType.COW.value, 2)", "FindCow"),),
    ),
    SkillSpec(
        "CraftArrow",
        CRAFT,
        "Craft arrows from wood and stone at a table.",
        "cur.inventory.arrows > prev.inventory.arrows",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.stone >= 1", "MineStone"),
            _c(NEAR_TABLE, "PlaceCraftingTable"),
        ),
    ),
    SkillSpec(
        "KillZombie",
        FIGHT,
        "Defeat a zombie in the overworld.",
        f"{_on(0)} & was_mob_killed(prev, cur, MobType.MELEE.value, MeleeMobType.ZOMBIE.value)",
        (
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c("is_near_melee_mob(cur, MeleeMobType.ZOMBIE.value, 2)", "FindStone"),
        ),
    ),
    SkillSpec(
        "MineIron",
        GATHER,
        "Mine iron with a stone pickaxe.",
        "cur.inventory.iron > prev.inventory.iron",
        (
            _c("cur.inventory.pickaxe >= 2", "CraftStonePickaxe"),
            _c("is_near_block(cur, BlockType.IRON.value)", "FindIron"),
        ),
    ),
    SkillSpec(
        "KillSkeleton",
        FIGHT,
        "Defeat a skeleton in the overworld caves.",
        f"{_on(0)} & was_mob_killed(prev, cur, MobType.RANGED.value, RangedMobType.SKELETON.value)",
        (
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c(f"{_on(0)} & is_near_ranged_mob(cur, RangedMobType.SKELETON.value, 2)", "FindStone"),
        ),
    ),
    SkillSpec(
        "SleepToFullEnergy",
        SURV,
        "Sleep in a safe spot until energy is full.",
        f"{_on(0)} & {FULL_ENERGY}",
        (
            _c(f"{_on(0)} & {FULL_FOOD}", "EatFood"),
            _c(f"{_on(0)} & {FULL_DRINK}", "DrinkWater"),
            _c("~is_near_melee_mob(cur, MeleeMobType.ZOMBIE.value, 3)", "KillZombie"),
        ),
    ),
    SkillSpec(
        "FindLadderDown",
        NAV,
        "Explore the overworld until the down ladder is adjacent.",
        f"{_on(0)} & {DOWN_LADDER_CLOSE}",
    ),
    SkillSpec(
        "PlaceTorch",
        SURV,
        "Place a torch nearby.",
        "exists_stationary_object(cur, ItemType.TORCH.value)",
        (_c("cur.inventory.torches >= 1", "CraftTorch"),),
    ),
    SkillSpec(
        "StepOntoLadderDown",
        NAV,
        "Stand on the overworld's down ladder.",
        f"{_on(0)} & {ON_DOWN_LADDER}",
        (_c(DOWN_LADDER_CLOSE, "FindLadderDown"),),
    ),
    SkillSpec(
        "FindIron",
        NAV,
        "Explore the overworld until iron is within 2 blocks.",
        f"{_on(0)} & is_near_block(cur, BlockType.IRON.value)",
        (_c(f"{_on(0)} & is_near_block(cur, BlockType.STONE.value)", "FindStone"),),
    ),
    SkillSpec(
        "DescendLadder",
        NAV,
        "Descend from the overworld to the dungeon.",
        "cur.player_level == 1",
        (_c(f"({_on(0)} & {ON_DOWN_LADDER}) | (cur.player_level >= 1)", "StepOntoLadderDown"),),
    ),
    SkillSpec(
        "PlaceFurnaceAdjacent",
        CRAFT,
        "Place a furnace next to a crafting table.",
        f"{NEAR_TABLE} & {NEAR_FURNACE}",
        (_c(NEAR_TABLE, "PlaceCraftingTable"), _c("cur.inventory.stone >= 1", "MineStone")),
    ),
    SkillSpec(
        "CraftIronPickaxe",
        CRAFT,
        "Craft an iron pickaxe at a table next to a furnace.",
        "cur.inventory.pickaxe >= 3",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.stone >= 1", "MineStone"),
            _c("cur.inventory.iron >= 1", "MineIron"),
            _c("cur.inventory.coal >= 1", "MineCoal"),
            _c(f"{NEAR_TABLE} & {NEAR_FURNACE}", "PlaceFurnaceAdjacent"),
        ),
    ),
    SkillSpec(
        "CraftIronSword",
        CRAFT,
        "Craft an iron sword at a table next to a furnace.",
        "cur.inventory.sword >= 3",
        (
            _c("cur.inventory.wood >= 1", "MineWood"),
            _c("cur.inventory.stone >= 1", "MineStone"),
            _c("cur.inventory.iron >= 1", "MineIron"),
            _c("cur.inventory.coal >= 1", "MineCoal"),
            _c(f"{NEAR_TABLE} & {NEAR_FURNACE}", "PlaceFurnaceAdjacent"),
        ),
    ),
    SkillSpec(
        "CraftIronArmour",
        CRAFT,
        "Craft iron armour at a table next to a furnace.",
        "jnp.any(cur.inventory.armour >= 1)",
        (
            _c("cur.inventory.iron >= 3", "MineIron"),
            _c("cur.inventory.coal >= 3", "MineCoal"),
            _c(f"{NEAR_TABLE} & {NEAR_FURNACE}", "PlaceFurnaceAdjacent"),
        ),
    ),
    SkillSpec(
        "FindChestLevel1",
        NAV,
        "Find a chest in the dungeon.",
        f"{_on(1)} & is_near_block(cur, BlockType.CHEST.value)",
        (_c("cur.player_level == 1", "DescendLadder"),),
    ),
    SkillSpec(
        "FindOrcSoldierLevel1",
        NAV,
        "Find an orc soldier in the dungeon.",
        f"{_on(1)} & is_near_melee_mob(cur, MeleeMobType.ORC_SOLDIER.value, 2)",
        (_c("cur.player_level == 1", "DescendLadder"),),
    ),
    SkillSpec(
        "KillOrcSoldier",
        FIGHT,
        "Defeat an orc soldier in the dungeon.",
        f"{_on(1)} & was_mob_killed(prev, cur, MobType.MELEE.value, MeleeMobType.ORC_SOLDIER.value)",
        (
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c("cur.player_level == 1", "DescendLadder"),
            _c(f"{_on(1)} & is_near_melee_mob(cur, MeleeMobType.ORC_SOLDIER.value, 2)", "FindOrcSoldierLevel1"),
        ),
    ),
    SkillSpec(
        "OpenChestForBowLevel1",
        GATHER,
        "Open dungeon chests until a bow drops.",
        f"{_on(1)} & (cur.inventory.bow >= 1)",
        (
            _c("cur.player_level == 1", "DescendLadder"),
            _c(f"{_on(1)} & is_near_block(cur, BlockType.CHEST.value)", "FindChestLevel1"),
        ),
    ),
    SkillSpec(
        "FindFountainLevel1",
        NAV,
        "Find a fountain in the dungeon.",
        f"{_on(1)} & is_near_block(cur, BlockType.FOUNTAIN.value)",
        (_c("cur.player_level == 1", "DescendLadder"),),
    ),
    SkillSpec(
        "FindDungeonTorch",
        NAV,
        "Find a room's corner torch in the dungeon.",
        f"{_on(1)} & exists_stationary_object(cur, ItemType.TORCH.value)",
        (_c("cur.player_level == 1", "DescendLadder"),),
    ),
    SkillSpec(
        "DrinkFromFountainLevel1",
        SURV,
        "Drink from a dungeon fountain until thirst is full.",
        f"{_on(1)} & {FULL_DRINK}",
        (_c(f"{_on(1)} & is_near_block(cur, BlockType.FOUNTAIN.value)", "FindFountainLevel1"),),
    ),
    SkillSpec(
        "FindUpLadderLevel1",
        NAV,
        "Find the dungeon's up ladder.",
        f"{_on(1)} & exists_ladder_object(cur, ItemType.LADDER_UP.value)",
        (_c("cur.player_level == 1", "DescendLadder"),),
    ),
    SkillSpec(
        "KillSnailLevel1",
        FIGHT,
        "Defeat a snail in the dungeon.",
        f"{_on(1)} & was_mob_killed(prev, cur, MobType.PASSIVE.value, PassiveMobType.SNAIL.value)",
        (
            _c("cur.player_level == 1", "DescendLadder"),
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c("is_near_passive_mob(cur, PassiveMobType.SNAIL.value, 2)", "FindFountainLevel1"),
        ),
    ),
    SkillSpec(
        "KillEightMobsLevel1",
        FIGHT,
        "Defeat eight monsters in the dungeon to unlock its down ladder.",
        f"{_on(1)} & (cur.monsters_killed[1] >= 8)",
        (_c("cur.inventory.sword >= 1", "CraftWoodSword"), _c("cur.player_level == 1", "DescendLadder")),
    ),
    SkillSpec(
        "FindLadderDownLevel1",
        NAV,
        "Find the dungeon's down ladder.",
        f"{_on(1)} & {DOWN_LADDER_CLOSE}",
        (
            _c("cur.player_level == 1", "DescendLadder"),
            _c("exists_stationary_object(cur, ItemType.TORCH.value)", "FindDungeonTorch"),
        ),
    ),
    SkillSpec(
        "StepOntoLadderDownLevel1",
        NAV,
        "Stand on the dungeon's down ladder.",
        f"{_on(1)} & {ON_DOWN_LADDER}",
        (_c(f"{_on(1)} & {DOWN_LADDER_CLOSE}", "FindLadderDownLevel1"),),
    ),
    SkillSpec(
        "DescendLadderLevel1",
        NAV,
        "Descend from the dungeon to the gnomish mines.",
        "cur.player_level == 2",
        (
            _c(f"({_on(1)} & (cur.monsters_killed[1] >= 8)) | (cur.player_level >= 2)", "KillEightMobsLevel1"),
            _c(f"({_on(1)} & {ON_DOWN_LADDER}) | (cur.player_level >= 2)", "StepOntoLadderDownLevel1"),
        ),
    ),
    SkillSpec(
        "MoveToEdgeOfLightLevel2",
        NAV,
        "Walk from the mines' lit spawn to where light drops below 0.5.",
        f"{_on(2)} & {DARK}",
        (_c("cur.player_level == 2", "DescendLadderLevel1"),),
    ),
    SkillSpec(
        "PlaceTorchAtEdgeLevel2",
        NAV,
        "Place a torch at the edge of the light in the mines.",
        f"{_on(2)} & (cur.inventory.torches < prev.inventory.torches)",
        (_c(f"{_on(2)} & {DARK}", "MoveToEdgeOfLightLevel2"), _c("cur.inventory.torches >= 1", "CraftTorch")),
    ),
    SkillSpec(
        "FindWaterLevel2",
        NAV,
        "Find water in the gnomish mines.",
        f"{_on(2)} & is_near_block(cur, BlockType.WATER.value)",
        (_c("cur.player_level == 2", "DescendLadderLevel1"),),
    ),
    SkillSpec(
        "DrinkWaterLevel2",
        SURV,
        "Drink in the gnomish mines until thirst is full.",
        f"{_on(2)} & {FULL_DRINK}",
        (_c(f"{_on(2)} & is_near_block(cur, BlockType.WATER.value)", "FindWaterLevel2"),),
    ),
    SkillSpec(
        "KillBatLevel2",
        FIGHT,
        "Defeat a bat in the gnomish mines.",
        f"{_on(2)} & was_mob_killed(prev, cur, MobType.PASSIVE.value, PassiveMobType.BAT.value)",
        (
            _c("cur.player_level == 2", "DescendLadderLevel1"),
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c("is_near_passive_mob(cur, PassiveMobType.BAT.value, 2)", "FindWaterLevel2"),
        ),
    ),
    SkillSpec(
        "KillGnomeWarriorLevel2",
        FIGHT,
        "Defeat a gnome warrior in a lit part of the mines.",
        f"{_on(2)} & was_mob_killed(prev, cur, MobType.MELEE.value, MeleeMobType.GNOME_WARRIOR.value)",
        (
            _c("cur.player_level == 2", "DescendLadderLevel1"),
            _c("cur.inventory.sword >= 1", "CraftWoodSword"),
            _c(f"{_on(2)} & {LIT}", "PlaceTorchAtEdgeLevel2"),
        ),
    ),
    SkillSpec(
        "KillEightMobsLevel2",
        FIGHT,
        "Defeat eight monsters in the gnomish mines.",
        f"{_on(2)} & (cur.monsters_killed[2] >= 8)",
        (_c("cur.player_level == 2", "DescendLadderLevel1"), _c("cur.inventory.sword >= 1", "CraftWoodSword")),
    ),
    SkillSpec(
        "FindLadderDownLevel2",
        NAV,
        "Find the mines' down ladder by lighting the way.",
        f"{_on(2)} & {DOWN_LADDER_CLOSE}",
        (_c(f"{_on(2)} & exists_stationary_object(cur, ItemType.TORCH.value)", "PlaceTorchAtEdgeLevel2"),),
    ),
    SkillSpec(
        "FaceLadderDownLevel2",
        NAV,
        "Face the mines' down ladder from an adjacent tile.",
        f"{_on(2)} & (cur.item_map[2, cur.player_position[0] + DIRECTIONS[cur.player_direction][0], "
        "cur.player_position[1] + DIRECTIONS[cur.player_direction][1]] == ItemType.LADDER_DOWN.value)",
        (_c(f"{_on(2)} & {DOWN_LADDER_CLOSE}", "FindLadderDownLevel2"),),
    ),
    SkillSpec(
        "DescendLadderLevel2",
        NAV,
        "Descend from the gnomish mines to the sewers.",
        "cur.player_level == 3",
        (
            _c(f"({_on(2)} & (cur.monsters_killed[2] >= 8)) | (cur.player_level >= 3)", "KillEightMobsLevel2"),
            _c(f"({_on(2)} & {ON_DOWN_LADDER}) | (cur.player_level >= 3)", "FindLadderDownLevel2"),
        ),
    ),
    SkillSpec(
        "FindEnchantmentTableLevel3",
        NAV,
        "Find an ice enchantment table in the sewers.",
        f"{_on(3)} & exists_local_object(cur, BlockType.ENCHANTMENT_TABLE_ICE.value, radius=2, check_items=False)",
        (_c("cur.player_level == 3", "DescendLadderLevel2"),),
    ),
    SkillSpec(
        "PlantSapling",
        SURV,
        "Plant a sapling on grass so food grows.",
        "is_near_block(cur, BlockType.PLANT.value)",
        (_c("cur.inventory.sapling >= 1", "MineSapling"),),
    ),
    SkillSpec(
        "RecoverHealth",
        SURV,
        "Rest in the overworld until health is full.",
        f"{_on(0)} & (cur.player_health >= 8 + cur.player_strength)",
        (_c(f"{_on(0)} & {FULL_ENERGY}", "SleepToFullEnergy"),),
    ),
    SkillSpec(
        "FindDiamond",
        NAV,
        "Explore the overworld until a diamond is within 2 blocks.",
        f"{_on(0)} & is_near_block(cur, BlockType.DIAMOND.value)",
        (_c(f"{_on(0)} & is_near_block(cur, BlockType.STONE.value)", "FindStone"),),
    ),
    SkillSpec(
        "MineDiamond",
        GATHER,
        "Mine a diamond with an iron pickaxe.",
        "cur.inventory.diamond > prev.inventory.diamond",
        (
            _c("cur.inventory.pickaxe >= 3", "CraftIronPickaxe"),
            _c("is_near_block(cur, BlockType.DIAMOND.value)", "FindDiamond"),
        ),
    ),
    SkillSpec(
        "KillOrcMageLevel1",
        FIGHT,
        "Defeat an orc mage in the dungeon.",
        f"{_on(1)} & was_mob_killed(prev, cur, MobType.RANGED.value, RangedMobType.ORC_MAGE.value)",
        (_c("cur.player_level == 1", "DescendLadder"), _c("cur.inventory.sword >= 1", "CraftWoodSword")),
    ),
    SkillSpec(
        "KillGnomeArcherLevel2",
        FIGHT,
        "Defeat a gnome archer in the gnomish mines.",
        f"{_on(2)} & was_mob_killed(prev, cur, MobType.RANGED.value, RangedMobType.GNOME_ARCHER.value)",
        (_c("cur.player_level == 2", "DescendLadderLevel1"), _c("cur.inventory.sword >= 1", "CraftWoodSword")),
    ),
    SkillSpec(
        "FindSapphireLevel2",
        NAV,
        "Find sapphire ore in the gnomish mines.",
        f"{_on(2)} & is_near_block(cur, BlockType.SAPPHIRE.value)",
        (_c("cur.player_level == 2", "DescendLadderLevel1"),),
    ),
    SkillSpec(
        "MineSapphireLevel2",
        GATHER,
        "Mine a sapphire with an iron pickaxe.",
        "cur.inventory.sapphire > prev.inventory.sapphire",
        (
            _c("cur.inventory.pickaxe >= 3", "CraftIronPickaxe"),
            _c("is_near_block(cur, BlockType.SAPPHIRE.value)", "FindSapphireLevel2"),
        ),
    ),
    SkillSpec(
        "FindRubyLevel2",
        NAV,
        "Find ruby ore in the gnomish mines.",
        f"{_on(2)} & is_near_block(cur, BlockType.RUBY.value)",
        (_c("cur.player_level == 2", "DescendLadderLevel1"),),
    ),
    SkillSpec(
        "MineRubyLevel2",
        GATHER,
        "Mine a ruby with an iron pickaxe.",
        "cur.inventory.ruby > prev.inventory.ruby",
        (
            _c("cur.inventory.pickaxe >= 3", "CraftIronPickaxe"),
            _c("is_near_block(cur, BlockType.RUBY.value)", "FindRubyLevel2"),
        ),
    ),
    SkillSpec(
        "FindWaterLevel3",
        NAV,
        "Find water in the sewers.",
        f"{_on(3)} & is_near_block(cur, BlockType.WATER.value)",
        (_c("cur.player_level == 3", "DescendLadderLevel2"),),
    ),
    SkillSpec(
        "DrinkWaterLevel3",
        SURV,
        "Drink in the sewers until thirst is full.",
        f"{_on(3)} & {FULL_DRINK}",
        (_c(f"{_on(3)} & is_near_block(cur, BlockType.WATER.value)", "FindWaterLevel3"),),
    ),
    SkillSpec(
        "KillLizardLevel3",
        FIGHT,
        "Defeat a lizard in the sewers.",
        f"{_on(3)} & was_mob_killed(prev, cur, MobType.MELEE.value, MeleeMobType.LIZARD.value)",
        (_c("cur.player_level == 3", "DescendLadderLevel2"), _c("cur.inventory.sword >= 2", "CraftStoneSword")),
    ),
    SkillSpec(
        "KillKoboldLevel3",
        FIGHT,
        "Defeat a kobold in the sewers.",
        f"{_on(3)} & was_mob_killed(prev, cur, MobType.RANGED.value, RangedMobType.KOBOLD.value)",
        (_c("cur.player_level == 3", "DescendLadderLevel2"), _c("cur.inventory.sword >= 2", "CraftStoneSword")),
    ),
    SkillSpec(
        "KillEightMobsLevel3",
        FIGHT,
        "Defeat eight creatures in the sewers.",
        f"{_on(3)} & (cur.monsters_killed[3] >= 8)",
        (_c("cur.player_level == 3", "DescendLadderLevel2"), _c("cur.inventory.sword >= 2", "CraftStoneSword")),
    ),
)


def library_by_name() -> dict[str, SkillSpec]:
    return {spec.name: spec for spec in LIBRARY}


def ordered_for_archive(specs: Sequence[SkillSpec]) -> list[SkillSpec]:
    """``specs`` with every prerequisite before the skills that name it."""
    by_name = {spec.name: spec for spec in specs}
    ordered: list[SkillSpec] = []
    placed: set[str] = set()

    def place(spec: SkillSpec, trail: tuple[str, ...] = ()) -> None:
        if spec.name in placed:
            return
        if spec.name in trail:
            raise ValueError(f"prerequisite cycle: {' -> '.join((*trail, spec.name))}")
        for prerequisite in spec.prerequisites:
            if prerequisite not in by_name:
                raise ValueError(f"{spec.name} names the unknown prerequisite {prerequisite!r}")
            place(by_name[prerequisite], (*trail, spec.name))
        placed.add(spec.name)
        ordered.append(spec)

    for spec in specs:
        place(spec)
    return ordered


def library_sources(specs: Sequence[SkillSpec] = LIBRARY) -> list[tuple[int, SkillSpec, str]]:
    """(index, spec, template code) for ``specs``, indexed in prerequisite order."""
    ordered = ordered_for_archive(specs)
    indices = {spec.name: i for i, spec in enumerate(ordered)}
    return [(indices[spec.name], spec, spec.to_code(indices[spec.name], indices)) for spec in ordered]
