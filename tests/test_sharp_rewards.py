"""The reward sources of the learner (``env.reward``) on real Craftax states: Craftax's own
reward as its step computes it, milestone rewards in order, returns that end with episodes."""

import jax
import jax.numpy as jnp
import numpy as np
from sharp_states import clear_around, env, put_block, reset_state

from codesharp.sharp.rewards import craftax_reward, reward_source


def _batch(*states):
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *states)


def _inv(state, **values):
    return state.replace(inventory=state.inventory.replace(**values))


def test_the_craftax_reward_is_what_craftax_step_pays():
    from craftax.craftax.constants import Action, BlockType
    from craftax.craftax.game_logic import craftax_step

    e = env()
    base = clear_around(reset_state(1))
    table = _inv(put_block(base, 0, 1, BlockType.CRAFTING_TABLE.value), wood=3)
    step = jax.jit(lambda rng, s, a: craftax_step(rng, s, a, e.default_params, e.static_env_params))
    paid = jax.jit(craftax_reward)
    for state, action in (
        (table, Action.MAKE_WOOD_PICKAXE.value),
        (base, Action.NOOP.value),
        (base.replace(player_health=jnp.float32(5.0)), Action.NOOP.value),
    ):
        following, reward = step(jax.random.PRNGKey(0), state, jnp.int32(action))
        assert float(paid(state, following)) == float(reward)
    made, reward = step(jax.random.PRNGKey(0), table, jnp.int32(Action.MAKE_WOOD_PICKAXE.value))
    assert int(made.inventory.pickaxe) == 1 and float(reward) >= 1.0  # an achievement: MAKE_WOOD_PICKAXE


def test_milestone_rewards_pay_each_milestone_once_in_order_and_restart_with_the_episode():
    source = reward_source("milestones:crafting")
    base = reset_state(0)
    wood, stone, iron = (_inv(base, pickaxe=p) for p in (1, 2, 3))
    state = source.init(2)
    pay = jax.jit(source.pay)
    paid = []
    for prev, cur in ((base, stone), (stone, stone), (stone, iron)):  # lane 0
        state, reward = pay(state, _batch(prev, base), _batch(cur, wood), jnp.zeros(2))
        paid.append(np.asarray(reward).tolist())
    assert paid == [[2.0, 1.0], [0.0, 0.0], [1.0, 0.0]]  # two milestones at once, nothing twice
    state, ended = jax.jit(source.restart)(state, jnp.array([True, False]))
    assert np.asarray(ended).tolist() == [3.0, 0.0]
    assert np.asarray(state.progress.reached).tolist() == [0, 1] and np.asarray(state.episode_return).tolist() == [0, 1]


def test_the_archives_reward_is_passed_through_with_no_state():
    source = reward_source("archive")
    assert source.init(4) is None
    state, reward = source.pay(None, None, None, jnp.arange(4.0))
    assert state is None and np.asarray(reward).tolist() == [0, 1, 2, 3]
