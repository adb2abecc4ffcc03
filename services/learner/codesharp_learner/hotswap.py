"""Hot-swapping the archive under a running learner (ARCHITECTURE: the learner keeps
parameters, optimiser state and episode state across a new archive).

The archive is a *selection* of a program's slots, so a swap is either a new selection of
the same compiled program (candidates accepted, a mutation promoted: nothing recompiles)
or a move to another program. Kept as they are: parameters, optimiser state,
Transformer-XL memory, the Craftax worlds and observations, episode step counts, RNG and
update count. Remapped by stable skill index: each environment's target (a target that left
the archive is redrawn uniformly and its attempt restarts), the skills completed this
episode and the success-rate counts (new skills start from the prior, or from the counts of
the rate measured for them: ``seeded``). Recomputed before
the next action (the state is marked for :meth:`~codesharp.sharp.wrapper.SharpEnv.rebind`):
the conditions and active skill of every environment (a reset-pool world's conditions are
evaluated at every step anyway).
"""

from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from codesharp.sharp.compiler import ArchiveProgram, Tables
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.ppo import TrainState


def slot_map(
    old: ArchiveProgram, old_selected: Sequence[int], new: ArchiveProgram, new_selected: Sequence[int]
) -> np.ndarray:
    """For each old slot, the new slot of the same skill (both selected), or -1."""
    where = {new.indices[p]: p for p in new_selected}
    mapping = np.full(old.num_skills, -1, np.int32)
    for p in old_selected:
        mapping[p] = where.get(old.indices[p], -1)
    return mapping


def _remap_columns(values: jnp.ndarray, mapping: np.ndarray, width: int, fill) -> jnp.ndarray:
    """[..., C_old] -> [..., C_new] along ``mapping`` (old slot -> new slot); others ``fill``."""
    source = np.full(width, -1, np.int32)
    for old_slot, new_slot in enumerate(mapping):
        if new_slot >= 0:
            source[new_slot] = old_slot
    taken = jnp.take(values, jnp.asarray(np.maximum(source, 0)), axis=-1)
    return jnp.where(jnp.asarray(source >= 0), taken, jnp.asarray(fill, values.dtype))


def swap_archive(
    state: TrainState,
    old: ArchiveProgram,
    old_selected: Sequence[int],
    env: SharpEnv,
    new_selected: Sequence[int],
    tables: Tables,
    goals: np.ndarray,
    seeded: Mapping[int, tuple[float, float]] | None = None,
) -> TrainState:
    """``state`` (trained on ``old_selected`` slots of ``old``) carried over to the
    ``new_selected`` slots (``tables``) of ``env``'s program, with per-slot ``goals``;
    ``seeded``: new slot -> (successes, attempts) replacing the counts there."""
    new = env.program
    mapping = slot_map(old, old_selected, new, new_selected)
    sharp = state.env_state
    target = jnp.asarray(np.append(mapping, -1))[jnp.where(sharp.target >= 0, sharp.target, mapping.shape[0])]
    sharp = sharp.replace(
        target=target,
        completed=_remap_columns(sharp.completed, mapping, new.num_skills, False),
        tables=Tables(*(jnp.asarray(x) for x in tables)),
        rebind=jnp.asarray(True),
    )
    state = state.replace(
        env_state=sharp,
        goals=jnp.asarray(goals, jnp.float32),
        rho_successes=_remap_columns(state.rho_successes, mapping, new.num_skills, 0.0),
        rho_attempts=_remap_columns(state.rho_attempts, mapping, new.num_skills, 0.0),
    )
    return seed_counts(state, seeded or {})


def seed_counts(state: TrainState, seeded: Mapping[int, tuple[float, float]]) -> TrainState:
    """``state`` with the success-rate counts of each slot in ``seeded`` set to its
    (successes, attempts)."""
    if not seeded:
        return state
    slots = jnp.asarray(list(seeded), jnp.int32)
    successes, attempts = (jnp.asarray(values, jnp.float32) for values in zip(*seeded.values(), strict=True))
    return state.replace(
        rho_successes=state.rho_successes.at[slots].set(successes),
        rho_attempts=state.rho_attempts.at[slots].set(attempts),
    )
