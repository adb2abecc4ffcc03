"""The condition helper library that SHARP skills call on Craftax ``EnvState``s.

Every helper is pure and jittable and reads one unbatched state (the archive compiler
vmaps them over environments). Distances are Chebyshev distances on the player's current
level: "within radius r" means both |Δrow| <= r and |Δcol| <= r, a (2r+1)×(2r+1) square
centred on the player, clipped to the map. Radii must be Python ints (they set window
sizes). Mob and block ids are the Craftax enums re-exported here, plus the per-class mob
enums Craftax leaves implicit (``PassiveMobType``, ``MeleeMobType``, ``RangedMobType``).
"""

import contextlib
import functools
import inspect
from collections.abc import Iterator
from contextvars import ContextVar
from enum import Enum, IntEnum

import jax.numpy as jnp
from craftax.craftax.constants import DIRECTIONS as _CRAFTAX_DIRECTIONS
from craftax.craftax.constants import OBS_DIM, BlockType, ItemType, MobType

__all__ = [
    "BlockType",
    "ItemType",
    "MobType",
    "PassiveMobType",
    "MeleeMobType",
    "RangedMobType",
    "IntrinsicType",
    "DIRECTIONS",
    "VIEW_HALF_EXTENT",
    "is_near_block",
    "is_near_mob",
    "is_near_passive_mob",
    "is_near_melee_mob",
    "is_near_ranged_mob",
    "was_mob_killed",
    "exists_local_object",
    "exists_stationary_object",
    "exists_ladder_object",
    "has_recovered_intrinsic",
    "has_eaten_food",
    "max_intrinsic",
]

#: Row/column offset of the tile the player faces, indexed by ``state.player_direction``
#: (Craftax's own table: 1 left, 2 right, 3 up, 4 down; other entries are zero).
DIRECTIONS = _CRAFTAX_DIRECTIONS

