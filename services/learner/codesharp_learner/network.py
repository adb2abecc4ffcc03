"""A gated Transformer-XL actor-critic in Flax (paper Table 8; Parisotto et al., 2020).

Each layer attends from the current step(s) over a memory of that layer's inputs at the
previous ``memory`` steps, with a learned relative-position bias per head (so acting one
step at a time and recomputing a whole rollout give identical outputs), pre-layer
normalisation, and GRU-style gates initialised near the identity (``gate_bias``). Memory
never crosses an episode start. The same code runs a single acting step (``T = 1``) and
the training pass over a rollout of ``T`` steps (the gradient window), which starts from
the memory saved at the rollout's beginning.

Acting caches the memory's keys and values: each layer's LayerNorm and key/value
projection of its memory (:func:`memory_cache`, once per rollout, under the rollout's
parameters) are kept beside the memory and extended by one position per step
(:func:`push_cache`), so a step projects only its own position instead of all ``M + 1``.
The relative-position term is a bias per head and distance, independent of content, so the
cached step computes what recomputing the memory computes. The cache is derived from the
memory and the parameters, never stored.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp

from codesharp.config import NetworkConfig


def attention_mask(memory_valid: jax.Array, starts: jax.Array, window: int) -> jax.Array:
    """[B, T, M+T] bool: query t may see key j when j is within ``window`` steps back and
    in the same episode. ``memory_valid`` [B, M]: memory slots of the current episode;
    ``starts`` [B, T]: an episode starts at step t (earlier keys are cut off)."""
    m, t = memory_valid.shape[1], starts.shape[1]
    episode = jnp.cumsum(starts.astype(jnp.int32), axis=1)  # [B, T]
    key_episode = jnp.concatenate([jnp.where(memory_valid, 0, -1), episode], axis=1)  # [B, M+T]
    query_pos = m + jnp.arange(t)
    distance = query_pos[:, None] - jnp.arange(m + t)[None, :]  # [T, M+T]
    in_window = (distance >= 0) & (distance <= window)
    return in_window[None] & (episode[:, :, None] == key_episode[:, None, :])


def distances(memory: int, steps: int) -> jax.Array:
    query_pos = memory + jnp.arange(steps)
    return jnp.clip(query_pos[:, None] - jnp.arange(memory + steps)[None, :], 0, memory)


class Gate(nn.Module):
    """GRU-type gate: ``x`` the residual stream, ``y`` the sublayer output. The three
    projections of ``y`` (and the two of ``x`` that do not depend on ``r``) are fused into
    one wide matmul each, which runs faster than five narrow ones."""

    bias: float

    @nn.compact
    def __call__(self, x, y):
        dim = x.shape[-1]
        wr_y, wz_y, wg_y = jnp.split(nn.Dense(3 * dim, use_bias=False, name="w")(y), 3, axis=-1)
        ur_x, uz_x = jnp.split(nn.Dense(2 * dim, use_bias=False, name="u")(x), 2, axis=-1)
        bias_z = self.param("bias_z", nn.initializers.zeros, (dim,))
        r = nn.sigmoid(wr_y + ur_x)
        z = nn.sigmoid(wz_y + uz_x + bias_z - self.bias)
        h = jnp.tanh(wg_y + nn.Dense(dim, use_bias=False, name="ug")(r * x))
        return (1.0 - z) * x + z * h


class Block(nn.Module):
    config: NetworkConfig

    @nn.compact
    def __call__(self, x, memory, mask=None, distance=None, cache=None):
        """(output [B, T, D], the keys and values of ``x``'s positions [B, T, 2 * qkv]) for
        steps ``x`` attending over ``memory`` [B, M, D], whose keys and values ``cache``
        holds when given. With ``x`` None: the keys and values of ``memory``, what a
        cache holds."""
        cfg = self.config
        heads, head_dim = cfg.num_heads, cfg.qkv_dim // cfg.num_heads
        norm = nn.LayerNorm(name="ln_attention")
        key_value = nn.Dense(2 * cfg.qkv_dim, use_bias=False, name="key_value")
        if x is None:
            return key_value(norm(memory))
        queries_in = norm(x)
        new_kv = key_value(queries_in)
        memory_kv = key_value(norm(memory)) if cache is None else cache
        split = lambda a: a.reshape(*a.shape[:2], heads, head_dim)  # noqa: E731
        q = split(nn.Dense(cfg.qkv_dim, use_bias=False, name="query")(queries_in))
        # The memory's keys and values and the steps' own, attended apart: no copy of the
        # memory's (or the cache's) M positions is made to append the steps'.
        (k_memory, v_memory), (k_new, v_new) = (map(split, jnp.split(kv, 2, axis=-1)) for kv in (memory_kv, new_kv))
        bias = self.param("relative_bias", nn.initializers.zeros, (heads, cfg.memory + 1))
        scores = jnp.concatenate([jnp.einsum("bthd,bshd->bhts", q, k_memory), jnp.einsum("bthd,bshd->bhts", q, k_new)],
                                 axis=-1)
        logits = jnp.where(mask[:, None], scores / jnp.sqrt(head_dim) + bias[:, distance], -1e9)
        weights = nn.softmax(logits, axis=-1)
        memory_size = memory_kv.shape[1]
        attended = (jnp.einsum("bhts,bshd->bthd", weights[..., :memory_size], v_memory)
                    + jnp.einsum("bhts,bshd->bthd", weights[..., memory_size:], v_new)).reshape(*x.shape[:2], cfg.qkv_dim)
        x = Gate(cfg.gate_bias, name="gate_attention")(x, nn.relu(nn.Dense(cfg.d_model, name="out")(attended)))
        y = nn.LayerNorm(name="ln_mlp")(x)
        y = nn.Dense(cfg.d_model, name="mlp_out")(nn.relu(nn.Dense(cfg.mlp_dim, name="mlp_in")(y)))
        return Gate(cfg.gate_bias, name="gate_mlp")(x, nn.relu(y)), new_kv


class ActorCritic(nn.Module):
    """Inputs [B, T, F] (observation ⊕ goal embedding) -> logits [B, T, A], values [B, T],
    the layer inputs [L, B, T, D] that extend the memory and their keys and values
    [L, B, T, 2 * qkv] that extend a cache (``cache`` [L, B, M, 2 * qkv]: the memory's, to
    use instead of projecting it). With ``inputs`` None: the cache of ``memory``."""

    config: NetworkConfig
    num_actions: int

    @nn.compact
    def __call__(self, inputs, memory, memory_valid=None, starts=None, cache=None):
        cfg = self.config
        if inputs is None:
            return jnp.stack([Block(cfg, name=f"block{layer}")(None, memory[layer]) for layer in range(cfg.num_layers)])
        mask = attention_mask(memory_valid, starts, cfg.memory)
        distance = distances(memory.shape[2], inputs.shape[1])
        x = nn.relu(nn.Dense(cfg.d_model, name="encoder")(inputs))
        layer_inputs, keys_values = [], []
        for layer in range(cfg.num_layers):
            layer_inputs.append(x)
            x, kv = Block(cfg, name=f"block{layer}")(x, memory[layer], mask, distance,
                                                      None if cache is None else cache[layer])
            keys_values.append(kv)
        hidden = nn.LayerNorm(name="ln_out")(x)
        actor = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01), name="policy")(
            nn.relu(nn.Dense(cfg.d_model, name="policy_hidden")(hidden)))
        critic = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="value")(
            nn.relu(nn.Dense(cfg.d_model, name="value_hidden")(hidden)))
        return actor, critic[..., 0], jnp.stack(layer_inputs), jnp.stack(keys_values)


def empty_memory(config: NetworkConfig, batch: int) -> tuple[jax.Array, jax.Array]:
    """(memory [L, B, M, D] zeros, memory_valid [B, M] False)."""
    return (jnp.zeros((config.num_layers, batch, config.memory, config.d_model), jnp.float32),
            jnp.zeros((batch, config.memory), bool))


def memory_cache(net: ActorCritic, params, memory) -> jax.Array:
    """The keys and values [L, B, M, 2 * qkv] of ``memory`` under ``params``."""
    return net.apply(params, None, memory)


def push_cache(cache, keys_values):
    """Append one step's keys and values [L, B, 1, 2 * qkv] (validity is the memory's)."""
    return jnp.concatenate([cache[:, :, 1:], keys_values], axis=2)


def push_memory(memory, memory_valid, layer_inputs, starts):
    """Append one step's layer inputs [L, B, 1, D]; an episode start forgets the old memory."""
    memory_valid = memory_valid & ~starts[:, :1]
    memory = jnp.concatenate([memory[:, :, 1:], layer_inputs], axis=2)
    memory_valid = jnp.concatenate([memory_valid[:, 1:], jnp.ones_like(memory_valid[:, :1])], axis=1)
    return memory, memory_valid
