"""The condition helpers on real Craftax states: from reset, edited with ``.replace``, and
reached by scripted actions through the real game step."""

import jax.numpy as jnp
import pytest
from sharp_states import clear_around, put_block, put_mob, reset_state, step

from codesharp.sharp import helpers as h
from codesharp.sharp.helpers import (
    BlockType,
    IntrinsicType,
    ItemType,
    MeleeMobType,
    MobType,
    PassiveMobType,
    RangedMobType,
)

GRASS = BlockType.GRASS.value
DO, LEFT, RIGHT, UP, DOWN, PLACE_TABLE, MAKE_WOOD_PICKAXE = 5, 1, 2, 3, 4, 8, 11


@pytest.fixture(scope="module")
def clear():
    return clear_around(reset_state(0))


def test_enums_match_craftax():
    assert BlockType.TREE.value == 5 and ItemType.LADDER_DOWN.value == 2 and MobType.RANGED.value == 2
    assert (PassiveMobType.COW, PassiveMobType.BAT, PassiveMobType.SNAIL) == (0, 1, 2)
    assert MeleeMobType.ORC_SOLDIER == 2 and RangedMobType.GNOME_ARCHER == 1
    assert IntrinsicType.WATER.value == "player_drink"
    assert h.DIRECTIONS[1].tolist() == [0, -1] and h.DIRECTIONS[4].tolist() == [1, 0]


@pytest.mark.parametrize(
    "d_row, d_col, radius, expected",
    [
        (0, 0, 0, True),
        (2, 2, 2, True),
        (-2, 1, 2, True),
        (3, 0, 2, False),
        (0, -3, 3, True),
        (1, 1, 0, False),
    ],
)
def test_is_near_block_is_a_chebyshev_square(clear, d_row, d_col, radius, expected):
    state = put_block(clear, d_row, d_col, BlockType.TREE.value)
    assert bool(h.is_near_block(state, BlockType.TREE.value, radius)) is expected
    assert bool(h.is_near_block(state, BlockType.TREE, radius)) is expected  # the enum works too
    assert not bool(h.is_near_block(clear, BlockType.TREE.value, radius))


def test_is_near_block_at_the_map_edge():
    state = reset_state(0).replace(player_position=jnp.array([0, 0]))
    state = state.replace(map=state.map.at[0, :3, :3].set(GRASS).at[0, 2, 2].set(BlockType.STONE.value))
    assert bool(h.is_near_block(state, BlockType.STONE.value, 2))
    assert not bool(h.is_near_block(state, BlockType.OUT_OF_BOUNDS.value, 2))  # clipped, not padded


def test_reset_state_sees_its_own_surroundings():
    state = reset_state(0)
    level, (r, c) = int(state.player_level), (int(x) for x in state.player_position)
    window = state.map[level, r - 2 : r + 3, c - 2 : c + 3]
    for block in (BlockType.TREE, BlockType.WATER, BlockType.STONE, BlockType.GRASS):
        assert bool(h.is_near_block(state, block.value)) == bool(jnp.any(window == block.value))


def test_mob_proximity_by_class_type_and_level(clear):
    cow = put_mob(clear, "passive_mobs", 0, 1, 2, PassiveMobType.COW.value)
    assert bool(h.is_near_passive_mob(cow, PassiveMobType.COW.value, 2))
    assert not bool(h.is_near_passive_mob(cow, PassiveMobType.COW.value, 1))
    assert not bool(h.is_near_passive_mob(cow, PassiveMobType.BAT.value, 2))
    assert not bool(h.is_near_melee_mob(cow, MeleeMobType.ZOMBIE.value, 5))
    zombie = put_mob(clear, "melee_mobs", 1, -2, 0, MeleeMobType.ZOMBIE.value, 5.0)
    assert bool(h.is_near_melee_mob(zombie, MeleeMobType.ZOMBIE.value, 2))
    skeleton = put_mob(clear, "ranged_mobs", 0, 0, -1, RangedMobType.SKELETON.value)
    assert bool(h.is_near_ranged_mob(skeleton, RangedMobType.SKELETON.value, 1))
    elsewhere = cow.replace(player_level=1)
    assert not bool(h.is_near_passive_mob(elsewhere, PassiveMobType.COW.value, 2))
    dead = cow.replace(passive_mobs=cow.passive_mobs.replace(mask=jnp.zeros_like(cow.passive_mobs.mask)))
    assert not bool(h.is_near_passive_mob(dead, PassiveMobType.COW.value, 2))


def _cow_changed(prev, **changes):
    mobs = prev.passive_mobs
    updated = {k: getattr(mobs, k).at[0, 0].set(v) for k, v in changes.items()}
    return prev.replace(passive_mobs=mobs.replace(**updated))


def test_was_mob_killed_tells_kills_from_despawns(clear):
    prev = put_mob(clear, "passive_mobs", 0, 0, 1, PassiveMobType.COW.value, health=1.0)
    killed = _cow_changed(prev, mask=False, health=-1.0)
    despawned = _cow_changed(prev, mask=False)
    far = prev.passive_mobs.position[0, 0] + jnp.array([9, 9])
    respawned = _cow_changed(prev, mask=True, health=3.0, position=far)
    wandered = _cow_changed(prev, position=prev.passive_mobs.position[0, 0] + jnp.array([1, 0]))
    cow = (MobType.PASSIVE.value, PassiveMobType.COW.value)
    assert bool(h.was_mob_killed(prev, killed, *cow))
    assert not bool(h.was_mob_killed(prev, despawned, *cow))
    assert bool(h.was_mob_killed(prev, respawned, *cow))  # slot reused by a spawn the same step
    assert not bool(h.was_mob_killed(prev, wandered, *cow))
    assert not bool(h.was_mob_killed(prev, killed, MobType.PASSIVE.value, PassiveMobType.SNAIL.value))
    assert not bool(h.was_mob_killed(prev, killed.replace(player_level=1), *cow))


