"""What FM-written skill code may touch: the allow-lists and the curated facade it runs in.

Skill code never sees whole modules. It runs in a namespace whose ``jax``, ``jnp`` and
helper names are small frozen facades holding only the functions listed here, with a
builtins table of a few harmless functions. The static checker
(:mod:`codesharp.sharp.static_check`) allows exactly the names and attribute names these
lists define, so both layers describe one policy.
"""

import math
import types
from collections.abc import Mapping
from typing import Any

#: ``jax.numpy`` functions and dtypes skill code may call.
JNP_NAMES = frozenset(
    {
        "abs",
        "absolute",
        "all",
        "any",
        "arange",
        "argmax",
        "argmin",
        "array",
        "asarray",
        "bool_",
        "ceil",
        "clip",
        "concatenate",
        "count_nonzero",
        "cumsum",
        "equal",
        "expand_dims",
        "float32",
        "floor",
        "full",
        "full_like",
        "greater",
        "greater_equal",
        "int32",
        "isin",
        "less",
        "less_equal",
        "logical_and",
        "logical_not",
        "logical_or",
        "logical_xor",
        "max",
        "maximum",
        "mean",
        "min",
        "minimum",
        "not_equal",
        "ones",
        "ones_like",
        "prod",
        "reshape",
        "round",
        "sign",
        "sqrt",
        "square",
        "stack",
        "sum",
        "take",
        "uint8",
        "where",
        "zeros",
        "zeros_like",
    }
)

#: ``jax.lax`` functions skill code may call (no loops: a skill judges one transition).
LAX_NAMES = frozenset({"cond", "select", "clamp", "max", "min", "abs", "bitwise_and", "bitwise_or"})

#: What ``jax`` itself exposes to skill code.
JAX_NAMES = frozenset({"numpy", "lax"})

#: ``typing`` names the paper's template annotates with.
TYPING_NAMES = frozenset({"Any", "Tuple", "Optional"})

#: Builtins available to skill code (``__build_class__`` is added for ``class`` statements
#: and can not be named by the code: dunder names are rejected statically).
BUILTIN_NAMES = frozenset(
    {
        "abs",
        "all",
        "any",
        "bool",
        "enumerate",
        "float",
        "int",
        "len",
        "list",
        "max",
        "min",
        "range",
        "round",
        "sum",
        "tuple",
        "zip",
    }
)

#: The largest reward a skill may assign (``0 < assigned_reward <= MAX_REWARD``); every
#: step's skill reward is also clipped to ``[-MAX_REWARD, MAX_REWARD]`` in the programs
#: (after adaptive scaling, at most 10x this), and a non-finite one counts as 0.
MAX_REWARD = 10.0


def valid_assigned_reward(value: Any) -> bool:
    """Whether ``value`` is a finite number in (0, MAX_REWARD], as a skill's assigned reward
    must be."""
    return is_finite_number(value) and 0 < value <= MAX_REWARD


#: Modules skill code may import, and what the import binds.
HELPERS_MODULE = "codesharp.sharp.helpers"
IMPORTABLE = ("jax", "jax.numpy", "jax.lax", "typing", HELPERS_MODULE)

#: Fields of Craftax ``EnvState`` and its nested dataclasses (``Inventory``, ``Mobs``).
STATE_FIELDS = frozenset(
    {
        "map",
        "item_map",
        "mob_map",
        "light_map",
        "down_ladders",
        "up_ladders",
        "chests_opened",
        "monsters_killed",
        "player_position",
        "player_level",
        "player_direction",
        "player_health",
        "player_food",
        "player_drink",
        "player_energy",
        "player_mana",
        "is_sleeping",
        "is_resting",
        "player_recover",
        "player_hunger",
        "player_thirst",
        "player_fatigue",
        "player_recover_mana",
        "player_xp",
        "player_dexterity",
        "player_strength",
        "player_intelligence",
        "inventory",
        "melee_mobs",
        "passive_mobs",
        "ranged_mobs",
        "mob_projectiles",
        "mob_projectile_directions",
        "player_projectiles",
        "player_projectile_directions",
        "growing_plants_positions",
        "growing_plants_age",
        "growing_plants_mask",
        "potion_mapping",
        "learned_spells",
        "sword_enchantment",
        "bow_enchantment",
        "armour_enchantments",
        "boss_progress",
        "boss_timesteps_to_spawn_this_round",
        "light_level",
        "achievements",
        "timestep",
        # Inventory
        "wood",
        "stone",
        "coal",
        "iron",
        "diamond",
        "sapling",
        "pickaxe",
        "sword",
        "bow",
        "arrows",
        "armour",
        "torches",
        "ruby",
        "sapphire",
        "potions",
        "books",
        # Mobs
        "position",
        "health",
        "mask",
        "attack_cooldown",
        "type_id",
    }
)

