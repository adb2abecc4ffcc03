"""Real Craftax states for the SHARP tests: from reset, edited, or stepped."""

import functools

import jax
import jax.numpy as jnp
from conftest import enable_jax_cache

from codesharp.sharp.wrapper import ENV_NAME

enable_jax_cache()


@functools.cache
def env():
    from craftax.craftax_env import make_craftax_env_from_name

    return make_craftax_env_from_name(ENV_NAME, auto_reset=False)


@functools.cache
def reset_state(seed: int = 0):
    e = env()
    return jax.jit(e.reset_env)(jax.random.PRNGKey(seed), e.default_params)[1]


@functools.cache
def _jitted_step():
    from craftax.craftax.game_logic import craftax_step

    e = env()
    return jax.jit(
        lambda rng, state, action: craftax_step(rng, state, action, e.default_params, e.static_env_params)[0]
    )


def step(state, action: int, seed: int = 0):
    return _jitted_step()(jax.random.PRNGKey(seed), state, jnp.int32(action))


def clear_around(state, radius: int = 4, block: int = 2):
    """Make the area around the player plain grass with no items or mobs nearby."""
    level = int(state.player_level)
    r, c = (int(x) for x in state.player_position)
    game_map = state.map.at[level, r - radius : r + radius + 1, c - radius : c + radius + 1].set(block)
    items = state.item_map.at[level, r - radius : r + radius + 1, c - radius : c + radius + 1].set(0)
    no_mobs = {
        name: getattr(state, name).replace(mask=jnp.zeros_like(getattr(state, name).mask))
        for name in ("passive_mobs", "melee_mobs", "ranged_mobs")
    }
    return state.replace(map=game_map, item_map=items, mob_map=jnp.zeros_like(state.mob_map), **no_mobs)


def put_block(state, d_row: int, d_col: int, block: int):
    level = int(state.player_level)
    r, c = (int(x) for x in state.player_position)
    return state.replace(map=state.map.at[level, r + d_row, c + d_col].set(block))


def put_mob(state, cls: str, slot: int, d_row: int, d_col: int, type_id: int, health: float = 3.0):
    level = int(state.player_level)
    mobs = getattr(state, cls)
    pos = state.player_position + jnp.array([d_row, d_col])
    mobs = mobs.replace(
        position=mobs.position.at[level, slot].set(pos),
        mask=mobs.mask.at[level, slot].set(True),
        type_id=mobs.type_id.at[level, slot].set(type_id),
        health=mobs.health.at[level, slot].set(health),
    )
    return state.replace(**{cls: mobs}, mob_map=state.mob_map.at[level, pos[0], pos[1]].set(True))
