"""The SHARP training environment (paper §2.5, Algorithm 2) over batched Craftax.

Each environment pursues a target skill. Every step the archive program evaluates all
skills on the transition, the agent is rewarded α(active)·r_active (Eq. 4; a baseline's
reward source replaces it, :mod:`codesharp.sharp.rewards`), and the
active skill for the next action is found by traversing from the target (Eq. 2). A target
is replaced after its success or ``target_timeout`` steps, by prerequisite-aware sampling
(Eq. 3, state filter, top-K); an episode ends when every skill has been completed as a
target or after ``episode_length`` steps, and starts with a uniformly sampled target.

Resets are optimistic: finished environments take a world from a small pool of fresh
worlds, and the pool regenerates one world in a step only when some environment finished
(the new world is taken from the next step on), so world generation costs almost nothing in
open-ended training. Observations are taken once per step, after the resets (so the
reset worlds are updated in place, never copied whole). Survival: after every step the player's health is raised to at
least ``min_health`` (so hunger, thirst, fatigue and damage never end an episode), the
"minimum health threshold" of paper §3.

What changes between uses of one compiled program is data in the state, never static
configuration: the slot tables of the archive selection (:class:`~codesharp.sharp.compiler.Tables`)
and the :class:`Mode` (each lane's fixed target or "draw from the archive", whether an
episode ends with its attempt, the attempt's step limit). Open-ended training,
learnability and zero-shot evaluation run the same program. A state marked ``rebind``
(fresh worlds, or another selection or program) gets its conditions, targets and active
skills recomputed by :meth:`SharpEnv.rebind` before its next action.

A step is three pure pieces: :meth:`SharpEnv.advance` (the Craftax step),
:meth:`SharpEnv.evaluate_step` (the archive's conditions, successes and rewards on the
transitions and the reset pool: the only piece that holds the archive) and
:meth:`SharpEnv.settle` (rewards, resets, observations, next targets and the traversal, from
those arrays and the slot tables). :meth:`SharpEnv.step` is their composition, for one
program; the learner runs them as separate programs, so that a new archive compiles only
:meth:`~SharpEnv.evaluate_step` (about a second) and the rest serves every archive of the
same slot capacity and condition width.
"""

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from craftax.craftax.game_logic import craftax_step
from craftax.craftax_env import make_craftax_env_from_name
from flax import struct

from codesharp.config import SharpEnvConfig
from codesharp.sharp import kernels
from codesharp.sharp.artifact import ENV_NAME
from codesharp.sharp.compiler import ArchiveProgram, SkillEval, Tables
from codesharp.sharp.rewards import reward_source


@struct.dataclass
class ResetPool:
    """Worlds generated ahead for resets (episodes start in them in turn, from ``cursor``),
    so a step never generates a world inside the rollout."""

    states: Any  # EnvState batched over the pool
    cursor: jax.Array


@struct.dataclass
class Mode:
    """How the environments pursue targets, as data."""

    lane_targets: jax.Array  # [N] int32: the slot each environment always pursues; -1: drawn from the archive
    episodic: jax.Array  # bool: an episode ends with its target's attempt (else open-ended)
    timeout: jax.Array  # int32: steps an attempt may take


@struct.dataclass
class SharpEnvState:
    """The batch of environments with each one's target skill, its active skill, the
    counters of its attempt and episode, the reset pool and the archive's tables."""

    env_state: Any  # EnvState batched over environments
    target: jax.Array  # [N] slots; -1 before a rebind draws one
    active: jax.Array  # [N]
    target_steps: jax.Array  # [N] steps spent on the current target
    episode_steps: jax.Array  # [N]
    completed: jax.Array  # [N, C] skills completed as targets this episode
    pending_reset: jax.Array  # [N] finished but not reset yet (more than the reset slots)
    pool: ResetPool
    tables: Tables
    mode: Mode
    rebind: jax.Array  # bool: conditions, targets and active skills are stale
    start_held: jax.Array  # [N] the target's success already held where its attempt began (True: not known)
    reward_state: Any = None  # the reward source's (codesharp.sharp.rewards); None for the archive's


