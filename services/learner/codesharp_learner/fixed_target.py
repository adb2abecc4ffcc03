"""Benchmark evaluation as a pure function (§3.2): fixed-target rollouts of long episodes.

:func:`make_fixed_target_rollout` runs the current policy with one fixed top-level target
on seeded fresh worlds and folds every transition into a tracked value; a benchmark tracks
its milestones in order. (Learnability and zero-shot run on the training program itself,
:mod:`codesharp_learner.evaluator`; a benchmark's solver is new code at each evaluation,
so it has a program of its own.)
"""

import jax
import jax.numpy as jnp
from craftax.craftax.game_logic import craftax_step

from codesharp.config import NetworkConfig
from codesharp.evaluation.benchmarks import Benchmark, milestone_flags
from codesharp.evaluation.scoring import advance, start_progress
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.network import ActorCritic, empty_memory, open_rings
from codesharp_learner.ppo import policy_step


def make_fixed_target_rollout(
    network: NetworkConfig,
    env: SharpEnv,
    goals: jax.Array,
    episodes: int,
    max_steps: int,
    track,
    initial,
    min_health: float | None = None,
):
    """``run(params, rng, target) -> tracked``: the policy with ``target`` (a dense
    position) as the fixed top-level target of ``episodes`` fresh worlds from ``rng``, the
    active skill found by traversal (Eq. 2) every step, for ``max_steps`` steps.

    ``track(value, prev, cur, outcome, step, target) -> value`` folds each transition (``outcome``:
    the archive's :class:`SkillEval` on it, ``step`` 1-based) into the tracked value, which
    starts as ``initial`` (a pytree batched over episodes). ``min_health`` overrides the
    environment's health floor (0: the player can die; a dead player's world is frozen).
    """
    net = ActorCritic(network, env.num_actions)
    program, goals, tables = env.program, jnp.asarray(goals, jnp.float32), env.program.tables()
    active_of = jax.vmap(lambda conds, target: program.active(conds, target, tables), in_axes=(0, None))
    floor = env.config.min_health if min_health is None else min_health

    def game_step(rng, state, action):
        following = craftax_step(rng, state, action, env.params, env.env.static_env_params)[0]
        if floor > 0:
            return following.replace(player_health=jnp.maximum(following.player_health, floor))
        alive = state.player_health > 0  # without the floor, a dead player stays as it died
        return jax.tree.map(lambda new, old: jnp.where(alive, new, old), following, state)

    def run(params, rng, target):
        rng_reset, rng_run = jax.random.split(rng)
        obs, states = jax.vmap(env.env.reset_env, in_axes=(0, None))(jax.random.split(rng_reset, episodes), env.params)
        active, _ = active_of(program.evaluate(states, states).conds, target)
        rings = open_rings(net, params, *empty_memory(network, episodes))
        starts = jnp.ones((episodes,), bool)

        def body(carry, step_key):
            step, key = step_key
            states, obs, active, rings, starts, tracked = carry
            key_act, key_env = jax.random.split(key)
            inputs = jnp.concatenate([obs, goals[active]], axis=-1)
            action, _, _, rings = policy_step(net, params, inputs, rings, starts, key_act)
            following = jax.vmap(game_step)(jax.random.split(key_env, episodes), states, action)
            outcome = program.evaluate(states, following)
            tracked = track(tracked, states, following, outcome, step, target)
            active, _ = active_of(outcome.conds, target)
            obs = jax.vmap(env.env.get_obs)(following)
            return (following, obs, active, rings, jnp.zeros_like(starts), tracked), None

        carry = (states, obs, active, rings, starts, initial)
        steps = jnp.arange(1, max_steps + 1, dtype=jnp.int32)
        (*_, tracked), _ = jax.lax.scan(body, carry, (steps, jax.random.split(rng_run, max_steps)))
        return tracked

    return run


def make_benchmark(
    network: NetworkConfig,
    env: SharpEnv,
    goals: jax.Array,
    benchmark: Benchmark,
    episodes: int,
    max_steps: int,
    min_health: float | None = None,
):
    """``run(params, rng, solver) -> reached_at int[episodes, M]``: the step (1-based) at
    which each milestone of ``benchmark`` was reached in order, -1 where it was not, with
    the ``solver`` skill (a dense position) as every episode's fixed top-level target."""
    flags_of = jax.vmap(milestone_flags(benchmark))
    latches = benchmark.latches

    def track(progress, prev, cur, outcome, step, target):
        return advance(progress, flags_of(prev, cur), latches, step)

    initial = start_progress(episodes, len(benchmark.milestones))
    run = make_fixed_target_rollout(network, env, goals, episodes, max_steps, track, initial, min_health)
    return lambda params, rng, solver: run(params, rng, solver).reached_at
