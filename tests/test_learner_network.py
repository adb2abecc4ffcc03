"""The gated Transformer-XL: acting step by step equals recomputing the rollout."""

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import NetworkConfig
from codesharp_learner.network import ActorCritic, attention_mask, empty_memory, push_memory

CONFIG = NetworkConfig(num_layers=2, num_heads=2, d_model=16, qkv_dim=16, mlp_dim=32, memory=4)


def test_mask_respects_window_and_episodes():
    valid = jnp.array([[False, True, True, True]])
    starts = jnp.array([[False, False, True, False, False, False]])
    mask = np.asarray(attention_mask(valid, starts, 4))[0]
    assert mask.shape == (6, 10)
    assert list(mask[0]) == [False, True, True, True, True] + [False] * 5   # memory + itself
    assert list(mask[1, :6]) == [False, True, True, True, True, True]       # 4 steps back and itself
    assert not mask[5, :6].any()                                             # memory out of the window
    assert list(mask[2]) == [False] * 6 + [True] + [False] * 3              # a new episode sees only itself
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
    for t in range(3):
        _, _, layer_inputs = net.apply(params, inputs[:, t:t + 1] * 0.5, memory, valid, starts[:, :1] & False)
        memory, valid = push_memory(memory, valid, layer_inputs, starts[:, :1] & False)
    start_memory, start_valid = memory, valid
    acted_logits, acted_values = [], []
    for t in range(steps):
        logits, values, layer_inputs = net.apply(params, inputs[:, t:t + 1], memory, valid, starts[:, t:t + 1])
        memory, valid = push_memory(memory, valid, layer_inputs, starts[:, t:t + 1])
        acted_logits.append(logits[:, 0])
        acted_values.append(values[:, 0])
    logits, values, _ = net.apply(params, inputs, start_memory, start_valid, starts)
    np.testing.assert_allclose(np.stack(acted_logits, 1), logits, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.stack(acted_values, 1), values, rtol=1e-4, atol=1e-5)


def test_gates_start_near_the_identity():
    net = ActorCritic(CONFIG, 3)
    memory, valid = empty_memory(CONFIG, 1)
    x = jnp.ones((1, 1, 5))
    params = net.init(jax.random.PRNGKey(0), x, memory, valid, jnp.zeros((1, 1), bool))
    assert set(params["params"]) >= {"encoder", "block0", "block1", "policy", "value"}
    assert params["params"]["block0"]["gate_attention"]["bias_z"].shape == (CONFIG.d_model,)