class StepInfo(NamedTuple):
    """What one step reports for each environment beside its reward: the target's attempt
    (ended, won, its length), the active skill's success, and the faults the learner
    counts."""

    target: jax.Array  # the target the step was taken for
    target_finished: jax.Array  # that target's attempt ended (success or timeout)
    target_success: jax.Array
    attempt_steps: jax.Array  # [N] steps the target's attempt has taken, this one included
    start_held: jax.Array  # [N] its success already held where the attempt began (or that is not known)
    active_success: jax.Array
    on_cycle: jax.Array  # the traversal for the next step met a prerequisite cycle
    invalid_rewards: jax.Array  # [K] environments in which each skill's reward was not finite (counted as 0)
    ended_returns: jax.Array  # [N] the return of each episode that ended in this step (0 elsewhere; not tracked: 0)


class PoolEval(NamedTuple):
    """The archive on the reset pool's worlds, each paired with itself (nothing happened)."""

    conds: jax.Array  # [P, K, M]
    success: jax.Array  # [P, K]: a success that holds where an attempt in that world would begin


class TimeStep(NamedTuple):
    """The result of a step: what the policy sees next and the step's reward, episode ends
    and :class:`StepInfo`."""

    obs: jax.Array  # [N, D] observation for the next action
    active: jax.Array  # [N] active skill for the next action (dense position)
    reward: jax.Array  # [N]
    done: jax.Array  # [N] an episode ended (obs is the new episode's first)
    info: StepInfo


@functools.cache
def craftax_env():
    """The Craftax environment (symbolic, without auto-reset: the wrapper resets from its
    pool), made once per process."""
    return make_craftax_env_from_name(ENV_NAME, auto_reset=False)


def sample_state(seed: int = 0):
    """One real (unbatched) Craftax state from a world reset, to check skills against."""
    env = craftax_env()
    return env.reset_env(jax.random.PRNGKey(seed), env.default_params)[1]


@functools.partial(jax.jit, static_argnums=1)
def fresh_worlds(keys: jax.Array, count: int):
    """(the first ``count`` states, the rest, the first ones' observations) of one new
    world per key: no archive in it, so one compiled program serves every archive of a run."""
    env = craftax_env()
    _, states = jax.vmap(env.reset_env, in_axes=(0, None))(keys, env.default_params)
    first = jax.tree_util.tree_map(lambda x: x[:count], states)
    rest = jax.tree_util.tree_map(lambda x: x[count:], states)
    return first, rest, jax.vmap(env.get_obs)(first)


def fixed_lanes(targets, num_envs: int) -> jax.Array:
    """[N] environment i's target ``targets[i % len]``."""
    targets = jnp.asarray(targets, jnp.int32)
    return targets[jnp.arange(num_envs) % targets.shape[0]]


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


DEFAULT_ENV = SharpEnvConfig()


