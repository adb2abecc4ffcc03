"""A gated Transformer-XL actor-critic in Flax (paper Table 8; Parisotto et al., 2020).

Each layer attends from the current step(s) over a memory of that layer's inputs at the
previous ``memory`` steps, with a learned relative-position bias per head (so acting one
step at a time and recomputing a whole rollout give identical outputs), pre-layer
normalisation, and GRU-style gates initialised near the identity (``gate_bias``). Memory
never crosses an episode start. The training pass runs over a rollout of ``T`` steps (the
gradient window), from the memory saved at the rollout's beginning; acting runs one step.

Acting caches the memory's keys and values: each layer's LayerNorm and key/value
projection of its memory are computed once per rollout, under the rollout's parameters
(:func:`open_rings`), and a step projects only its own position instead of all ``M + 1``.
The relative-position term is a bias per head and distance, independent of content, so the
cached step computes what recomputing the memory computes. The cache is derived from the
memory and the parameters, never stored.

Within a rollout the memory, its validity and the cache are :class:`Rings` of ``M + 1``
slots: a step first writes its own keys and values over the oldest slot (in place, where
the program owns the buffers: no shift of all ``M`` positions, no copy of the cache to
append one) and then attends over the whole ring, reading each slot's distance from the
cursor. :func:`close_rings` turns the rings back into the oldest-first memory of ``M``
positions that the training pass and a checkpoint use.
"""

import flax.linen as nn
import flax.struct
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
    """The relative distance of each of ``steps`` new positions to every position of
    ``memory`` remembered steps and the new ones (0 for the future, clipped at
    ``memory``): the index of Transformer-XL's relative position embedding, shape (steps,
    memory + steps)."""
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
    """One layer: attention over the memory (or a ring) and the steps, then the MLP, each
    behind a gate. Keys and values are two arrays, each heads first ([B, H, S, D/H]), so
    that each head's scores are one contiguous product over the positions and an acting
    step reads them where they are (no slice of a joint array to copy)."""

    config: NetworkConfig

    def setup(self):
        cfg = self.config
        self.ln_attention = nn.LayerNorm()
        self.key_value = nn.Dense(2 * cfg.qkv_dim, use_bias=False)
        self.query = nn.Dense(cfg.qkv_dim, use_bias=False)
        self.relative_bias = self.param("relative_bias", nn.initializers.zeros, (cfg.num_heads, cfg.memory + 1))
        self.out = nn.Dense(cfg.d_model)
        self.gate_attention = Gate(cfg.gate_bias)
        self.ln_mlp = nn.LayerNorm()
        self.mlp_in = nn.Dense(cfg.mlp_dim)
        self.mlp_out = nn.Dense(cfg.d_model)
        self.gate_mlp = Gate(cfg.gate_bias)

    def keys_values(self, x):
        """[B, S, D] -> (keys, values), each [B, H, S, D/H], of ``x``'s positions."""
        return self._by_head(self.key_value(self.ln_attention(x)))

    def __call__(self, x, memory, mask, distance):
        """The training pass: steps ``x`` [B, T, D] attending over ``memory`` [B, M, D] and
        themselves. The memory's keys and values and the steps' own are attended apart, so
        no copy of the memory's M positions is made to append the steps'."""
        normed = self.ln_attention(x)
        (memory_k, memory_v), (new_k, new_v) = self.keys_values(memory), self._by_head(self.key_value(normed))
        q = self._queries(normed)
        scores = jnp.concatenate(
            [jnp.einsum("bhtd,bhsd->bhts", q, memory_k), jnp.einsum("bhtd,bhsd->bhts", q, new_k)], axis=-1
        )
        weights = self._weights(scores, mask, distance)
        memory_size = memory.shape[1]
        attended = jnp.einsum("bhts,bhsd->bhtd", weights[..., :memory_size], memory_v) + jnp.einsum(
            "bhts,bhsd->bhtd", weights[..., memory_size:], new_v
        )
        return self._after_attention(x, attended)

    def attend(self, x, keys, values, mask, distance):
        """One acting step: ``x`` [B, 1, D] attending over the ring's ``keys`` and
        ``values`` [B, H, S, D/H], the memory's with the step's own already written in."""
        q = self._queries(self.ln_attention(x))
        weights = self._weights(jnp.einsum("bhtd,bhsd->bhts", q, keys), mask, distance)
        return self._after_attention(x, jnp.einsum("bhts,bhsd->bhtd", weights, values))

    def _by_head(self, kv):  # [B, S, 2 * qkv] -> ([B, H, S, D/H], [B, H, S, D/H])
        cfg = self.config
        kv = kv.reshape(*kv.shape[:2], 2, cfg.num_heads, cfg.qkv_dim // cfg.num_heads)
        return kv[:, :, 0].transpose(0, 2, 1, 3), kv[:, :, 1].transpose(0, 2, 1, 3)

    def _queries(self, normed):  # [B, T, D] -> [B, H, T, D/H]
        cfg = self.config
        q = self.query(normed)
        return q.reshape(*q.shape[:2], cfg.num_heads, cfg.qkv_dim // cfg.num_heads).transpose(0, 2, 1, 3)

    def _weights(self, scores, mask, distance):
        """Softmax over the keys of the scores [B, H, T, S], with the relative-position bias
        per head and ``distance`` [T, S], where ``mask`` [B, T, S] lets a query see a key."""
        head_dim = self.config.qkv_dim // self.config.num_heads
        logits = jnp.where(mask[:, None], scores / jnp.sqrt(head_dim) + self.relative_bias[:, distance], -1e9)
        return nn.softmax(logits, axis=-1)

    def _after_attention(self, x, attended):
        attended = attended.transpose(0, 2, 1, 3).reshape(*x.shape[:2], self.config.qkv_dim)
        x = self.gate_attention(x, nn.relu(self.out(attended)))
        y = self.mlp_out(nn.relu(self.mlp_in(self.ln_mlp(x))))
        return self.gate_mlp(x, nn.relu(y))


class Rings(flax.struct.PyTreeNode):
    """The memory within a rollout, in rings of ``M + 1`` slots (:func:`open_rings`)."""

    memory: jax.Array  # [L, B, M+1, D] layer inputs
    valid: jax.Array  # [B, M+1] slots of the current episode
    cache: tuple  # per layer (keys, values) [B, H, M+1, D/H] under the rollout's parameters
    cursor: jax.Array  # the slot the next step writes: the oldest


def written_valid(valid, starts, cursor):
    """The ring's validity once a step is written at ``cursor``: an episode start
    (``starts`` [B]) forgets every older slot."""
    valid = valid & ~starts[:, None]
    return jax.lax.dynamic_update_slice_in_dim(valid, jnp.ones_like(valid[:, :1]), cursor, axis=1)


class ActorCritic(nn.Module):
    """Inputs [B, T, F] (observation ⊕ goal embedding) -> logits [B, T, A], values [B, T]
    and the layer inputs [L, B, T, D] that extend the memory. The training pass attends
    over ``memory`` [L, B, M, D] (``memory_valid`` [B, M]) and the steps; an acting step
    (T = 1) attends over ``rings`` instead and also returns the rings' cache with its own
    keys and values written in. With ``inputs`` None: per layer the (keys, values)
    [B, H, M, D/H] of ``memory``."""

    config: NetworkConfig
    num_actions: int

    @nn.compact
    def __call__(self, inputs, memory, memory_valid=None, starts=None, rings: "Rings | None" = None):
        cfg = self.config
        blocks = [Block(cfg, name=f"block{layer}") for layer in range(cfg.num_layers)]
        if inputs is None:
            return tuple(block.keys_values(memory[layer]) for layer, block in enumerate(blocks))
        x = nn.relu(nn.Dense(cfg.d_model, name="encoder")(inputs))
        layer_inputs = []
        if rings is None:
            mask = attention_mask(memory_valid, starts, cfg.memory)
            distance = distances(memory.shape[2], inputs.shape[1])
            for layer, block in enumerate(blocks):
                layer_inputs.append(x)
                x = block(x, memory[layer], mask, distance)
        else:
            slots = rings.valid.shape[1]
            mask = written_valid(rings.valid, starts[:, 0], rings.cursor)[:, None]  # [B, 1, M+1]
            distance = ((rings.cursor - jnp.arange(slots)) % slots)[None]  # [1, M+1]: 0 is the step itself
            cache = []
            for layer, block in enumerate(blocks):
                layer_inputs.append(x)
                keys, values = (
                    jax.lax.dynamic_update_slice_in_dim(ring, step, rings.cursor, axis=2)
                    for ring, step in zip(rings.cache[layer], block.keys_values(x), strict=True)
                )
                cache.append((keys, values))
                x = block.attend(x, keys, values, mask, distance)
        hidden = nn.LayerNorm(name="ln_out")(x)
        actor = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01), name="policy")(
            nn.relu(nn.Dense(cfg.d_model, name="policy_hidden")(hidden))
        )
        critic = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="value")(
            nn.relu(nn.Dense(cfg.d_model, name="value_hidden")(hidden))
        )
        if rings is None:
            return actor, critic[..., 0], jnp.stack(layer_inputs)
        return actor, critic[..., 0], jnp.stack(layer_inputs), tuple(cache)


