"""Hot-swapping the archive under a running learner (ARCHITECTURE: the learner keeps
parameters, optimiser state and episode state across a recompiled archive).

Kept as they are: parameters, optimiser state, Transformer-XL memory, the Craftax worlds
and observations, episode step counts, RNG and update count. Remapped by stable skill
index: each environment's target (a target that left the archive is replaced by a uniform
draw and its attempt restarts), the skills completed this episode, and the success-rate
counts (new skills start from the prior). Recomputed with the new program: the
conditions and active skill of every environment, and the conditions of every reset-pool
world.
"""

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.sharp.compiler import ArchiveProgram
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.ppo import TrainState


def position_map(old: ArchiveProgram, new: ArchiveProgram) -> np.ndarray:
    """For each old dense position, the new dense position of the same skill, or -1."""
    where = {index: p for p, index in enumerate(new.indices)}
    return np.array([where.get(index, -1) for index in old.indices], np.int32)


def _remap_columns(values: jax.Array, old: ArchiveProgram, new: ArchiveProgram, fill) -> jax.Array:
    """[..., K_old] -> [..., K_new] by skill index; new skills get ``fill``."""
    where = {index: p for p, index in enumerate(old.indices)}
    source = np.array([where.get(index, -1) for index in new.indices], np.int32)
    taken = jnp.take(values, jnp.asarray(np.maximum(source, 0)), axis=-1)
    return jnp.where(jnp.asarray(source >= 0), taken, jnp.asarray(fill, values.dtype))


def swap_archive(state: TrainState, old: ArchiveProgram, env: SharpEnv, rng) -> TrainState:
    """``state`` (trained on ``old``) carried over to ``env``'s archive."""
    new = env.program
    sharp = state.env_state
    n = env.config.num_envs
    mapped = jnp.asarray(position_map(old, new))[sharp.target]
    kept = mapped >= 0
    target = jnp.where(kept, mapped, env.first_targets(jax.random.uniform(rng, (n,))))

    @jax.jit
    def evaluate(worlds):
        return new.evaluate(worlds, worlds)

    conds = evaluate(sharp.env_state).conds
    active, _ = jax.vmap(new.active)(conds, target)
    pool_conds = evaluate(sharp.pool.states).conds
    sharp = sharp.replace(
        target=target,
        active=active,
        target_steps=jnp.where(kept, sharp.target_steps, 0),
        completed=_remap_columns(sharp.completed, old, new, False),
        pool=sharp.pool.replace(conds=pool_conds),
    )
    return state.replace(
        env_state=sharp,
        active=active,
        rho_successes=_remap_columns(state.rho_successes, old, new, 0.0),
        rho_attempts=_remap_columns(state.rho_attempts, old, new, 0.0),
    )
