"""The learner's evaluations: zero-shot (paper §2.4) and learnability (§2.3).

Zero-shot: the current policy with one fixed target skill.

``make_zero_shot(network, env, goals, episodes, max_steps)`` returns a pure
``evaluate(params, rng, target) -> per-episode success [episodes]``: fresh worlds from
``rng`` (pass the same key to compare an elite with its mutation on the same worlds), the
target fixed, the active skill found by traversal (Eq. 2) every step, and an episode
counted as a success when the target's success condition held within ``max_steps``.
"""

import math

import jax
import jax.numpy as jnp

from codesharp.config import NetworkConfig, PPOConfig
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.network import ActorCritic, empty_memory
from codesharp_learner.ppo import make_train, policy_step, repeated


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def make_zero_shot(network: NetworkConfig, env: SharpEnv, goals: jax.Array, episodes: int, max_steps: int):
    net = ActorCritic(network, env.num_actions)
    program, goals = env.program, jnp.asarray(goals, jnp.float32)
    active_of = jax.vmap(program.active, in_axes=(0, None))

    def evaluate(params, rng, target):
        rng_reset, rng_run = jax.random.split(rng)
        obs, states = jax.vmap(env.env.reset_env, in_axes=(0, None))(jax.random.split(rng_reset, episodes), env.params)
        active, _ = active_of(jax.vmap(program.evaluate)(states, states).conds, target)
        memory, valid = empty_memory(network, episodes)
        starts = jnp.ones((episodes,), bool)

        def body(carry, key):
            states, obs, active, memory, valid, starts, succeeded = carry
            key_act, key_env = jax.random.split(key)
            inputs = jnp.concatenate([obs, goals[active]], axis=-1)
            action, _, _, memory, valid = policy_step(net, params, inputs, memory, valid, starts, key_act)
            following = jax.vmap(env._craftax_step)(jax.random.split(key_env, episodes), states, action)
            outcome = jax.vmap(program.evaluate)(states, following)
            succeeded = succeeded | outcome.success[:, target]
            active, _ = active_of(outcome.conds, target)
            obs = jax.vmap(env.env.get_obs)(following)
            return (following, obs, active, memory, valid, jnp.zeros_like(starts), succeeded), None

        carry = (states, obs, active, memory, valid, starts, jnp.zeros((episodes,), bool))
        (*_, succeeded), _ = jax.lax.scan(body, carry, jax.random.split(rng_run, max_steps))
        return succeeded

    return evaluate


def make_learnability(network: NetworkConfig, ppo: PPOConfig, env: SharpEnv, goals: jax.Array, updates: int):
    """Learnability (paper §2.3): ``run(params, opt_state, rng) -> (successes, attempts)``
    per candidate while one copy of the agent (``params``, ``opt_state``) trains
    ``updates`` PPO updates on the candidates. ``env`` must have the candidates as
    ``fixed_targets`` (split across environments; with ``open_ended=False`` an episode is
    one attempt)."""
    targets = jnp.asarray(env.config.fixed_targets, jnp.int32)
    if not env.config.fixed_targets:
        raise ValueError("the learnability environment needs the candidates as fixed_targets")
    init, update, *_ = make_train(network, ppo, env, goals)
    train = repeated(update, updates)

    def run(params, opt_state, rng):
        _, metrics = train(init(rng, params, opt_state))
        return metrics.successes[:, targets].sum(0), metrics.attempts[:, targets].sum(0)

    return run
