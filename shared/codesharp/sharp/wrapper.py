"""The SHARP training environment (paper §2.5, Algorithm 2) over batched Craftax.

Each environment pursues a target skill. Every step the archive program evaluates all
skills on the transition, the agent is rewarded α(active)·r_active (Eq. 4), and the
active skill for the next action is found by traversing from the target (Eq. 2). A target
is replaced after its success or ``target_timeout`` steps, by prerequisite-aware sampling
(Eq. 3, state filter, top-K); an episode ends when every skill has been completed as a
target or after ``episode_length`` steps, and starts with a uniformly sampled target.

Resets are optimistic: finished environments take a world from a small pool of fresh
worlds (each evaluated once by the archive), and the pool regenerates one world in a step
only when some environment finished, so world generation costs almost nothing in
open-ended training. Observations are taken once per step, after the resets (so the
reset worlds are updated in place, never copied whole). Survival: after every step the player's health is raised to at
least ``min_health`` (so hunger, thirst, fatigue and damage never end an episode), the
"minimum health threshold" of paper §3.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from craftax.craftax.game_logic import craftax_step
from craftax.craftax_env import make_craftax_env_from_name
from flax import struct

from codesharp.config import SharpEnvConfig
from codesharp.sharp import kernels
from codesharp.sharp.compiler import ArchiveProgram

from codesharp.sharp.artifact import ENV_NAME


@struct.dataclass
class ResetPool:
    states: Any  # EnvState batched over the pool
    conds: jax.Array  # [P, K, M] every skill's conditions on each pool world
    cursor: jax.Array


@struct.dataclass
class SharpEnvState:
    env_state: Any  # EnvState batched over environments
    target: jax.Array  # [N] dense skill positions
    active: jax.Array  # [N]
    target_steps: jax.Array  # [N] steps spent on the current target
    episode_steps: jax.Array  # [N]
    completed: jax.Array  # [N, K] skills completed as targets this episode
    pending_reset: jax.Array  # [N] finished but not reset yet (more than the reset slots)
    pool: ResetPool


class StepInfo(NamedTuple):
    target: jax.Array  # the target the step was taken for
    target_finished: jax.Array  # that target's attempt ended (success or timeout)
    target_success: jax.Array
    active_success: jax.Array
    on_cycle: jax.Array  # the traversal for the next step met a prerequisite cycle
    invalid_rewards: jax.Array  # [K] environments in which each skill's reward was not finite (counted as 0)


class TimeStep(NamedTuple):
    obs: jax.Array  # [N, D] observation for the next action
    active: jax.Array  # [N] active skill for the next action (dense position)
    reward: jax.Array  # [N]
    done: jax.Array  # [N] an episode ended (obs is the new episode's first)
    info: StepInfo


def sample_state(seed: int = 0):
    """One real (unbatched) Craftax state from a world reset, to check skills against."""
    env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
    return env.reset_env(jax.random.PRNGKey(seed), env.default_params)[1]


def _isolated(live, fn, *args):
    """``fn(*args)``, compiled as its own XLA computation (a conditional whose predicate
    ``live`` is always True at run time but unknown to the compiler).

    Measured on this code: fused into the loop body beside the Craftax step, the archive
    program and the kernels took 7-8 s more to compile at K=100 than the same ops behind
    this boundary, which costs nothing at run time. ``fn`` is traced once, under jit, for
    both its output shapes and the live branch.
    """
    traced = jax.jit(fn)

    def dead(*_args):
        return jax.tree_util.tree_map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), jax.eval_shape(traced, *args))

    return jax.lax.cond(live, traced, dead, *args)


class SharpEnv:
    """Batched SHARP environment for one compiled archive; ``reset``/``step`` are pure."""

    def __init__(self, program: ArchiveProgram, config: SharpEnvConfig = SharpEnvConfig()):
        if any(t >= program.num_skills for t in config.fixed_targets):
            raise ValueError(f"fixed_targets {config.fixed_targets} name positions outside this {program.num_skills}-skill archive")
        self.program = program
        self.config = config
        self.env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
        self.params = self.env.default_params
        self.num_skills = program.num_skills
        # Every use below shares this one trace of the archive (batched transitions).
        self._evaluate = jax.jit(program.evaluate)

    @property
    def num_actions(self) -> int:
        return self.env.num_actions

    @property
    def obs_size(self) -> int:
        return int(self.env.observation_space(self.params).shape[0])

    # -- pieces

    def _craftax_step(self, rng, state, action):
        state, _env_reward = craftax_step(rng, state, action, self.params, self.env.static_env_params)
        if self.config.min_health > 0:
            state = state.replace(player_health=jnp.maximum(state.player_health, self.config.min_health))
        return state

    def _fresh_worlds(self, rng, count: int):
        """``count`` new worlds and every skill's conditions on them: (states, conds)."""
        _, states = jax.vmap(self.env.reset_env, in_axes=(0, None))(jax.random.split(rng, count), self.params)
        return states, self._evaluate(states, states).conds

    def _refresh_pool(self, rng, pool: ResetPool) -> ResetPool:
        """Replace the oldest pool world with a fresh one. Unbatched on purpose: world
        generation compiles about 2 s faster without a vmap of one. Its observation is
        not kept (the step observes every environment after its resets), and only the
        conditions are (a new episode's first target is uniform, its first active skill
        needs them), so the program holds neither a second observation function nor a
        second copy of the success conditions."""
        _, world = self.env.reset_env(rng, self.params)
        single = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf)[None], world)
        conds = self._evaluate(single, single).conds[0]
        slot = pool.cursor

        def put(stack, fresh):
            return jax.lax.dynamic_update_index_in_dim(stack, fresh, slot, 0)

        return ResetPool(
            states=jax.tree_util.tree_map(put, pool.states, world),
            conds=put(pool.conds, conds),
            cursor=(slot + 1) % self.config.reset_pool,
        )

    def _sample_next(self, uniform, conds, success, rho):
        """Next target of one environment from one uniform number (Eq. 3 or uniform)."""
        if not self.config.opportunistic_sampling:
            return self.uniform_skill(uniform)
        log_b = self.program.log_base_weights(conds, rho, self.config.eps)
        probs = kernels.target_probabilities(log_b, ~success, self.config.top_k)
        return kernels.sample_index(uniform, probs)

    def uniform_skill(self, uniform):
        """A skill drawn uniformly from one uniform number."""
        return jnp.minimum((uniform * self.num_skills).astype(jnp.int32), self.num_skills - 1)

    def fixed_lanes(self) -> jax.Array:
        """[N] environment i's fixed target ``fixed_targets[i % len]``."""
        fixed = jnp.asarray(self.config.fixed_targets, jnp.int32)
        return fixed[jnp.arange(self.config.num_envs) % len(self.config.fixed_targets)]

    def first_targets(self, uniform) -> jax.Array:
        """[N] targets of fresh episodes: uniform, or the fixed ones."""
        return self.fixed_lanes() if self.config.fixed_targets else self.uniform_skill(uniform)

    def _optimistic_reset(self, rng, uniforms, finished, pool, env_state, conds):
        """Reset at most ``reset_slots`` finished environments to pool worlds, refreshing
        one pool world when any is taken. Returns (done, pool, env_state, conds) with the
        reset environments' worlds and conditions replaced."""
        cfg = self.config
        slots = jnp.nonzero(finished, size=cfg.reset_slots, fill_value=cfg.num_envs)[0]
        done = jnp.zeros(cfg.num_envs, bool).at[slots].set(True, mode="drop")
        pool = jax.lax.cond(jnp.any(done), self._refresh_pool, lambda _rng, p: p, rng, pool)
        picks = jnp.minimum((uniforms[: cfg.reset_slots] * cfg.reset_pool).astype(jnp.int32), cfg.reset_pool - 1)

        def reset_into(current, fresh_stack):
            return current.at[slots].set(fresh_stack[picks], mode="drop")

        return done, pool, jax.tree_util.tree_map(reset_into, env_state, pool.states), reset_into(conds, pool.conds)

    def _next_targets(self, draws, conds, success, rho, done, target_finished, target):
        """New targets (uniform after a reset, sampled after a finished attempt) and the
        active skill each one leads to (Eq. 2)."""
        if self.config.fixed_targets:
            target = self.fixed_lanes()
        else:
            resampled = jax.vmap(self._sample_next, in_axes=(0, 0, 0, None))(draws[1], conds, success, rho)
            target = jnp.where(done, self.uniform_skill(draws[2]), jnp.where(target_finished, resampled, target))
        active, on_cycle = jax.vmap(self.program.active)(conds, target)
        return target, active, on_cycle

    # -- API

    def reset(self, rng) -> tuple[SharpEnvState, TimeStep]:
        """Fresh worlds and uniformly sampled first targets for every environment."""
        n = self.config.num_envs
        rng_worlds, rng_targets = jax.random.split(rng)
        # One generation of n + pool worlds: the program holds world generation once.
        worlds, all_conds = self._fresh_worlds(rng_worlds, n + self.config.reset_pool)
        states = jax.tree_util.tree_map(lambda x: x[:n], worlds)
        pool_states = jax.tree_util.tree_map(lambda x: x[n:], worlds)
        conds, pool_conds = all_conds[:n], all_conds[n:]
        obs = jax.vmap(self.env.get_obs)(states)
        target = self.first_targets(jax.random.uniform(rng_targets, (n,)))
        active, on_cycle = jax.vmap(self.program.active)(conds, target)
        state = SharpEnvState(
            env_state=states,
            target=target,
            active=active,
            target_steps=jnp.zeros(n, jnp.int32),
            episode_steps=jnp.zeros(n, jnp.int32),
            completed=jnp.zeros((n, self.num_skills), bool),
            pending_reset=jnp.zeros(n, bool),
            pool=ResetPool(pool_states, pool_conds, jnp.int32(0)),
        )
        zeros = jnp.zeros(n, bool)
        info = StepInfo(target, zeros, zeros, zeros, on_cycle, jnp.zeros(self.num_skills, jnp.int32))
        return state, TimeStep(obs, active, jnp.zeros(n), zeros, info)

    def step(self, rng, state: SharpEnvState, action, rho) -> tuple[SharpEnvState, TimeStep]:
        """One step of every environment; ``rho[K]`` are the current success rates."""
        cfg = self.config
        n = cfg.num_envs
        rng_step, rng_pool, rng_draws = jax.random.split(rng, 3)
        # One draw of uniforms serves every random choice of the step but the game's own.
        draws = jax.random.uniform(rng_draws, (3, n))
        lanes = jnp.arange(n)

        next_env = jax.vmap(self._craftax_step)(jax.random.split(rng_step, n), state.env_state, action)
        live = state.episode_steps[0] >= 0  # always True; see _isolated
        ev = _isolated(live, self._evaluate, state.env_state, next_env)

        alpha = kernels.adaptive_scale(rho, cfg.alpha_max) if cfg.reward_scaling else jnp.ones(self.num_skills)
        reward = alpha[state.active] * ev.reward[lanes, state.active]  # Eq. 4
        active_success = ev.success[lanes, state.active]
        target_success = ev.success[lanes, state.target]
        target_steps = state.target_steps + 1
        target_finished = target_success | (target_steps >= cfg.target_timeout)
        completed = state.completed | (jax.nn.one_hot(state.target, self.num_skills, dtype=bool) & target_success[:, None])
        episode_steps = state.episode_steps + 1
        if cfg.open_ended:
            finished = jnp.all(completed, axis=1) | (episode_steps >= cfg.episode_length)
        else:
            finished = target_finished
        finished = finished | state.pending_reset

        done, pool, env_state, conds = self._optimistic_reset(rng_pool, draws[0], finished, state.pool, next_env, ev.conds)
        obs = jax.vmap(self.env.get_obs)(env_state)
        # ev.success of a reset environment is its old world's, but a reset draws a
        # uniform target, so _next_targets never uses it.
        target, active, on_cycle = _isolated(
            live, self._next_targets, draws, conds, ev.success, rho, done, target_finished, state.target
        )
        restart = done | target_finished
        new_state = SharpEnvState(
            env_state=env_state,
            target=target,
            active=active,
            target_steps=jnp.where(restart, 0, target_steps),
            episode_steps=jnp.where(done, 0, episode_steps),
            completed=jnp.where(done[:, None], False, completed),
            pending_reset=finished & ~done,
            pool=pool,
        )
        info = StepInfo(state.target, target_finished, target_success, active_success, on_cycle,
                        jnp.sum(ev.invalid, axis=0, dtype=jnp.int32))
        return new_state, TimeStep(obs, active, reward, done, info)


def attempt_counts(info: StepInfo, num_skills: int) -> tuple[jax.Array, jax.Array]:
    """Per-skill (attempts, successes) of targets whose attempt ended in this step: the
    counts from which success rates ρ are estimated."""
    attempts = jax.ops.segment_sum(info.target_finished.astype(jnp.int32), info.target, num_skills)
    successes = jax.ops.segment_sum((info.target_finished & info.target_success).astype(jnp.int32), info.target, num_skills)
    return attempts, successes