class SharpEnv:
    """Batched SHARP environment for one compiled archive; ``reset``/``step`` are pure."""

    def __init__(self, program: ArchiveProgram, config: SharpEnvConfig = DEFAULT_ENV):
        self.program = program
        self.config = config
        self.env = craftax_env()
        self.params = self.env.default_params
        self.num_skills = program.num_skills
        self.rewards = reward_source(config.reward)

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

    def _refresh_pool(self, rng, pool: ResetPool) -> ResetPool:
        """Replace the oldest pool world with a fresh one. Unbatched on purpose: world
        generation compiles about 2 s faster without a vmap of one. Its observation is
        not kept (the step observes every environment after its resets), and its
        conditions come with the next step's :meth:`evaluate_step`, before any reset
        takes it."""
        _, world = self.env.reset_env(rng, self.params)
        slot = pool.cursor
        states = jax.tree_util.tree_map(
            lambda stack, fresh: jax.lax.dynamic_update_index_in_dim(stack, fresh, slot, 0), pool.states, world
        )
        return ResetPool(states=states, cursor=(slot + 1) % self.config.reset_pool)

    def _sample_next(self, uniform, conds, success, rho, tables: Tables):
        """Next target of one environment from one uniform number (Eq. 3 or uniform)."""
        if not self.config.opportunistic_sampling:
            return uniform_skill(uniform, tables.enabled)
        log_b = self.program.log_base_weights(conds, rho, self.config.eps, tables)
        probs = kernels.target_probabilities(log_b, ~success, self.config.top_k, tables.enabled)
        return kernels.sample_index(uniform, probs)

    def mode(self, targets=(), episodic: bool | None = None, timeout: int | None = None) -> Mode:
        """A mode: environment i always pursues ``targets[i % len]`` (slots; empty: targets
        drawn from the archive), episodes end with the attempt when ``episodic`` (default:
        ``not env.open_ended``), an attempt lasts at most ``timeout`` steps (default
        ``env.target_timeout``)."""
        n = self.config.num_envs
        if any(not 0 <= t < self.num_skills for t in targets):
            raise ValueError(f"targets {list(targets)} name slots outside this {self.num_skills}-slot program")
        lanes = fixed_lanes(targets, n) if len(targets) else jnp.full((n,), -1, jnp.int32)
        return Mode(
            lanes,
            jnp.asarray(not self.config.open_ended if episodic is None else episodic),
            jnp.int32(self.config.target_timeout if timeout is None else timeout),
        )

    def _optimistic_reset(self, rng, uniforms, finished, pool: ResetPool, pool_eval: PoolEval, env_state, evaluated):
        """Reset at most ``reset_slots`` finished environments to pool worlds, refreshing
        one pool world when any is taken. ``evaluated``: (conditions [N, K, M], successes
        [N, K]) of the step. Returns (done, pool, env_state, evaluated) with the reset
        environments' worlds replaced, and their conditions and successes by the pool's
        (``pool_eval``)."""
        cfg = self.config
        slots = jnp.nonzero(finished, size=cfg.reset_slots, fill_value=cfg.num_envs)[0]
        done = jnp.zeros(cfg.num_envs, bool).at[slots].set(True, mode="drop")
        picks = jnp.minimum((uniforms[: cfg.reset_slots] * cfg.reset_pool).astype(jnp.int32), cfg.reset_pool - 1)

        def reset_into(current, fresh_stack):
            return current.at[slots].set(fresh_stack[picks], mode="drop")

        env_state = jax.tree_util.tree_map(reset_into, env_state, pool.states)
        evaluated = jax.tree_util.tree_map(reset_into, evaluated, (pool_eval.conds, pool_eval.success))
        pool = jax.lax.cond(jnp.any(done), self._refresh_pool, lambda _rng, p: p, rng, pool)
        return done, pool, env_state, evaluated

    def _next_targets(self, draws, conds, success, rho, done, target_finished, target, tables: Tables, mode: Mode):
        """New targets (the fixed ones; or uniform after a reset, sampled after a finished
        attempt) and the active skill each one leads to (Eq. 2)."""
        resampled = jax.vmap(self._sample_next, in_axes=(0, 0, 0, None, None))(draws[1], conds, success, rho, tables)
        drawn = jnp.where(done, uniform_skill(draws[2], tables.enabled), jnp.where(target_finished, resampled, target))
        target = jnp.where(mode.lane_targets >= 0, mode.lane_targets, drawn)
        active, on_cycle = jax.vmap(self.program.active, in_axes=(0, 0, None))(conds, target, tables)
        return target, active, on_cycle

    # -- API

    def fresh(self, keys: jax.Array, tables: Tables, mode: Mode, uniform: jax.Array) -> tuple[SharpEnvState, jax.Array]:
        """(state, observations) of new worlds, one per key (``num_envs`` and then
        ``reset_pool`` keys), with first targets (the mode's, else drawn uniformly from
        ``uniform[N]``), marked for a rebind. Not jitted whole: world generation is its own
        archive-free program (:func:`fresh_worlds`)."""
        n = self.config.num_envs
        states, pool_states, obs = fresh_worlds(keys, n)
        c = self.num_skills
        tables = jax.tree_util.tree_map(jnp.asarray, tables)
        state = SharpEnvState(
            env_state=states,
            target=jnp.where(mode.lane_targets >= 0, mode.lane_targets, uniform_skill(uniform, tables.enabled)),
            active=jnp.zeros(n, jnp.int32),
            target_steps=jnp.zeros(n, jnp.int32),
            episode_steps=jnp.zeros(n, jnp.int32),
            completed=jnp.zeros((n, c), bool),
            pending_reset=jnp.zeros(n, bool),
            pool=ResetPool(pool_states, jnp.int32(0)),
            tables=tables,
            mode=mode,
            rebind=jnp.asarray(True),
            start_held=jnp.ones(n, bool),
            reward_state=self.rewards.init(n),
        )
        return state, obs

    def world_keys(self, rng) -> jax.Array:
        """The keys of :meth:`fresh` for a reset from ``rng``."""
        return jax.random.split(rng, self.config.num_envs + self.config.reset_pool)

    def conditions(self, state: SharpEnvState) -> jax.Array:
        """[N, K, M] every skill's conditions on each environment's current world."""
        return self.program.evaluate(state.env_state, state.env_state).conds

    def rebind(self, rng, state: SharpEnvState, conds: jax.Array) -> SharpEnvState:
        """Targets under the state's tables (a lane's fixed one; else the current one if
        its slot is still selected, else a uniform draw, its attempt restarted) and the
        active skill of each, from ``conds`` (:meth:`conditions` of the state's worlds)."""
        n = self.config.num_envs
        tables, mode = state.tables, state.mode
        current = state.target
        kept = (current >= 0) & tables.enabled[jnp.maximum(current, 0)]
        drawn = uniform_skill(jax.random.uniform(rng, (n,)), tables.enabled)
        target = jnp.where(mode.lane_targets >= 0, mode.lane_targets, jnp.where(kept, current, drawn))
        active, _ = jax.vmap(self.program.active, in_axes=(0, 0, None))(conds, target, tables)
        return state.replace(
            target=target,
            active=active,
            target_steps=jnp.where(target == current, state.target_steps, 0),
            rebind=jnp.asarray(False),
            start_held=state.start_held | (target != current),
        )

    def reset(self, rng, tables: Tables | None = None, mode: Mode | None = None) -> tuple[SharpEnvState, TimeStep]:
        """Fresh worlds, first targets and active skills for every environment (default:
        the program's default selection in the configured mode)."""
        n = self.config.num_envs
        rng_worlds, rng_targets = jax.random.split(rng)
        tables = self.program.tables() if tables is None else tables
        uniform = jax.random.uniform(rng_targets, (n,))
        state, obs = self.fresh(self.world_keys(rng_worlds), tables, self.mode() if mode is None else mode, uniform)
        state = self.rebind(rng_targets, state, self.conditions(state))  # its targets are drawn: no draw is used
        zeros = jnp.zeros(n, bool)
        info = StepInfo(
            target=state.target,
            target_finished=zeros,
            target_success=zeros,
            attempt_steps=jnp.zeros(n, jnp.int32),
            start_held=state.start_held,
            active_success=zeros,
            on_cycle=zeros,
            invalid_rewards=jnp.zeros(self.num_skills, jnp.int32),
            ended_returns=jnp.zeros(n),
        )
        return state, TimeStep(obs, state.active, jnp.zeros(n), zeros, info)

    def advance(self, rng, state: SharpEnvState, action) -> Any:
        """The Craftax step of every environment (the health floor applied): the next worlds."""
        rng_step = jax.random.split(rng)[0]
        return jax.vmap(self._craftax_step)(jax.random.split(rng_step, self.config.num_envs), state.env_state, action)

    def evaluate_step(self, worlds, next_worlds, pool_worlds) -> tuple[SkillEval, PoolEval]:
        """The archive on a step: every skill on each transition (``worlds`` ->
        ``next_worlds``), and on the reset pool's worlds. With ``next_worlds`` the current
        worlds, the first's ``conds`` are :meth:`conditions`."""
        pool = self.program.evaluate(pool_worlds, pool_worlds)
        return self.program.evaluate(worlds, next_worlds), PoolEval(pool.conds, pool.success)

    def evaluate_isolated(self, state: SharpEnvState, next_worlds) -> tuple[SkillEval, PoolEval]:
        """:meth:`evaluate_step` of ``state``'s step, as its own computation inside a
        larger program (see ``_isolated``)."""
        live = state.episode_steps[0] >= 0  # always True
        return _isolated(live, self.evaluate_step, state.env_state, next_worlds, state.pool.states)

    def settle(
        self, rng, state: SharpEnvState, next_env, ev: SkillEval, pool: PoolEval, rho
    ) -> tuple[SharpEnvState, TimeStep]:
        """The rest of a step from :meth:`advance`'s worlds and :meth:`evaluate_step`'s
        arrays (``rng`` the one both were given); ``rho[K]`` are the current success rates."""
        cfg = self.config
        n = cfg.num_envs
        rng_pool, rng_draws = jax.random.split(jax.random.split(rng)[1])
        # One draw of uniforms serves every random choice of the step but the game's own.
        draws = jax.random.uniform(rng_draws, (3, n))
        lanes = jnp.arange(n)
        live = state.episode_steps[0] >= 0  # always True; see _isolated

        alpha = kernels.adaptive_scale(rho, cfg.alpha_max) if cfg.reward_scaling else jnp.ones(self.num_skills)
        archive_reward = alpha[state.active] * ev.reward[lanes, state.active]  # Eq. 4
        reward_state, reward = self.rewards.pay(state.reward_state, state.env_state, next_env, archive_reward)
        active_success = ev.success[lanes, state.active]
        target_success = ev.success[lanes, state.target]
        target_steps = state.target_steps + 1
        target_finished = target_success | (target_steps >= state.mode.timeout)
        completed = state.completed | (
            jax.nn.one_hot(state.target, self.num_skills, dtype=bool) & target_success[:, None]
        )
        episode_steps = state.episode_steps + 1
        all_done = jnp.all(completed | ~state.tables.enabled, axis=1)
        open_ended = all_done | (episode_steps >= cfg.episode_length)
        finished = jnp.where(state.mode.episodic, target_finished, open_ended) | state.pending_reset

        done, reset_pool, env_state, (conds, held) = self._optimistic_reset(
            rng_pool, draws[0], finished, state.pool, pool, next_env, (ev.conds, ev.success)
        )
        obs = jax.vmap(self.env.get_obs)(env_state)
        target, active, on_cycle = _isolated(
            live,
            self._next_targets,
            draws,
            conds,
            held,
            rho,
            done,
            target_finished,
            state.target,
            state.tables,
            state.mode,
        )
        restart = done | target_finished
        reward_state, ended_returns = self.rewards.restart(reward_state, done)
        new_state = state.replace(
            env_state=env_state,
            target=target,
            active=active,
            target_steps=jnp.where(restart, 0, target_steps),
            episode_steps=jnp.where(done, 0, episode_steps),
            completed=jnp.where(done[:, None], False, completed),
            pending_reset=finished & ~done,
            pool=reset_pool,
            start_held=jnp.where(restart, held[lanes, target], state.start_held),
            reward_state=reward_state,
        )
        info = StepInfo(
            target=state.target,
            target_finished=target_finished,
            target_success=target_success,
            attempt_steps=target_steps,
            start_held=state.start_held,
            active_success=active_success,
            on_cycle=on_cycle,
            invalid_rewards=jnp.sum(ev.invalid, axis=0, dtype=jnp.int32),
            ended_returns=ended_returns,
        )
        return new_state, TimeStep(obs, active, reward, done, info)

    def step(self, rng, state: SharpEnvState, action, rho) -> tuple[SharpEnvState, TimeStep]:
        """One step of every environment (the three pieces in one program); ``rho[K]`` are
        the current success rates."""
        next_env = self.advance(rng, state, action)
        ev, pool = self.evaluate_isolated(state, next_env)
        return self.settle(rng, state, next_env, ev, pool, rho)


