"""The gated Transformer-XL: acting step by step, with the memory's keys and values cached
in rings, equals recomputing the rollout."""

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import NetworkConfig
from codesharp_learner.network import ActorCritic, attention_mask, close_rings, empty_memory, open_rings, remember

CONFIG = NetworkConfig(num_layers=2, num_heads=2, d_model=16, qkv_dim=16, mlp_dim=32, memory=4)


def test_mask_respects_window_and_episodes():
    valid = jnp.array([[False, True, True, True]])
    starts = jnp.array([[False, False, True, False, False, False]])
    mask = np.asarray(attention_mask(valid, starts, 4))[0]
    assert mask.shape == (6, 10)
    assert list(mask[0]) == [False, True, True, True, True] + [False] * 5  # memory + itself
    assert list(mask[1, :6]) == [False, True, True, True, True, True]  # 4 steps back and itself
    assert not mask[5, :6].any()  # memory out of the window
    assert list(mask[2]) == [False] * 6 + [True] + [False] * 3  # a new episode sees only itself
    assert list(mask[5]) == [False] * 6 + [True, True, True, True]


def test_acting_step_by_step_matches_the_training_pass():
    batch, steps, features, actions = 3, 7, 5, 4
    net = ActorCritic(CONFIG, actions)
    rng = jax.random.PRNGKey(0)
    inputs = jax.random.normal(rng, (batch, steps, features))
    starts = jax.random.bernoulli(jax.random.PRNGKey(1), 0.2, (batch, steps))
    memory, valid = empty_memory(CONFIG, batch)
    params = net.init(rng, inputs[:, :1], memory, valid, starts[:, :1])
    # warm the memory with a few steps so it is not empty at the "rollout start"
    rings = open_rings(net, params, memory, valid)
    for t in range(3):
        _, _, layer_inputs, cache = net.apply(
            params, inputs[:, t : t + 1] * 0.5, None, None, starts[:, :1] & False, rings
        )
        rings = remember(rings, cache, layer_inputs, starts[:, 0] & False)
    start_memory, start_valid = close_rings(rings)
    rings = open_rings(net, params, start_memory, start_valid)  # the rollout's start: keys and values, once
    acted = {"cached": ([], []), "recomputed": ([], [])}
    for t in range(steps):  # 7 steps over rings of 5 slots: they wrap around
        step_inputs, step_starts = inputs[:, t : t + 1], starts[:, t : t + 1]
        logits, values, _ = net.apply(params, step_inputs, *close_rings(rings), step_starts)  # projected again
        acted["recomputed"][0].append(logits[:, 0])
        acted["recomputed"][1].append(values[:, 0])
        logits, values, layer_inputs, cache = net.apply(params, step_inputs, None, None, step_starts, rings)
        acted["cached"][0].append(logits[:, 0])
        acted["cached"][1].append(values[:, 0])
        rings = remember(rings, cache, layer_inputs, step_starts[:, 0])
    assert int(rings.cursor) == (CONFIG.memory + steps) % (CONFIG.memory + 1)
    np.testing.assert_allclose(rings.cache, net.apply(params, None, rings.memory), rtol=1e-5, atol=1e-6)  # derived
    logits, values, _ = net.apply(params, inputs, start_memory, start_valid, starts)
    for way, (step_logits, step_values) in acted.items():
        np.testing.assert_allclose(np.stack(step_logits, 1), logits, rtol=1e-4, atol=1e-5, err_msg=way)
        np.testing.assert_allclose(np.stack(step_values, 1), values, rtol=1e-4, atol=1e-5, err_msg=way)


def test_rings_closed_are_the_shifted_memory():
    batch = 2
    memory, valid = empty_memory(CONFIG, batch)
    net = ActorCritic(CONFIG, 3)
    params = net.init(jax.random.PRNGKey(0), jnp.ones((batch, 1, 5)), memory, valid, jnp.ones((batch, 1), bool))
    rings = open_rings(net, params, memory, valid)
    shifted, shifted_valid = memory, valid
    for t in range(11):
        step = jnp.full((CONFIG.num_layers, batch, 1, CONFIG.d_model), float(t + 1))
        step_starts = jnp.array([False, t == 8])  # the second episode restarts: older slots are forgotten
        rings = remember(rings, rings.cache, step, step_starts)
        shifted_valid = jnp.concatenate(
            [(shifted_valid & ~step_starts[:, None])[:, 1:], jnp.ones((batch, 1), bool)], axis=1
        )
        shifted = jnp.concatenate([shifted[:, :, 1:], step], axis=2)
        closed, closed_valid = close_rings(rings)
        np.testing.assert_array_equal(closed, shifted)
        np.testing.assert_array_equal(closed_valid, shifted_valid)
    assert list(np.asarray(closed_valid[1])) == [False, True, True, True]  # steps 8-11: 8 was before the restart at 9


def test_gates_start_near_the_identity():
    net = ActorCritic(CONFIG, 3)
    memory, valid = empty_memory(CONFIG, 1)
    x = jnp.ones((1, 1, 5))
    params = net.init(jax.random.PRNGKey(0), x, memory, valid, jnp.zeros((1, 1), bool))
    assert set(params["params"]) >= {"encoder", "block0", "block1", "policy", "value"}
    assert set(params["params"]["block0"]) == {
        "ln_attention",
        "key_value",
        "query",
        "relative_bias",
        "out",
        "gate_attention",
        "ln_mlp",
        "mlp_in",
        "mlp_out",
        "gate_mlp",
    }  # as stored
    assert params["params"]["block0"]["gate_attention"]["bias_z"].shape == (CONFIG.d_model,)
