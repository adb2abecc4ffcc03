"""Vectorised kernels of the compiled archive, for one environment (vmap for batches).

Shapes: K skills at dense positions 0..K-1, each with at most M conditions.
``conds[K, M]`` is True where condition i of skill k holds (padding is True),
``has_cond[K, M]`` marks real conditions, ``prereq[K, M]`` holds the dense position of
each condition's prerequisite (padding points at the skill itself).
"""

import jax
import jax.numpy as jnp


def next_skill(conds: jax.Array, prereq: jax.Array) -> jax.Array:
    """T(σ, s) of Eq. 2 for every skill at once: the prerequisite of the first unmet
    condition, or the skill itself when all hold. Shape [K]."""
    unmet = ~conds
    first = jnp.argmax(unmet, axis=1)
    any_unmet = jnp.any(unmet, axis=1)
    chosen = jnp.take_along_axis(prereq, first[:, None], axis=1)[:, 0]
    return jnp.where(any_unmet, chosen, jnp.arange(conds.shape[0]))


def traverse(step: jax.Array, target: jax.Array, depth) -> tuple[jax.Array, jax.Array]:
    """Apply T from ``target`` ``depth`` times (Eq. 2) and report whether the walk ended
    off a fixed point, i.e. on a prerequisite cycle. Returns (active, on_cycle).

    ``depth`` must be at least the longest prerequisite chain (the compiler derives it
    from the static prerequisite table); K always suffices.
    """
    # A loop, not an unrolled chain of gathers: XLA would fuse the producer of ``step``
    # into every gather of the chain and duplicate it at each level.
    active = jax.lax.fori_loop(0, jnp.maximum(1, depth), lambda _, node: step[node], target)
    return active, step[active] != active


def adaptive_scale(rho: jax.Array, alpha_max: float = 10.0) -> jax.Array:
    """α = min(1/ρ, α_max) per skill (Eq. 4); ρ = 0 gives α_max."""
    return jnp.minimum(1.0 / jnp.maximum(rho, 1.0 / alpha_max), alpha_max)


def satisfied_matrix(conds: jax.Array, has_cond: jax.Array, prereq: jax.Array) -> jax.Array:
    """N[j, k] = 1 iff some condition of skill j that names k as prerequisite holds
    (Algorithm 2, line 2). Shape [K, K]; for diagnostics and tests (the sampler uses the
    equivalent per-condition form in :func:`log_base_weights`)."""
    k = conds.shape[0]
    rows = jnp.broadcast_to(jnp.arange(k)[:, None], prereq.shape)
    return jnp.zeros((k, k), bool).at[rows, prereq].max(conds & has_cond)


def log_base_weights(
    conds: jax.Array,
    has_cond: jax.Array,
    prereq: jax.Array,
    first_mention: jax.Array,
    same_prereq: jax.Array,
    rho: jax.Array,
    eps: float,
) -> jax.Array:
    """log B_j = -Σ_k N_jk log(ρ_k + ε) (Eq. 3), without building N.

    ``first_mention[K, M]`` marks the first condition of a skill that names each distinct
    prerequisite and ``same_prereq[K, M, M]`` which conditions name the same one, so each
    N_jk = OR over those conditions is counted once.
    """
    sat = conds & has_cond
    any_sat = jnp.any(sat[:, None, :] & same_prereq, axis=-1)
    terms = jnp.where(first_mention & any_sat, jnp.log(rho[prereq] + eps), 0.0)
    return -jnp.sum(terms, axis=1)


def target_probabilities(
    log_weights: jax.Array, eligible: jax.Array, top_k: int, allowed: jax.Array | None = None
) -> jax.Array:
    """P_j ∝ F_K(B_j · I_j): keep the ``top_k`` largest base weights among eligible skills
    (I = success condition not yet met; only ``allowed`` skills, default all, can be),
    normalised. Uniform over the allowed skills when none is eligible."""
    allowed = jnp.ones_like(eligible) if allowed is None else allowed
    eligible = eligible & allowed
    masked = jnp.where(eligible, log_weights, -jnp.inf)
    k = min(top_k, log_weights.shape[0])
    threshold = jax.lax.top_k(masked, k)[0][-1]
    keep = eligible & (masked >= threshold)
    logits = jnp.where(keep, masked - jnp.max(jnp.where(keep, masked, -jnp.inf)), -jnp.inf)
    probs = jnp.where(keep, jnp.exp(logits), 0.0)
    total = probs.sum()
    uniform = allowed / jnp.maximum(1, allowed.sum())
    return jnp.where(total > 0, probs / jnp.where(total > 0, total, 1.0), uniform)


def sample_index(uniform: jax.Array, probs: jax.Array) -> jax.Array:
    """Inverse-CDF draw from ``probs`` with one uniform number in [0, 1)."""
    cdf = jnp.cumsum(probs)
    return jnp.minimum(jnp.searchsorted(cdf, uniform * cdf[-1], side="right"), probs.shape[0] - 1)