def test_was_mob_killed_through_the_real_game_step(clear):
    # A cow right of the player, the player facing right, attacking until the cow is gone.
    state = put_mob(clear, "passive_mobs", 0, 0, 1, PassiveMobType.COW.value, health=3.0).replace(player_direction=2)
    kills = []
    for t in range(6):
        nxt = step(state, DO, seed=t)
        kills.append(bool(h.was_mob_killed(state, nxt, MobType.PASSIVE.value, PassiveMobType.COW.value)))
        state = nxt
    assert kills.count(True) == 1
    assert bool(h.has_eaten_food(state.replace(player_food=state.player_food - 1), state))


def test_local_objects_items_and_blocks(clear):
    level, (r, c) = int(clear.player_level), (int(x) for x in clear.player_position)
    ladder = clear.replace(item_map=clear.item_map.at[level, r + 1, c - 1].set(ItemType.LADDER_DOWN.value))
    assert bool(h.exists_local_object(ladder, ItemType.LADDER_DOWN.value, radius=1, check_items=True))
    assert not bool(h.exists_local_object(ladder, ItemType.LADDER_UP.value, radius=1, check_items=True))
    table = put_block(clear, 2, 0, BlockType.CRAFTING_TABLE.value)
    assert bool(h.exists_local_object(table, BlockType.CRAFTING_TABLE.value, radius=2, check_items=False))
    assert not bool(h.exists_local_object(table, BlockType.CRAFTING_TABLE.value, radius=1, check_items=False))


@pytest.mark.parametrize("d_row, d_col, visible", [(4, 5, True), (-4, -5, True), (5, 0, False), (0, 6, False)])
def test_stationary_objects_are_those_in_the_9x11_view(clear, d_row, d_col, visible):
    level, (r, c) = int(clear.player_level), (int(x) for x in clear.player_position)
    torch = clear.replace(item_map=clear.item_map.at[level, r + d_row, c + d_col].set(ItemType.TORCH.value))
    assert bool(h.exists_stationary_object(torch, ItemType.TORCH.value)) is visible


def test_ladders_come_from_the_level_ladder_positions(clear):
    level = int(clear.player_level)
    near = clear.replace(down_ladders=clear.down_ladders.at[level].set(clear.player_position + jnp.array([3, -4])))
    far = clear.replace(down_ladders=clear.down_ladders.at[level].set(clear.player_position + jnp.array([6, 0])))
    assert bool(h.exists_ladder_object(near, ItemType.LADDER_DOWN.value))
    assert not bool(h.exists_ladder_object(far, ItemType.LADDER_DOWN))
    with pytest.raises(ValueError, match="LADDER_UP or LADDER_DOWN"):
        h.exists_ladder_object(clear, ItemType.TORCH.value)


def test_intrinsics(clear):
    thirsty = clear.replace(player_drink=3)
    assert bool(h.has_recovered_intrinsic(thirsty, clear, IntrinsicType.WATER))
    assert not bool(h.has_recovered_intrinsic(clear, thirsty, IntrinsicType.WATER))
    hungry = clear.replace(player_food=2)
    assert bool(h.has_eaten_food((hungry, clear))) and bool(h.has_eaten_food(hungry, clear))
    assert int(h.max_intrinsic(clear, IntrinsicType.FOOD)) == 7 + 2 * int(clear.player_dexterity)
    assert int(h.max_intrinsic(clear, IntrinsicType.HEALTH)) == 8 + int(clear.player_strength)


def test_scripted_wood_table_and_pickaxe_through_the_game():
    """Mine a tree, place a table and craft a pickaxe with real actions; the library's
    skills see each step happen."""
    from codesharp.sharp.library import library_by_name
    from codesharp.sharp.skill import load_trusted_skill

    skills = library_by_name()
    state = put_block(clear_around(reset_state(1)), 0, 1, BlockType.TREE.value).replace(player_direction=2)
    wood = load_trusted_skill(skills["MineWood"].to_code(4, {"FindTree": 0}))
    mined = 0
    for t in range(50):  # this Craftax turns a mined tree into grass: plant a new one each time
        state = put_block(state, 0, 1, BlockType.TREE.value)
        nxt = step(state, DO, seed=t)
        mined += bool(wood._finalize(state, nxt)[2])
        state = nxt
        if int(state.inventory.wood) >= 3:
            break
    assert int(state.inventory.wood) >= 3 and mined == int(state.inventory.wood)
    table = load_trusted_skill(skills["PlaceCraftingTable"].to_code(6, {"MineWood": 4}))
    state = step(state.replace(player_direction=3), PLACE_TABLE)
    assert bool(table._finalize(state, state)[2])
    pickaxe = load_trusted_skill(skills["CraftWoodPickaxe"].to_code(9, {"MineWood": 4, "PlaceCraftingTable": 6}))
    assert all(bool(fn((state, state))) for fn in pickaxe.cond_fns)
    crafted = step(state, MAKE_WOOD_PICKAXE)
    assert bool(pickaxe._finalize(state, crafted)[2]) and not bool(pickaxe._finalize(state, state)[2])