def uniform_skill(uniform, enabled: jax.Array):
    """A slot drawn uniformly among the ``enabled`` ones from one uniform number."""
    cdf = jnp.cumsum(enabled.astype(jnp.int32))
    return jnp.minimum(jnp.searchsorted(cdf, uniform * cdf[-1], side="right"), enabled.shape[0] - 1).astype(jnp.int32)


class AttemptCounts(NamedTuple):
    """Per-skill counts of the target attempts that ended in a step."""

    attempts: jax.Array  # [K]
    successes: jax.Array  # [K]
    unmet_attempts: jax.Array  # [K] attempts that began with the skill's success not holding
    first_step: jax.Array  # [K] ... that succeeded on their first step


def attempt_counts(info: StepInfo, num_skills: int) -> AttemptCounts:
    """Per-skill counts of targets whose attempt ended in this step: those from which
    success rates ρ are estimated, and the attempts that began with the success not yet
    holding, with those of them that succeeded at once (a skill whose success comes on the
    first step of nearly every such attempt pays for no step: farming, not a skill)."""

    def per_skill(ended):
        return jax.ops.segment_sum(ended.astype(jnp.int32), info.target, num_skills)

    won = info.target_finished & info.target_success
    unmet = info.target_finished & ~info.start_held
    return AttemptCounts(
        attempts=per_skill(info.target_finished),
        successes=per_skill(won),
        unmet_attempts=per_skill(unmet),
        first_step=per_skill(unmet & won & (info.attempt_steps == 1)),
    )