#: Array attributes and methods that compute values (no I/O, no host transfer to files).
ARRAY_ATTRIBUTES = frozenset(
    {
        "T",
        "all",
        "any",
        "argmax",
        "argmin",
        "astype",
        "at",
        "add",
        "clip",
        "cumsum",
        "dtype",
        "get",
        "max",
        "mean",
        "min",
        "ndim",
        "prod",
        "ravel",
        "reshape",
        "round",
        "set",
        "shape",
        "size",
        "squeeze",
        "sum",
        "flatten",
    }
)

#: ``Enum.value``, for ``BlockType.TREE.value`` and the like.
ENUM_ATTRIBUTES = frozenset({"value"})


def helper_names() -> frozenset[str]:
    """Public names of the helper library."""
    # deferred: the helper library imports JAX and Craftax
    from codesharp.sharp import helpers

    return frozenset(helpers.__all__)


def enum_member_names() -> frozenset[str]:
    """Member names of the helper library's enums (``TREE``, ``COW``, ...)."""
    from enum import EnumMeta

    # deferred: the helper library imports JAX and Craftax
    from codesharp.sharp import helpers

    names: set[str] = set()
    for name in helpers.__all__:
        value = getattr(helpers, name)
        if isinstance(value, EnumMeta):
            names.update(value.__members__)
    return frozenset(names)


def allowed_attributes() -> frozenset[str]:
    """Attribute names skill code may read on anything but ``self``."""
    return (
        JNP_NAMES
        | LAX_NAMES
        | JAX_NAMES
        | STATE_FIELDS
        | ARRAY_ATTRIBUTES
        | ENUM_ATTRIBUTES
        | enum_member_names()
        | helper_names()
    )


def global_names() -> frozenset[str]:
    """Names skill code may read without binding them itself."""
    return helper_names() | TYPING_NAMES | BUILTIN_NAMES | {"jax", "jnp"}


class Facade:
    """A read-only bag of the few members of a module that skill code may use. Its
    members live in a mapping proxy: no attribute can be set or deleted, and
    ``__init__`` refuses to run twice, so no call can rewrite a facade."""

    __slots__ = ("_members",)

    def __init__(self, **members: Any):
        if _initialised(self):
            raise AttributeError("skill code can not re-initialise a Facade")
        object.__setattr__(self, "_members", types.MappingProxyType(dict(members)))

    def __getattr__(self, name: str) -> Any:
        try:
            return object.__getattribute__(self, "_members")[name]
        except KeyError:
            raise AttributeError(f"{name!r} is not available to skill code") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{name!r}: skill code can not modify {type(self).__name__}")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"{name!r}: skill code can not modify {type(self).__name__}")


def _initialised(facade: Facade) -> bool:
    try:
        object.__getattribute__(facade, "_members")
    except AttributeError:
        return False
    return True


def facade_members(facade: Facade) -> Mapping[str, Any]:
    """The (read-only) members of ``facade``."""
    return object.__getattribute__(facade, "_members")


def _facade(module: Any, names: frozenset[str]) -> Facade:
    return Facade(**{name: getattr(module, name) for name in sorted(names)})


def _facades() -> dict[str, Facade]:
    import typing

    import jax
    import jax.numpy as jnp

    # deferred: the helper library imports JAX and Craftax
    from codesharp.sharp import helpers

    jnp_facade = _facade(jnp, JNP_NAMES)
    lax_facade = _facade(jax.lax, LAX_NAMES)
    return {
        "jax": Facade(numpy=jnp_facade, lax=lax_facade),
        "jax.numpy": jnp_facade,
        "jax.lax": lax_facade,
        "typing": _facade(typing, TYPING_NAMES),
        HELPERS_MODULE: _facade(helpers, helper_names()),
    }


def _restricted_import(facades: Mapping[str, Facade]):
    def restricted_import(name, globals=None, locals=None, fromlist=(), level=0):  # noqa: A002
        if level != 0 or name not in facades:
            raise ImportError(f"skill code may import only {', '.join(IMPORTABLE)}; not {name!r}")
        if not fromlist and "." in name:
            return facades[name.split(".", 1)[0]]
        return facades[name]

    return restricted_import


def restricted_namespace() -> dict[str, Any]:
    """A fresh global namespace for executing skill code under this policy."""
    import builtins

    facades = _facades()
    table = {name: getattr(builtins, name) for name in BUILTIN_NAMES}
    table["__build_class__"] = builtins.__build_class__
    table["__import__"] = _restricted_import(facades)
    namespace: dict[str, Any] = {"__builtins__": table, "__name__": "skill"}
    namespace.update(facade_members(facades[HELPERS_MODULE]))
    namespace.update(facade_members(facades["typing"]))
    namespace.update(jax=facades["jax"], jnp=facades["jax.numpy"])
    return namespace


def is_finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