def empty_memory(config: NetworkConfig, batch: int) -> tuple[jax.Array, jax.Array]:
    """(memory [L, B, M, D] zeros, memory_valid [B, M] False)."""
    return (
        jnp.zeros((config.num_layers, batch, config.memory, config.d_model), jnp.float32),
        jnp.zeros((batch, config.memory), bool),
    )


def open_rings(net: ActorCritic, params, memory, memory_valid) -> Rings:
    """The rings of a rollout's start: the oldest-first ``memory`` in slots 0..M-1, its keys
    and values under ``params`` (once per rollout), and an empty slot M that the first step
    writes."""
    pad = lambda a, axis: jnp.concatenate(  # noqa: E731
        [a, jnp.zeros_like(jax.lax.slice_in_dim(a, 0, 1, axis=axis))], axis=axis
    )
    cache = jax.tree.map(lambda a: pad(a, 2), net.apply(params, None, memory))
    return Rings(pad(memory, 2), pad(memory_valid, 1), cache, jnp.asarray(memory.shape[2], jnp.int32))


def remember(rings: Rings, cache, layer_inputs, starts) -> Rings:
    """The rings after an acting step: ``cache`` (the network's, the step written in), the
    step's ``layer_inputs`` [L, B, 1, D] written over the oldest slot, validity after an
    episode start (``starts`` [B]), the next cursor."""
    memory = rings.memory
    for layer, written in enumerate(layer_inputs):  # layer by layer: each write in place
        memory = jax.lax.dynamic_update_slice(memory, written[None], (layer, 0, rings.cursor, 0))
    return Rings(
        memory, written_valid(rings.valid, starts, rings.cursor), cache, (rings.cursor + 1) % rings.valid.shape[1]
    )


def close_rings(rings: Rings) -> tuple[jax.Array, jax.Array]:
    """(memory [L, B, M, D], valid [B, M]): the ``M`` newest slots, oldest first."""
    memory = jnp.roll(rings.memory, -rings.cursor, axis=2)[:, :, 1:]
    return memory, jnp.roll(rings.valid, -rings.cursor, axis=1)[:, 1:]