#: Half extents (rows, cols) of the player's 9×11 local view, the symbolic observation.
VIEW_HALF_EXTENT = (OBS_DIM[0] // 2, OBS_DIM[1] // 2)

# A despawning mob is at least this far (Manhattan) from the player (Craftax's default
# ``mob_despawn_distance`` of 14, minus the one tile it may move in the same step).
_DESPAWN_SAFE_DISTANCE = 13


class PassiveMobType(IntEnum):
    """``type_id`` of passive mobs (food when killed)."""

    COW = 0  # overworld
    BAT = 1  # gnomish mines
    SNAIL = 2  # dungeon, sewers


class MeleeMobType(IntEnum):
    """``type_id`` of melee mobs; the level they spawn on in brackets."""

    ZOMBIE = 0  # overworld, mostly at night
    GNOME_WARRIOR = 1  # gnomish mines (2)
    ORC_SOLDIER = 2  # dungeon (1)
    LIZARD = 3  # sewers (3)
    KNIGHT = 4  # vaults (4)
    TROLL = 5  # troll mines (5)
    PIGMAN = 6  # fire realm (6)
    FROST_TROLL = 7  # ice realm (7)


class RangedMobType(IntEnum):
    """``type_id`` of ranged mobs; the level they spawn on in brackets."""

    SKELETON = 0  # overworld caves
    GNOME_ARCHER = 1  # gnomish mines (2)
    ORC_MAGE = 2  # dungeon (1)
    KOBOLD = 3  # sewers (3)
    ARCHER = 4  # vaults (4)
    DEEP_THING = 5  # troll mines (5)
    FIRE_ELEMENTAL = 6  # fire realm (6)
    ICE_ELEMENTAL = 7  # ice realm (7)


class IntrinsicType(Enum):
    """The player's intrinsics, named by the ``EnvState`` field that holds each."""

    HEALTH = "player_health"
    FOOD = "player_food"
    WATER = "player_drink"
    DRINK = "player_drink"
    ENERGY = "player_energy"
    MANA = "player_mana"


def _value(enum_or_int) -> int:
    return enum_or_int.value if isinstance(enum_or_int, Enum) else enum_or_int


# Trace-time sharing: while an archive program is being traced, identical helper calls on
# the same state objects (many skills test the same thing) return the same traced value,
# so the program grows with the number of distinct conditions, not with K × M.
_SHARED: ContextVar[dict | None] = ContextVar("codesharp_shared_helpers", default=None)


@contextlib.contextmanager
def shared_helper_calls() -> Iterator[None]:
    """Within this context, repeated identical helper calls are computed once."""
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def _key(value):
    if isinstance(value, Enum):
        return ("enum", type(value).__name__, value.value)
    if isinstance(value, bool | int | float | str) or value is None:
        return (type(value).__name__, value)
    return ("object", id(value))  # states and arrays: identity (kept alive by the memo)


def _shared(fn):
    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        memo = _SHARED.get()
        if memo is None:
            return fn(*args, **kwargs)
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        key = (fn.__name__, tuple((name, _key(v)) for name, v in bound.arguments.items()))
        if key not in memo:
            memo[key] = (fn(*args, **kwargs), bound.arguments)  # holding args keeps their ids unique
        return memo[key][0]

    return wrapper


@_shared
def _window(grid, state, radius: int, half_extent: tuple[int, int] | None = None):
    """Values of ``grid[level]`` around the player and a mask of cells inside the map."""
    rows_half, cols_half = half_extent or (radius, radius)
    rows = state.player_position[0] + jnp.arange(-rows_half, rows_half + 1)
    cols = state.player_position[1] + jnp.arange(-cols_half, cols_half + 1)
    inside = ((rows >= 0) & (rows < grid.shape[1]))[:, None] & ((cols >= 0) & (cols < grid.shape[2]))[None, :]
    values = grid[
        state.player_level, jnp.clip(rows, 0, grid.shape[1] - 1)[:, None], jnp.clip(cols, 0, grid.shape[2] - 1)[None, :]
    ]
    return values, inside


@_shared
def is_near_block(state, block_type, radius: int = 2):
    """True iff a block of ``block_type`` (a ``BlockType`` or its value) lies within
    Chebyshev distance ``radius`` of the player on the current level, the player's own
    tile included."""
    values, inside = _window(state.map, state, radius)
    return jnp.any((values == _value(block_type)) & inside)


def _mobs_of_class(state, mob_class):
    mob_class = _value(mob_class)
    if mob_class == MobType.PASSIVE.value:
        return state.passive_mobs
    if mob_class == MobType.MELEE.value:
        return state.melee_mobs
    if mob_class == MobType.RANGED.value:
        return state.ranged_mobs
    raise ValueError(f"mob_class must be MobType.PASSIVE, MELEE or RANGED (0, 1, 2), got {mob_class!r}")


@_shared
def is_near_mob(state, mob_class, mob_type, radius: int = 2):
    """True iff a living mob of class ``mob_class`` (``MobType``) and type ``mob_type``
    is on the player's level within Chebyshev distance ``radius`` of the player."""
    mobs = _mobs_of_class(state, mob_class)
    level = state.player_level
    offset = jnp.abs(mobs.position[level] - state.player_position[None, :])
    close = jnp.max(offset, axis=-1) <= radius
    return jnp.any(mobs.mask[level] & (mobs.type_id[level] == _value(mob_type)) & close)


def is_near_passive_mob(state, mob_type, radius: int = 2):
    """``is_near_mob`` for passive mobs (``PassiveMobType``: cow, bat, snail)."""
    return is_near_mob(state, MobType.PASSIVE, mob_type, radius)


def is_near_melee_mob(state, mob_type, radius: int = 2):
    """``is_near_mob`` for melee mobs (``MeleeMobType``: zombie, gnome warrior, ...)."""
    return is_near_mob(state, MobType.MELEE, mob_type, radius)


def is_near_ranged_mob(state, mob_type, radius: int = 2):
    """``is_near_mob`` for ranged mobs (``RangedMobType``: skeleton, gnome archer, ...)."""
    return is_near_mob(state, MobType.RANGED, mob_type, radius)


@_shared
def was_mob_killed(prev, cur, mob_class, mob_type):
    """True iff a mob of class ``mob_class`` and type ``mob_type`` was killed between
    ``prev`` and ``cur`` (a kill, not a despawn).

    A mob slot that was alive in ``prev`` on the player's level counts as killed when in
    ``cur`` it is either gone with health <= 0 (Craftax clears a slot on death but keeps
    the health, while despawning mobs keep positive health), or already reused by a new
    spawn (alive but moved more than one tile) although it was too close to the player to
    despawn. Nothing counts when the player changed level in the step.
    """
    before, after = _mobs_of_class(prev, mob_class), _mobs_of_class(cur, mob_class)
    level = prev.player_level
    was_alive = before.mask[level] & (before.type_id[level] == _value(mob_type))
    died = ~after.mask[level] & (after.health[level] <= 0)
    jumped = jnp.abs(after.position[level] - before.position[level]).sum(-1) > 1
    distance = jnp.abs(before.position[level] - prev.player_position[None, :]).sum(-1)
    replaced = after.mask[level] & jumped & (distance < _DESPAWN_SAFE_DISTANCE)
    same_level = prev.player_level == cur.player_level
    return same_level & jnp.any(was_alive & (died | replaced))


@_shared
def exists_local_object(state, object_type, radius: int = 1, check_items: bool = True):
    """True iff an object of ``object_type`` is within Chebyshev distance ``radius`` of
    the player on the current level: an ``ItemType`` in ``item_map`` (torches, ladders)
    when ``check_items`` is True, else a ``BlockType`` in ``map``."""
    grid = state.item_map if check_items else state.map
    values, inside = _window(grid, state, radius)
    return jnp.any((values == _value(object_type)) & inside)


@_shared
def exists_stationary_object(state, item_type):
    """True iff an item of ``item_type`` (``ItemType``: torch, ladders) is anywhere in
    the player's 9×11 local view (the area the symbolic observation shows)."""
    values, inside = _window(state.item_map, state, 0, half_extent=VIEW_HALF_EXTENT)
    return jnp.any((values == _value(item_type)) & inside)


@_shared
def exists_ladder_object(state, ladder_type):
    """True iff the current level's ladder of ``ladder_type`` (``ItemType.LADDER_UP`` or
    ``LADDER_DOWN``; every level has one of each) is in the player's 9×11 local view,
    whether or not a down ladder is unlocked yet."""
    ladder_type = _value(ladder_type)
    if ladder_type == ItemType.LADDER_UP.value:
        ladders = state.up_ladders
    elif ladder_type in (ItemType.LADDER_DOWN.value, ItemType.LADDER_DOWN_BLOCKED.value):
        ladders = state.down_ladders
    else:
        raise ValueError(f"ladder_type must be ItemType.LADDER_UP or LADDER_DOWN, got {ladder_type!r}")
    offset = jnp.abs(ladders[state.player_level] - state.player_position)
    return (offset[0] <= VIEW_HALF_EXTENT[0]) & (offset[1] <= VIEW_HALF_EXTENT[1])


def _intrinsic(state, intrinsic) -> jnp.ndarray:
    if isinstance(intrinsic, IntrinsicType):
        return getattr(state, intrinsic.value)
    return getattr(state, IntrinsicType[str(intrinsic).upper()].value)


@_shared
def has_recovered_intrinsic(prev, cur, intrinsic):
    """True iff ``intrinsic`` (an ``IntrinsicType``) rose from ``prev`` to ``cur``
    (drinking raises WATER, eating FOOD, sleeping ENERGY, resting HEALTH)."""
    return _intrinsic(cur, intrinsic) > _intrinsic(prev, intrinsic)


def has_eaten_food(states_or_prev, cur=None):
    """True iff the food intrinsic rose between the two states. Accepts ``(prev, cur)``
    as one tuple, as the paper's templates call it, or as two arguments."""
    prev, cur = states_or_prev if cur is None else (states_or_prev, cur)
    return cur.player_food > prev.player_food


def max_intrinsic(state, intrinsic):
    """The current maximum of ``intrinsic``: health 8 + strength, food/drink/energy
    7 + 2·dexterity, mana 6 + 3·intelligence (Craftax's rules)."""
    name = intrinsic.value if isinstance(intrinsic, IntrinsicType) else intrinsic
    if name == "player_health":
        return 8 + state.player_strength
    if name == "player_mana":
        return 6 + 3 * state.player_intelligence
    return 7 + 2 * state.player_dexterity
